<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pegflex_common</name>
  <version>0.1.0</version>
  <description>What every pegflex node shares: the executor class, the QoS profiles of the cell's topics and services, and the cell geometry (one definition, config/cell_geometry.yaml) with its reader.</description>
  <maintainer email="dev@pegflex.invalid">pegflex developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>std_msgs</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
