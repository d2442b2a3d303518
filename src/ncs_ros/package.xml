<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ncs_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 plumbing shared by the NCS testbed's nodes: QoS, topic names, stamps, lane blocks, declared parameters, the spin loop.</description>
  <maintainer email="maintainers@ncs-testbed.invalid">NCS testbed maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>ncs_core</exec_depend>
  <exec_depend>ncs_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
