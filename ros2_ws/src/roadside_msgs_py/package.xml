<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>roadside_msgs_py</name>
  <version>0.1.0</version>
  <description>Vehicle-state messages for V2I consumers as typed Python dataclasses with a versioned JSON encoding and JSON Schema, plus an SAE J3224 SDSM-shaped view.</description>
  <maintainer email="maintainers@roadside-perception.org">roadside-perception maintainers</maintainer>
  <license>Apache-2.0</license>


  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
