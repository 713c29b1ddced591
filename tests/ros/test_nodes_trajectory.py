# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""trajectory_generator node: start without a jump, reject bad goals keeping the motion, stop."""

import math

import pytest

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from ccpr_ros import conversions, diagnostics, qos  # noqa: E402
from ccpr_ros.core import kinematics  # noqa: E402
from ccpr_ros.core.config import load_rig  # noqa: E402
from ccpr_ros.nodes.trajectory_generator import TrajectoryGeneratorNode  # noqa: E402

START = np.array([1.8, 0.3, -0.3])
GOAL = np.array([1.2, 0.9, -0.9])


def _goal(p, frame='world'):
    return conversions.point_stamped(p, frame, conversions.time_msg(3.0))


def _values(status):
    return {kv.key: kv.value for kv in status.values}


@pytest.fixture
def generator(ros):
    node = ros.add(TrajectoryGeneratorNode(context=ros.context))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    statuses = ros.listen(DiagnosticStatus, 'trajectory_generator/goal_status', qos.LATCHED)
    paths = ros.listen(Path, 'planned_path')
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: position.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0
                          and node.count_subscribers('carrier_setpoint') > 0)
    return node, setpoints, statuses, paths, position, goals


def _reference(msg):
    return conversions.carrier_setpoint_from_msg(msg, 'world')


def test_waits_for_position_then_holds_without_jump(ros, generator):
    node, setpoints, statuses, _, position, _ = generator
    ros.spin_for(0.1)
    assert setpoints == []
    assert ros.spin_until(lambda: statuses and _values(statuses[-1])['state'] == 'waiting')
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 5)
    for msg in setpoints:
        p, v, a = _reference(msg)
        np.testing.assert_allclose(p, START, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    assert _values(statuses[-1])['state'] == 'holding'


def test_starts_from_forward_kinematics_of_joint_states(ros):
    rig = load_rig()
    ros.add(TrajectoryGeneratorNode(context=ros.context))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    states = ros.probe.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    assert ros.spin_until(lambda: states.get_subscription_count() > 0)
    theta = kinematics.winch_angles(START, rig)
    states.publish(conversions.joint_state_msg(rig.joints, conversions.time_msg(0), theta,
                                               np.zeros(4), np.zeros(4)))
    assert ros.spin_until(lambda: len(setpoints) > 2)
    np.testing.assert_allclose(_reference(setpoints[0])[0], START, atol=1e-9)


def test_rejects_each_bad_goal_class_and_keeps_the_motion(ros, generator):
    rig = load_rig()
    node, setpoints, statuses, paths, position, goals = generator
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 0)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: _values(statuses[-1])['state'] == 'accepted' and paths)
    path = np.array([[ps.pose.position.x, ps.pose.position.y, ps.pose.position.z]
                     for ps in paths[-1].poses])
    np.testing.assert_allclose(path[0], START, atol=1e-3)
    np.testing.assert_allclose(path[-1], GOAL, atol=1e-9)
    bad = {
        'frame': _goal(GOAL, frame='map'),
        'not finite': _goal(np.array([1.0, math.nan, -0.5])),
        'outside': _goal(np.array([1.0, 0.6, -1.5])),
        'tension': _goal(np.array([1.5, 0.1, -0.06])),
        'infinite': _goal(np.array([math.inf, 0.6, -0.5])),
    }
    words = {'frame': "'map'", 'not finite': 'finite', 'outside': 'outside the workspace',
             'tension': 'tension', 'infinite': 'finite'}
    for k, (kind, msg) in enumerate(bad.items(), start=1):
        seen = len(statuses)
        goals.publish(msg)
        assert ros.spin_until(lambda: node._rejected == k and len(statuses) > seen), kind
        assert _values(statuses[-1])['state'] == 'rejected'
        assert statuses[-1].level == DiagnosticStatus.ERROR
        assert words[kind] in statuses[-1].message, statuses[-1].message
        np.testing.assert_allclose(node._planner.target, GOAL)
    # the accepted motion goes on and arrives at GOAL
    assert ros.spin_until(lambda: node._state == 'reached' and not np.any(
        _reference(setpoints[-1])[1]), timeout=6.0)
    p, v, _ = _reference(setpoints[-1])
    np.testing.assert_allclose(p, GOAL, atol=1e-9)
    speeds = [np.linalg.norm(_reference(m)[1]) for m in setpoints]
    assert max(speeds) <= rig.trajectory.max_speed + 1e-9
    goals_diag = {s.name: s for s in node._diagnostics.publish().status}
    assert _values(goals_diag['trajectory_generator: goals'])['rejected'] == '5'


def test_stop_decelerates_and_holds(ros, generator):
    rig = load_rig()
    node, setpoints, statuses, _, position, goals = generator
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 0)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._planner is not None and np.linalg.norm(
        node._planner.state.velocity) > 0.3)
    client = ros.probe.create_client(Trigger, 'trajectory_generator/stop')
    assert ros.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert ros.spin_until(future.done)
    assert future.result().success
    n = len(setpoints)
    assert ros.spin_until(lambda: node._state == 'stopped' and not np.any(
        _reference(setpoints[-1])[1]), timeout=3.0)
    refs = [_reference(m) for m in setpoints[n:]]
    accels = [np.linalg.norm(a) for _, _, a in refs]
    assert max(accels) <= rig.trajectory.max_acceleration + 1e-9
    np.testing.assert_allclose(refs[-1][1], 0.0, atol=1e-12)
    stop_point = refs[-1][0]
    assert np.linalg.norm(stop_point - GOAL) > 0.1
    ros.spin_for(0.05)
    np.testing.assert_allclose(_reference(setpoints[-1])[0], stop_point, atol=1e-12)


def test_bad_live_limit_refused_and_old_kept(ros, generator):
    node = generator[0]
    result = node.set_parameters([Parameter('trajectory.max_speed', value=-0.5)])[0]
    assert not result.successful
    assert 'trajectory.max_speed' in result.reason
    assert node.get_parameter('trajectory.max_speed').value == pytest.approx(0.417)
    result = node.set_parameters([Parameter('trajectory.max_speed', value=0.3)])[0]
    assert result.successful
    assert node._rig.trajectory.max_speed == pytest.approx(0.3)


def test_restarts_from_the_carrier_when_left_behind(ros, generator):
    node, setpoints, statuses, _, position, goals = generator
    limit = node._settings.replan_error
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 0)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._state == 'accepted')

    # the carrier does not follow (a dead controller): it stays at START
    def left_behind():
        position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
        return node._replans >= 1
    assert ros.spin_until(left_behind, timeout=5.0)
    ref = node._planner.state
    assert np.linalg.norm(ref.position - START) < 0.5 * limit
    np.testing.assert_allclose(node._planner.target, GOAL)  # still heading for the goal
    assert node._state == 'accepted'


def test_under_sim_time_every_clock_sample_is_a_tick(ros):
    from rosgraph_msgs.msg import Clock
    rig = load_rig()
    node = ros.add(TrajectoryGeneratorNode(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True)]))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    clock = ros.probe.create_publisher(Clock, '/clock', qos.CLOCK_PUB)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: clock.get_subscription_count() > 0
                          and position.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0)
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._planner is not None)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._state == 'accepted')
    period = rig.control.period
    times = [1.0, 1.0 + period, 1.0 + period, 1.0 + 4 * period]  # a re-sent and a late sample
    for k, t in enumerate(times):
        clock.publish(conversions.clock_msg(t))
        ros.spin_for(0.03)
    assert [conversions.seconds(m.header.stamp) for m in setpoints] == pytest.approx(
        [1.0, 1.0 + period, 1.0 + 4 * period])
    # the late sample advanced the reference by the three periods that passed
    moved = [np.linalg.norm(_reference(m)[0] - START) for m in setpoints]
    accel = rig.trajectory.max_acceleration
    np.testing.assert_allclose(moved, [0.5 * accel * (n * period) ** 2 for n in (1, 2, 5)],
                               rtol=1e-6)


def test_a_reference_loop_that_dies_is_an_error_in_diagnostics(ros, generator):
    node, setpoints, _, _, position, _ = generator
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 5)

    def broken(*args):
        raise RuntimeError('writer broke')

    node._setpoint_writer.write = broken  # the next tick raises inside the loop thread
    assert ros.spin_until(lambda: node._loop.error != '', timeout=2.0)
    count = len(setpoints)
    ros.spin_for(0.1)
    assert len(setpoints) == count, 'a dead loop publishes nothing'
    level, message, _ = next(node._statuses())[1:]
    assert level == diagnostics.ERROR
    assert message == 'reference loop died: RuntimeError: writer broke'
