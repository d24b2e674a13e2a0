<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pegflex_lab</name>
  <version>0.1.0</version>
  <description>The experiments around the cell, ROS-free: the exhaustive control-point sweep (Table 1), the stand-ins of the real cell (the independent FEM truth, NGSolve), the paper's experiments, the evaluation of learned against feature-blind control points, the study and the paper report.</description>
  <maintainer email="dev@pegflex.invalid">pegflex developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pegflex_common</exec_depend>
  <exec_depend>pegflex_model</exec_depend>
  <exec_depend>pegflex_learning</exec_depend>
  <exec_depend>pegflex_executor</exec_depend>
  <exec_depend>pegflex_sim</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-ngsolve-pip</exec_depend>
  <exec_depend>python3-manifold3d-pip</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
