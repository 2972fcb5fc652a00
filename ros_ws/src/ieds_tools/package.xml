<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ieds_tools</name>
  <version>0.1.0</version>
  <description>Tools of the IEDS HIL suite: the ieds command line, the launcher, the recorder node, bags (writer, reader, recovery, signals, comparison), replay and the benchmarks.</description>
  <maintainer email="ieds-hil@example.org">IEDS HIL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>ieds_common</exec_depend>
  <exec_depend>ieds_plant</exec_depend>
  <exec_depend>ieds_controller</exec_depend>
  <exec_depend>ieds_bench_bridge</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ieds_uq</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
