<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ieds_bringup</name>
  <version>0.1.0</version>
  <description>Launch files of the IEDS HIL suite (plant, PD-HCI controller, recorder) for full ROS 2 installs; the same nodes and parameter files as `ieds launch` profiles.</description>
  <maintainer email="ieds-hil@example.org">IEDS HIL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ieds_plant</exec_depend>
  <exec_depend>ieds_controller</exec_depend>
  <exec_depend>ieds_bench_bridge</exec_depend>
  <exec_depend>ieds_tools</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
