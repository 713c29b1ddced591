# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""inverse_kinematics node: its output equals the core's inverse kinematics."""

import pytest

pytest.importorskip('rclpy')

import numpy as np  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory  # noqa: E402

from ccpr_ros.ros import conversions  # noqa: E402
from ccpr_ros.core.model import kinematics  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.model.statics import elastic_winch_reference  # noqa: E402
from ccpr_ros.nodes.inverse_kinematics import InverseKinematicsNode  # noqa: E402

#: the probe node plays the trajectory generator and the plant
PROBE = {'carrier_setpoint': 'probe', 'carrier_position': 'probe'}


def test_winch_setpoint_equals_core_ik(ros):
    rig = load_rig()
    node = ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    pub = ros.probe.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and node.count_publishers(
        'winch_setpoint') == 1 and node.count_subscribers('winch_setpoint') >= 1)
    p = np.array([1.4, 0.5, -0.7])
    v = np.array([0.2, -0.1, 0.05])
    a = np.array([-0.3, 0.4, 0.1])
    stamp = conversions.time_msg(12.5)
    pub.publish(conversions.carrier_setpoint_msg(p, v, a, rig.world_frame, stamp))
    assert ros.spin_until(lambda: len(out) == 1)
    msg = out[0]
    assert list(msg.joint_names) == list(rig.joints)
    assert msg.header.stamp == stamp
    point = msg.points[0]
    # the elastic inverse kinematics (plant.model elastic): the free lengths whose stretch gives
    # the centred tensions of m (a + g e_z) (checked against the plant below and in
    # tests/core/model/test_statics.py), the rates scaled by the same stretch
    theta, theta_d, theta_dd = elastic_winch_reference(p, v, a, rig)
    stretch = kinematics.winch_angles(p, rig) - theta
    assert 0.005 < stretch.max() < 0.2  # [rad]: 0.25-10 mm of rope
    np.testing.assert_allclose(point.positions, theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(point.velocities, theta_d, atol=1e-12)
    np.testing.assert_allclose(point.accelerations, theta_dd, atol=1e-12)
    rigid_rates = kinematics.winch_rates(p, v, rig)
    np.testing.assert_allclose(point.velocities, rigid_rates, rtol=2e-3)  # stretch < 0.2 %


def test_bad_setpoint_is_dropped_and_counted(ros):
    rig = load_rig()
    node = ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    pub = ros.probe.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    bad = conversions.carrier_setpoint_msg(np.array([1.0, np.nan, -0.5]), np.zeros(3),
                                           np.zeros(3), rig.world_frame, conversions.time_msg(0))
    pub.publish(bad)
    assert ros.spin_until(lambda: node._dropped == 1)
    ros.spin_for(0.1)
    assert out == []


@pytest.mark.parametrize('p, v, words', [
    ([1.5, 0.6, 0.14], [0.0, 0.0, 0.0], 'outside the envelope'),     # above the anchors
    ([3.05, 0.6, -0.6], [0.0, 0.0, 0.0], 'outside the envelope'),    # through a wall
    ([0.05, 0.05, -0.05], [0.0, 0.0, 0.0], 'anchor'),                # at an anchor
    ([1.5, 0.6, -0.6], [2.0, 0.0, 0.0], 'safety.max_speed'),         # far too fast
])
def test_setpoints_outside_the_envelope_are_refused_and_the_last_good_held(ros, p, v, words):
    rig = load_rig()
    node = ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    pub = ros.probe.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    good = np.array([1.4, 0.5, -0.7])
    pub.publish(conversions.carrier_setpoint_msg(good, np.array([0.1, 0.0, 0.0]), np.zeros(3),
                                                 rig.world_frame, conversions.time_msg(1.0)))
    assert ros.spin_until(lambda: len(out) == 1)
    pub.publish(conversions.carrier_setpoint_msg(np.array(p), np.array(v), np.zeros(3),
                                                 rig.world_frame, conversions.time_msg(1.002)))
    assert ros.spin_until(lambda: len(out) == 2)
    assert node._dropped == 1 and words in node._last_error, node._last_error
    held = out[1]
    assert held.header.stamp == conversions.time_msg(1.002)  # fresh: pd_controller keeps going
    # the last good angles: those of the good setpoint (its acceleration, zero, sets the stretch)
    np.testing.assert_allclose(held.points[0].positions, elastic_winch_reference(
        good, np.array([0.1, 0.0, 0.0]), np.zeros(3), rig)[0], atol=1e-12)
    np.testing.assert_allclose(held.points[0].velocities, 0.0)
    np.testing.assert_allclose(held.points[0].accelerations, 0.0)


def test_paper_model_ropes_are_rigid(ros):
    """With the paper's rigid ropes (plant.model paper) the reference is eq. 1-2 unchanged."""
    from rclpy.parameter import Parameter
    rig = load_rig()
    ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context, parameter_overrides=[
        Parameter('plant.model', value='paper')]))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    pub = ros.probe.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    p = np.array([1.4, 0.5, -0.7])
    pub.publish(conversions.carrier_setpoint_msg(p, np.zeros(3), np.zeros(3), rig.world_frame,
                                                 conversions.time_msg(1.0)))
    assert ros.spin_until(lambda: len(out) == 1)
    np.testing.assert_allclose(out[0].points[0].positions, kinematics.winch_angles(p, rig),
                               atol=1e-12)


def test_a_jump_is_refused_and_a_restart_at_the_measured_carrier_accepted(ros):
    from geometry_msgs.msg import PointStamped
    from ccpr_ros.ros import qos
    rig = load_rig()
    node = ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    pub = ros.probe.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0
                          and position.get_subscription_count() > 0)
    zero = np.zeros(3)
    good = np.array([1.4, 0.5, -0.7])

    def send(p, t):
        pub.publish(conversions.carrier_setpoint_msg(np.asarray(p), zero, zero, rig.world_frame,
                                                     conversions.time_msg(t)))
        count = len(out)
        assert ros.spin_until(lambda: len(out) == count + 1)
        return out[-1].points[0].positions

    send(good, 1.0)
    send(good + [0.001, 0.0, 0.0], 1.002)  # 0.5 m/s: within the limit
    # 0.85 m away inside the envelope (a fake reference): refused, the last good held
    held = send(good + [0.85, 0.0, 0.0], 1.004)
    assert node._dropped == 1 and 'jumps 849.0 mm' in node._last_error, node._last_error
    np.testing.assert_allclose(held, elastic_winch_reference(good + [0.001, 0.0, 0.0], zero,
                                                             zero, rig)[0], atol=1e-12)
    # the carrier was pushed 0.2 m: the generator restarts there, which is accepted
    carrier = good + [0.0, 0.2, 0.0]
    position.publish(conversions.point_stamped(carrier, rig.world_frame,
                                               conversions.time_msg(1.006)))
    assert ros.spin_until(lambda: node._measured is not None)
    restarted = send(carrier + [0.005, 0.0, 0.0], 1.006)
    assert node._dropped == 1
    np.testing.assert_allclose(restarted, elastic_winch_reference(
        carrier + [0.005, 0.0, 0.0], zero, zero, rig)[0], atol=1e-12)


def test_a_carrier_setpoint_from_another_node_is_ignored_and_named(ros):
    from rclpy.node import Node
    rig = load_rig()
    node = ros.add(InverseKinematicsNode(sources=PROBE, context=ros.context))
    out = ros.listen(JointTrajectory, 'winch_setpoint')
    rogue = ros.add(Node('rogue', context=ros.context))
    pub = rogue.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    for k in range(5):
        pub.publish(conversions.carrier_setpoint_msg(np.array([1.4, 0.5, -0.7]), np.zeros(3),
                                                     np.zeros(3), rig.world_frame,
                                                     conversions.time_msg(1.0 + k * 0.002)))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: node.sources.ignored('carrier_setpoint') == 5)
    assert out == []
    assert [name.split(' ')[0] for name in node.sources.intruders()] == ['/rogue']
    status = [s for s in node._statuses() if s[0] == 'sources'][0]
    assert status[1] == b'\x02' and '/rogue (GID ' in status[2]


def test_the_stretch_makes_the_elastic_carrier_rest_where_it_is_sent():
    """Physics: the elastic plant held by the PD on the compensated reference rests within
    2 mm of the point (on the rigid reference up to 35 mm low where the ropes are flat)."""
    from ccpr_ros.core.studies.simulation import simulate
    rig = load_rig()
    zero = np.zeros(3)
    for p in (np.array([1.8, 0.3, -0.3]), np.array([1.5, 0.1, -0.12]),
              np.array([0.4, 1.0, -1.0])):
        t = np.arange(1501) * rig.control.period
        errors = []
        for theta in (kinematics.winch_angles(p, rig),
                      elastic_winch_reference(p, zero, zero, rig)[0]):
            ref = np.tile(theta, (t.size, 1))
            sim = simulate(rig, 'elastic', t, ref, np.zeros_like(ref), None, None, p)
            errors.append(np.linalg.norm(sim.p[-1] - p))
        assert errors[1] < 2e-3 and errors[1] < errors[0] / 5, (p, errors)
