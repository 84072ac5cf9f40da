<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>quadpend_example_outer</name>
  <version>0.1.0</version>
  <description>Example plug-in outer loop for quadpend (docs/controllers.md): a gentle PD on position.</description>
  <maintainer email="quadpend@example.org">quadpend developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>quadpend_control</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
