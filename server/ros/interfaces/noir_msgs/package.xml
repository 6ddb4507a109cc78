<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>noir_msgs</name>
  <version>0.1.0</version>
  <description>The interface between the NOIR brain-robot interface and a robot's controller: the Skill action (one primitive skill per goal; cancel stops the robot). The NOIR server also publishes std_msgs/Header heartbeats for the controller's deadman.</description>
  <maintainer email="noir@example.org">NOIR developers</maintainer>
  <license>MIT OR Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
