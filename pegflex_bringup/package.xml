<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pegflex_bringup</name>
  <version>0.1.0</version>
  <description>The cell composed from every other pegflex package: the one-process cell (ros2 run pegflex_bringup cell), the launch file (ros2 launch pegflex_bringup cell.launch.py), config/cell.yaml with every node's parameters, and the preparation of the experience store the density server serves.</description>
  <maintainer email="dev@pegflex.invalid">pegflex developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>pegflex_msgs</exec_depend>
  <exec_depend>pegflex_common</exec_depend>
  <exec_depend>pegflex_model</exec_depend>
  <exec_depend>pegflex_learning</exec_depend>
  <exec_depend>pegflex_executor</exec_depend>
  <exec_depend>pegflex_sim</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-numpy</test_depend>
  <test_depend>sensor_msgs</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>trajectory_msgs</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
