<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pegflex_model</name>
  <version>0.1.0</version>
  <description>Scanned mesh to elastic deformation (Euler-Bernoulli, elastica, Timoshenko), NURBS surfaces and the length-normalised feature vector.</description>
  <maintainer email="dev@pegflex.invalid">pegflex developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>pegflex_msgs</exec_depend>
  <exec_depend>pegflex_common</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <!-- pegflex_model.scans.dense: netgen's surface mesher (the ngsolve wheel) -->
  <exec_depend>python3-ngsolve-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
