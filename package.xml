<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ccpr_ros</name>
  <version>0.1.0</version>
  <description>
    ROS 2 node suite for a cable-suspended camera robot hung on four points and driven by four
    motors (CCPR): trajectory generation, inverse kinematics, per-motor PD control, a CANopen
    (CiA 402) driver for the motor drives over SocketCAN, and a drop-in simulated plant.
  </description>
  <maintainer email="maintainers@users.noreply.ccprros.example">ccpr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key below resolves with rosdep on Ubuntu Noble / ROS 2 Jazzy (checked by
       tests/test_package_xml.py against rosdistro's rosdep/base.yaml, rosdep/python.yaml and
       jazzy/distribution.yaml). What has no key is in requirements-ros.txt: ruckig (Jazzy's
       `ruckig` is the C++ 0.9 release, without these Python bindings) and foxglove-sdk. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <!-- pip rules (rosdep runs pip for these; see doc/operation.md, "On a ROS 2 Jazzy machine", for Noble's PEP 668) -->
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>

  <!-- python-can's udp_multicast interface: the driver and emulated drives in separate processes -->
  <test_depend>python3-msgpack</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
