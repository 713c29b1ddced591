<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- tf2_msgs/msg/TFMessage as in ROS 2 Jazzy's geometry2 (tf2_msgs 0.36), built only for the
       PyPI wheel environment, which has no tf2_msgs wheel (scripts/build_interfaces.sh). A ROS
       machine uses its own tf2_msgs: COLCON_IGNORE keeps colcon from building this one. -->
  <name>tf2_msgs</name>
  <version>0.36.19</version>
  <description>tf2_msgs/msg/TFMessage for the wheel environment of ccpr_ros</description>
  <maintainer email="ccpr-ros@example.org">ccpr_ros authors</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
