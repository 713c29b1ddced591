# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""PlantFace with real rclpy: the topics, QoS and services it creates, a published state that
arrives intact, commands read and gated, the services and the disturbance topic."""

import pytest

pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.safety.supervisor import SafetySupervisor  # noqa: E402
from ccpr_ros.ros import conversions, diagnostics, qos  # noqa: E402
from ccpr_ros.ros.plant_face import PlantFace  # noqa: E402
from ccpr_ros.ros.tf import TF_QOS  # noqa: E402

STAMP = Time(sec=12, nanosec=345_678_901)
THETA = np.array([0.125, -1.5, 2.75, 1e-9])
THETA_DOT = np.array([-0.5, 0.25, 3.0e-3, -7.0])
TORQUE = np.array([1.5, 2.5, -3.5, 4.5])
POSITION = np.array([1.8, 0.3, -0.3])
CABLES = (np.array([2.1, 2.2, 2.3, 2.4]), np.array([0.01, -0.02, 0.03, -0.04]),
          np.array([150.0, 160.0, 170.0, 180.0]))


class Plant:
    """The node side of the face: records what the face hands it."""

    def __init__(self, ros, clock: bool = True, tf_rate_hz: float = 0.0) -> None:
        self.rig = load_rig()
        self.node = ros.add(Node('plant', context=ros.context))
        self.supervisor = SafetySupervisor(self.rig, 0.2)
        self.commands: list[bytes] = []
        self.enables: list[bool] = []
        self.resets: list[str | None] = []
        self.samples: list = []
        self.markers = 0
        self.face = PlantFace(
            self.node, self.rig, self.supervisor, command_source='/probe',
            command_timeout=0.2, on_command=self.commands.append, enable=self.enable,
            reset_faults=self.reset, cable_readout=self.cable_readout, statuses=self.statuses,
            markers_period=0.05, on_markers=self.on_markers, tf_rate_hz=tf_rate_hz,
            clock=clock, hardware_id='test plant')

    def enable(self, on):
        assert self.face.lock._is_owned()  # the action runs under the supervisor's lock
        self.enables.append(on)
        return on, f'enabled {on}'

    def reset(self, blocked):
        self.resets.append(blocked)
        return False, 'nothing to reset'

    def cable_readout(self, sample):
        self.samples.append(sample)
        return CABLES

    def statuses(self):
        yield 'plant', diagnostics.OK, 'fine', {'answer': 42}

    def on_markers(self):
        self.markers += 1


def _names_and_types(pairs):
    return {name: types for name, types in pairs}


def test_creates_the_plant_topics_services_and_qos(ros):
    plant = Plant(ros)
    node = plant.node
    assert ros.spin_until(lambda: '/joint_states' in _names_and_types(
        node.get_publisher_names_and_types_by_node('plant', '/')))
    published = _names_and_types(node.get_publisher_names_and_types_by_node('plant', '/'))
    expected = {'/joint_states': 'sensor_msgs/msg/JointState',
                '/cable_states': 'sensor_msgs/msg/JointState',
                '/carrier_position': 'geometry_msgs/msg/PointStamped',
                '/markers': 'visualization_msgs/msg/MarkerArray',
                '/clock': 'rosgraph_msgs/msg/Clock', '/tf': 'tf2_msgs/msg/TFMessage',
                '/tf_static': 'tf2_msgs/msg/TFMessage',
                '/safety_state': 'diagnostic_msgs/msg/DiagnosticStatus',
                '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    for topic, msg_type in expected.items():
        assert published.get(topic) == [msg_type], topic
    for topic, profile in (('/joint_states', qos.STATE_PUB), ('/cable_states', qos.STATE_PUB),
                           ('/carrier_position', qos.STATE_PUB), ('/markers', qos.STATE_PUB),
                           ('/clock', qos.CLOCK_PUB), ('/tf', TF_QOS),
                           ('/safety_state', qos.LATCHED)):
        infos = [i for i in node.get_publishers_info_by_topic(topic) if i.node_name == 'plant']
        assert len(infos) == 1, topic
        assert infos[0].qos_profile.reliability == profile.reliability, topic
        assert infos[0].qos_profile.durability == profile.durability, topic
    subscribed = _names_and_types(node.get_subscriber_names_and_types_by_node('plant', '/'))
    assert subscribed['/motor_commands'] == ['sensor_msgs/msg/JointState']
    assert '/disturbance' not in subscribed  # only once a simulated plant asks for it
    # the subscription and the source guard's twin reader (ccpr_ros/ros/source_guard.py)
    subs = [i for i in node.get_subscriptions_info_by_topic('/motor_commands')
            if i.node_name == 'plant']
    assert len(subs) == 2
    for sub in subs:
        assert sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert sub.qos_profile.durability == DurabilityPolicy.VOLATILE
    services = _names_and_types(node.get_service_names_and_types_by_node('plant', '/'))
    assert services['/plant/enable'] == ['std_srvs/srv/SetBool']
    assert services['/plant/reset_faults'] == ['std_srvs/srv/Trigger']
    assert plant.face.publishes_clock
    statuses = {s.name: s for s in plant.face.diagnostics.publish().status}
    assert statuses['plant: plant'].hardware_id == 'test plant'
    assert ros.spin_until(lambda: plant.markers >= 2)


def test_no_clock_unless_asked(ros):
    plant = Plant(ros, clock=False)
    ros.spin_for(0.2)
    published = _names_and_types(plant.node.get_publisher_names_and_types_by_node('plant', '/'))
    assert '/joint_states' in published and '/clock' not in published
    assert not plant.face.publishes_clock


def test_a_published_state_arrives_intact(ros):
    plant = Plant(ros)
    joints = ros.listen(JointState, 'joint_states')
    cables = ros.listen(JointState, 'cable_states')
    positions = ros.listen(PointStamped, 'carrier_position')
    clocks = ros.listen(Clock, '/clock', qos.CLOCK_PUB)
    tfs = ros.listen(TFMessage, '/tf', TF_QOS)
    face = plant.face
    assert ros.spin_until(lambda: face._cable_pub.get_subscription_count() > 0
                          and face._joint_pub.get_subscription_count() > 0
                          and face._position_pub.get_subscription_count() > 0)
    sample = object()
    face.publish_state(STAMP, THETA, THETA_DOT, TORQUE, POSITION, sample)
    assert ros.spin_until(lambda: joints and cables and positions and clocks and tfs)
    assert plant.samples == [sample]  # the readout of the state given, asked for once
    joint = joints[0]
    assert joint.header.stamp == STAMP
    assert list(joint.name) == list(plant.rig.joints)
    np.testing.assert_array_equal(joint.position, THETA)
    np.testing.assert_array_equal(joint.velocity, THETA_DOT)
    np.testing.assert_array_equal(joint.effort, TORQUE)
    cable = cables[0]
    assert cable.header.stamp == STAMP and list(cable.name) == list(plant.rig.cables)
    for field, values in zip((cable.position, cable.velocity, cable.effort), CABLES):
        np.testing.assert_array_equal(field, values)
    assert positions[0].header.stamp == STAMP
    assert positions[0].header.frame_id == plant.rig.world_frame
    np.testing.assert_array_equal(conversions.vector(positions[0].point), POSITION)
    assert clocks[0].clock == STAMP
    (transform,) = tfs[0].transforms
    assert transform.header.stamp == STAMP
    assert transform.header.frame_id == plant.rig.world_frame


def test_resend_and_an_unknown_carrier(ros):
    plant = Plant(ros, clock=False)
    joints = ros.listen(JointState, 'joint_states')
    positions = ros.listen(PointStamped, 'carrier_position')
    tfs = ros.listen(TFMessage, '/tf', TF_QOS)
    face = plant.face
    assert ros.spin_until(lambda: face._joint_pub.get_subscription_count() > 0
                          and face._position_pub.get_subscription_count() > 0)
    face.resend_state()  # nothing sent yet: nothing to send again
    face.publish_state(STAMP, THETA, THETA_DOT, TORQUE, POSITION, None)
    assert ros.spin_until(lambda: len(joints) == 1 and len(positions) == 1)
    face.resend_state()  # a lost sample in lockstep: the same bytes again
    assert ros.spin_until(lambda: len(joints) == 2 and len(positions) == 2)
    assert joints[1] == joints[0] and positions[1] == positions[0]
    assert plant.samples == []  # nobody listens to cable_states: no readout
    tfs.clear()
    later = Time(sec=13)
    face.publish_state(later, THETA, THETA_DOT, TORQUE, None, None)  # carrier unknown
    assert ros.spin_until(lambda: len(joints) == 3)
    ros.spin_for(0.2)
    assert len(positions) == 2 and not tfs
    assert joints[2].header.stamp == later
    face.resend_state()
    assert ros.spin_until(lambda: len(joints) == 4)
    ros.spin_for(0.1)
    assert len(positions) == 2  # no carrier_position with the state resent


def test_markers_go_out_as_given(ros):
    plant = Plant(ros)
    received = ros.listen(MarkerArray, 'markers')
    assert ros.spin_until(lambda: plant.face._markers_pub.get_subscription_count() > 0)
    plant.face.publish_markers(POSITION, CABLES[2], STAMP)
    assert ros.spin_until(lambda: received)
    assert received[0].markers[0].header.stamp == STAMP
    assert received[0].markers[0].header.frame_id == plant.rig.world_frame


def _command(names, u, stamp):
    return conversions.joint_state_msg(names, stamp, effort=np.asarray(u, dtype=float))


def test_commands_are_read_and_gated(ros):
    plant = Plant(ros)
    face, joints = plant.face, plant.rig.joints
    commands = ros.probe.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: commands.get_subscription_count() > 0)
    commands.publish(_command(joints, [1.0, 2.0, 3.0, 4.0], STAMP))
    assert ros.spin_until(lambda: plant.commands)
    assert isinstance(plant.commands[0], bytes)  # raw CDR, read by the node through the face
    msg, u = face.read_command(plant.commands[0])
    np.testing.assert_array_equal(u, [1.0, 2.0, 3.0, 4.0])
    assert msg.header.stamp.sec == STAMP.sec and msg.header.stamp.nanosec == STAMP.nanosec
    # in joint order whatever the message's order
    _, u = face.read_command(serialize_message(_command(joints[::-1], [1.0, 2.0, 3.0, 4.0],
                                                        STAMP)))
    np.testing.assert_array_equal(u, [4.0, 3.0, 2.0, 1.0])
    for bad in (_command(joints, [1.0, np.nan, 3.0, 4.0], STAMP),
                _command(joints[:3], [1.0, 2.0, 3.0], STAMP),
                _command(['nope'] + list(joints[1:]), [1.0] * 4, STAMP)):
        assert face.read_command(serialize_message(bad)) is None
    assert face.safety.log.counts['malformed'] == 3

    stamp_ns = conversions.nanoseconds(STAMP)
    with face.lock:
        assert not face.admits(stamp_ns)  # no state published yet: a stamp in the future
        face.gate.published(stamp_ns)
        assert face.admits(stamp_ns)
        assert not face.admits(stamp_ns - 1)  # answers no state this plant published
    assert face.safety.log.counts['stamp'] == 2


def test_services_call_the_node_under_the_lock(ros):
    plant = Plant(ros)
    result = ros.call(SetBool, '/plant/enable', SetBool.Request(data=True))
    assert result.success and result.message == 'enabled True'
    result = ros.call(SetBool, '/plant/enable', SetBool.Request(data=False))
    assert not result.success and result.message == 'enabled False'
    assert plant.enables == [True, False]
    result = ros.call(Trigger, '/plant/reset_faults', Trigger.Request())
    assert not result.success and result.message == 'nothing to reset'
    assert plant.resets == [None]  # no foreign publisher of motor_commands blocks it


def test_disturbance_within_the_limit_is_held(ros):
    plant = Plant(ros)
    forces: list = []
    plant.face.subscribe_disturbance(forces.append)
    pub = ros.probe.create_publisher(WrenchStamped, 'disturbance', qos.STATE_SUB)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)

    def wrench(fy, frame=''):
        msg = WrenchStamped()
        msg.header.frame_id = frame
        msg.wrench.force.y = fy
        return msg

    pub.publish(wrench(8.0))
    assert ros.spin_until(lambda: forces)
    np.testing.assert_array_equal(forces[0], [0.0, 8.0, 0.0])
    limit = plant.rig.safety.max_disturbance
    pub.publish(wrench(2.0 * limit))
    pub.publish(wrench(1.0, frame='elsewhere'))
    counts = plant.face.safety.log.counts
    assert ros.spin_until(lambda: counts.get('disturbance', 0) == 2)
    assert len(forces) == 1
    np.testing.assert_array_equal(plant.face.disturbance, [0.0, 8.0, 0.0])
