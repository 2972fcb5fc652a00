<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ieds_uq</name>
  <version>0.1.0</version>
  <description>Uncertainty quantification and parameter sweeps of the IEDS model on a Dask cluster (ROS-free).</description>
  <maintainer email="ieds-hil@example.org">IEDS HIL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>ieds_common</exec_depend>
  <exec_depend>ieds_plant</exec_depend>
  <exec_depend>ieds_controller</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
