<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pegflex_sim</name>
  <version>0.1.0</version>
  <description>The simulated cell: the pybullet world (flexible peg as a box chain, plate with hole, Panda arm with a 1-DOF gripper), arm_sim behind /pegflex/grasp and /pegflex/execute_insertion, the scanner, and the batch evaluation of control points (a fast kinematic path and the pybullet one).</description>
  <maintainer email="dev@pegflex.invalid">pegflex developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>pegflex_msgs</exec_depend>
  <exec_depend>pegflex_common</exec_depend>
  <exec_depend>pegflex_model</exec_depend>
  <exec_depend>pegflex_executor</exec_depend>
  <exec_depend>pegflex_learning</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
