# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""trajectory_generator node: start without a jump, reject bad goals keeping the motion, stop."""

import dataclasses
import math
import time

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

from ccpr_ros.ros import conversions, diagnostics, qos  # noqa: E402
from ccpr_ros.core.model import kinematics  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.motion import OnlinePlanner  # noqa: E402
from ccpr_ros.core.motion.goal_session import GoalState  # noqa: E402
from ccpr_ros.core.motion.tension import TensionCheck  # noqa: E402
from ccpr_ros.nodes.trajectory_generator import TrajectoryGeneratorNode  # noqa: E402

# Under sim time these tests step the clock themselves and hand each command over between two
# ticks: command_delay 0 takes it at its arrival (the delay has its own test)
SIM_TIME = [Parameter('use_sim_time', value=True), Parameter('command_delay', value=0.0)]
#: the probe node plays the plant
PROBE = {'carrier_position': 'probe', 'joint_states': 'probe', 'safety_state': 'probe'}

START = np.array([1.8, 0.3, -0.3])
GOAL = np.array([1.2, 0.9, -0.9])


def _goal(p, frame='world'):
    return conversions.point_stamped(p, frame, conversions.time_msg(3.0))


def _values(status):
    return {kv.key: kv.value for kv in status.values}


class Follower:
    """A perfect plant for the trajectory generator: publishes its latest reference position
    as ``carrier_position`` every 5 ms (plus ``offset``) while ``running``."""

    def __init__(self, ros, setpoints, position) -> None:
        self.running = False
        self.offset = np.zeros(3)
        self._setpoints, self._position = setpoints, position
        self._timer = ros.probe.create_timer(0.005, self._publish)

    def _publish(self) -> None:
        if self.running:
            p = _reference(self._setpoints[-1])[0] if self._setpoints else START
            self._position.publish(conversions.point_stamped(p + self.offset, 'world',
                                                             conversions.time_msg(0)))


@pytest.fixture
def follower(ros, generator):
    node, setpoints, statuses, paths, position, goals = generator
    follower = Follower(ros, setpoints, position)
    follower.running = True
    assert ros.spin_until(lambda: len(setpoints) > 0)
    return follower


@pytest.fixture
def generator(ros):
    node = ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context))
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
    ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    states = ros.probe.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    assert ros.spin_until(lambda: states.get_subscription_count() > 0)
    theta = kinematics.winch_angles(START, rig)
    def publish():
        states.publish(conversions.joint_state_msg(rig.joints, conversions.time_msg(0), theta,
                                                   np.zeros(4), np.zeros(4)))
        return len(setpoints) > 2

    # with no carrier_position within 0.3 s, the forward kinematics of joint_states locate it
    assert ros.spin_until(publish, timeout=3.0)
    np.testing.assert_allclose(_reference(setpoints[0])[0], START, atol=1e-9)


def test_rejects_each_bad_goal_class_and_keeps_the_motion(ros, generator, follower):
    rig = load_rig()
    node, setpoints, statuses, paths, position, goals = generator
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
        assert ros.spin_until(lambda: node._session.counts.rejected == k
                              and len(statuses) > seen), kind
        assert _values(statuses[-1])['state'] == 'rejected'
        assert statuses[-1].level == DiagnosticStatus.ERROR
        assert words[kind] in statuses[-1].message, statuses[-1].message
        np.testing.assert_allclose(node._session.planner.target, GOAL)
    # the accepted motion goes on and arrives at GOAL
    assert ros.spin_until(lambda: node._session.state is GoalState.REACHED and not np.any(
        _reference(setpoints[-1])[1]), timeout=6.0)
    p, v, _ = _reference(setpoints[-1])
    np.testing.assert_allclose(p, GOAL, atol=1e-9)
    speeds = [np.linalg.norm(_reference(m)[1]) for m in setpoints]
    assert max(speeds) <= rig.trajectory.max_speed + 1e-9
    goals_diag = {s.name: s for s in node._diagnostics.publish().status}
    assert _values(goals_diag['trajectory_generator: goals'])['rejected'] == '5'


def test_stop_decelerates_and_holds(ros, generator, follower):
    rig = load_rig()
    node, setpoints, statuses, _, position, goals = generator
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.planner is not None and np.linalg.norm(
        node._session.planner.state.velocity) > 0.2)
    client = ros.probe.create_client(Trigger, 'trajectory_generator/stop')
    assert ros.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert ros.spin_until(future.done)
    assert future.result().success
    n = len(setpoints)
    assert ros.spin_until(lambda: node._session.state is GoalState.STOPPED and not np.any(
        _reference(setpoints[-1])[1]), timeout=3.0)
    refs = [_reference(m) for m in setpoints[n:]]
    accels = [np.linalg.norm(a) for _, _, a in refs]
    assert max(accels) <= rig.trajectory.max_acceleration + 1e-9
    np.testing.assert_allclose(refs[-1][1], 0.0, atol=1e-12)
    stop_point = refs[-1][0]
    assert np.linalg.norm(stop_point - GOAL) > 0.1
    ros.spin_for(0.05)
    np.testing.assert_allclose(_reference(setpoints[-1])[0], stop_point, atol=1e-12)


@pytest.mark.parametrize('name, value, words', [
    ('trajectory.max_speed', -0.5, 'trajectory.max_speed'),
    ('trajectory.max_speed', 100.0, 'limits.max_speed'),
    ('trajectory.max_acceleration', 1e4, 'limits.max_acceleration'),
    ('trajectory.max_jerk', 1e308, 'trajectory.max_jerk'),
    ('trajectory.goal_tolerance', 0.4, 'trajectory.goal_tolerance'),
    ('use_sim_time', True, 'use_sim_time'),
])
def test_bad_live_parameters_are_refused_and_the_old_kept(ros, generator, name, value, words):
    node = generator[0]
    before = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert words in result.reason, result.reason
    assert node.get_parameter(name).value == before
    assert node._rig.trajectory == load_rig().trajectory


def test_a_live_limit_applies_from_the_next_goal(ros, generator, follower):
    rig = load_rig()
    node, setpoints, statuses, _, _, goals = generator
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)
    result = node.set_parameters([Parameter('trajectory.max_speed', value=0.2)])[0]
    assert result.successful and node._rig.trajectory.max_speed == pytest.approx(0.2)
    n = len(setpoints)
    assert ros.spin_until(lambda: node._session.state is GoalState.REACHED, timeout=6.0)
    speeds = [np.linalg.norm(_reference(m)[1]) for m in setpoints[n:]]
    assert max(speeds) == pytest.approx(rig.trajectory.max_speed, rel=1e-6)  # the old plan
    goals.publish(_goal(START))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)
    n = len(setpoints)
    assert ros.spin_until(lambda: node._session.state is GoalState.REACHED, timeout=8.0)
    speeds = [np.linalg.norm(_reference(m)[1]) for m in setpoints[n:]]
    assert max(speeds) == pytest.approx(0.2, rel=1e-6)


def _safety_state(state):
    from diagnostic_msgs.msg import KeyValue
    return DiagnosticStatus(name='sim_plant: safety', message=f'{state} for the test',
                            values=[KeyValue(key='state', value=state)])


def test_a_plant_that_stops_following_aborts_the_goal_and_holds_at_the_carrier(
        ros, generator, follower):
    node, setpoints, statuses, _, position, goals = generator
    plant = ros.probe.create_publisher(DiagnosticStatus, 'safety_state', qos.LATCHED)
    plant.publish(_safety_state('following'))
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.planner is not None and np.linalg.norm(
        node._session.planner.state.velocity) > 0.2)
    # The plant's supervisor stops the carrier: it stands still 2 cm off the reference.
    follower.running = False
    here = _reference(setpoints[-1])[0] + [0.02, 0.0, 0.0]
    plant.publish(_safety_state('stopping'))
    assert ros.spin_until(lambda: _values(statuses[-1])['state'] == 'aborted')
    assert node._session.state is GoalState.ABORTED and 'stopping' in statuses[-1].message
    for _ in range(20):
        position.publish(conversions.point_stamped(here, 'world', conversions.time_msg(0)))
        ros.spin_for(0.01)
    p, v, _ = _reference(setpoints[-1])
    np.testing.assert_allclose(p, here, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    # A goal while the plant holds is refused; once it follows again, a goal starts at the carrier.
    goals.publish(_goal(START))
    assert ros.spin_until(lambda: _values(statuses[-1])['state'] == 'rejected')
    assert 'does not follow' in statuses[-1].message
    plant.publish(_safety_state('following'))
    assert ros.spin_until(lambda: node._session.plant_state == 'following')
    goals.publish(_goal(START))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)
    first = _reference(setpoints[-1])[0]
    assert np.linalg.norm(first - here) < 1e-4


def test_a_stall_pauses_the_plan_and_it_resumes(ros, generator, follower):
    node, setpoints, statuses, _, position, goals = generator
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.planner is not None and np.linalg.norm(
        node._session.planner.state.velocity) > 0.2)
    follower.running = False  # carrier_position stops: the plant stalled
    last_carrier = _reference(setpoints[-1])[0]
    ros.spin_for(0.3)
    frozen = node._session.planner.state.position.copy()
    ros.spin_for(0.3)
    np.testing.assert_array_equal(node._session.planner.state.position, frozen)
    # a stall under way (on a loaded host the follower may also have missed state_timeout once
    # before, counted as a stall of its own: so not "exactly one")
    session = node._session
    assert session.stalled_since is not None and session.counts.stalls >= 1 \
        and session.state is GoalState.ACCEPTED
    # The plan waited for the plant: the reference is at most a few periods' travel (it may run
    # 5 periods ahead of the newest state, plus the follower's own 5 ms) past the carrier.
    rig = load_rig()
    ahead = np.linalg.norm(frozen - last_carrier)
    assert ahead <= rig.trajectory.max_speed * 10 * rig.control.period, ahead
    follower.running = True
    assert ros.spin_until(lambda: node._session.state is GoalState.REACHED, timeout=6.0)


def test_reached_means_the_carrier_is_there(ros, generator, follower):
    node, setpoints, statuses, _, position, goals = generator
    node._session.settings = dataclasses.replace(node._session.settings, arrival_timeout=0.3)
    follower.offset = np.array([0.0, 0.0, 0.012])  # a carrier that sags 12 mm
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: _values(statuses[-1])['state'] == 'failed', timeout=6.0)
    assert '12.0 mm' in statuses[-1].message and statuses[-1].level == DiagnosticStatus.ERROR


def test_a_flood_of_bad_goals_logs_a_line_a_second(ros, generator, follower):
    node, setpoints, statuses, _, position, goals = generator
    start = len(setpoints)
    for k in range(2000):
        goals.publish(_goal(np.array([1.0, 0.6, -1.5 - 1e-4 * k])))
        ros.executor.spin_once(timeout_sec=0.0)
    assert ros.spin_until(lambda: node._session.counts.rejected > 1000)
    assert node._log.lines <= 5
    ros.spin_for(0.2)
    assert len(setpoints) - start > 20  # the reference kept ticking


def test_restarts_from_the_carrier_when_left_behind(ros, generator):
    node, setpoints, statuses, _, position, goals = generator
    limit = node._session.settings.replan_error
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: len(setpoints) > 0)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)

    # the carrier does not follow (a dead controller): it stays at START, reported at the
    # control rate like a plant's (a position on every spin, ~8 kHz from this thread, starves
    # the node's loop thread of the GIL: 2-5 ticks/s instead of 500 on this machine)
    period = node._rig.control.period
    published = [0.0]

    def left_behind():
        if time.monotonic() - published[0] >= period:
            published[0] = time.monotonic()
            position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
        return node._session.counts.replans >= 1
    assert ros.spin_until(left_behind, timeout=5.0)
    session = node._session
    with session.lock:  # the loop thread may be restarting again (reset, then the checked plan)
        ref, target, state = session.planner.state, session.planner.target, session.state
    assert np.linalg.norm(ref.position - START) < 0.5 * limit
    np.testing.assert_allclose(target, GOAL)  # still heading for the goal
    assert state is GoalState.ACCEPTED


def test_under_sim_time_every_clock_sample_is_a_tick(ros):
    from rosgraph_msgs.msg import Clock
    rig = load_rig()
    node = ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context,
                                           parameter_overrides=SIM_TIME))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    clock = ros.probe.create_publisher(Clock, '/clock', qos.CLOCK_PUB)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: clock.get_subscription_count() > 0
                          and position.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0)
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)
    period = rig.control.period
    times = [1.0, 1.0 + period, 1.0 + period, 1.0 + 4 * period]  # a re-sent and a late sample
    for k, t in enumerate(times):
        clock.publish(conversions.clock_msg(t))
        ros.spin_for(0.03)
    assert [conversions.seconds(m.header.stamp) for m in setpoints] == pytest.approx(
        [1.0, 1.0 + period, 1.0 + 4 * period])
    # the late sample advanced the reference by the three periods that passed: the plan's
    # positions after 1, 2 and 5 periods (the node's planner: with the rope check, and for the
    # elastic plant jerk-limited, so s(t) = j t^3 / 6 at first, not a t^2 / 2)
    moved = [np.linalg.norm(_reference(m)[0] - START) for m in setpoints]
    planner = OnlinePlanner(period, rig.trajectory, START, check=TensionCheck(rig))
    planner.set_target(GOAL)
    expected = [np.linalg.norm(planner.preview(n * period)[0] - START) for n in (1, 2, 5)]
    np.testing.assert_allclose(moved, expected, rtol=1e-6)
    jerk = rig.trajectory.elastic_jerk
    np.testing.assert_allclose(expected, [jerk * (n * period) ** 3 / 6 for n in (1, 2, 5)],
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


def test_a_stream_of_stamped_goals_is_tracked_without_lag_in_lockstep(ros):
    """Under sim time, ticked by /clock and followed by a perfect plant: a subject circling at
    0.25 m/s (r 0.25 m), goals at 20 Hz stamped with its time, is tracked: after 1.5 s the
    reference is within 1 mm of the subject (a goal planned at rest lags by tens of mm), at its
    speed within 10 %; then a far goal is an ordinary move that ends at rest on it."""
    from rosgraph_msgs.msg import Clock
    rig = load_rig()
    node = ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context,
                                           parameter_overrides=SIM_TIME))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    statuses = ros.listen(DiagnosticStatus, 'trajectory_generator/goal_status', qos.LATCHED)
    clock = ros.probe.create_publisher(Clock, '/clock', qos.CLOCK_PUB)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: clock.get_subscription_count() > 0
                          and position.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0)
    centre, period = np.array([1.5, 0.6, -0.6]), rig.control.period

    def subject(t):
        return centre + 0.25 * np.array([np.cos(t), np.sin(t), 0.0])  # 0.25 m/s on r 0.25 m

    position.publish(conversions.point_stamped(subject(0.0), 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    t0, gaps, speeds = 10.0, [], []
    for k in range(1500):  # 3 s
        t = t0 + k * period
        if k % 25 == 0:
            accepted = node._session.counts.accepted
            goals.publish(conversions.point_stamped(subject(k * period), 'world',
                                                    conversions.time_msg(t)))
            assert ros.spin_until(lambda: node._session.counts.accepted == accepted + 1)
        count = len(setpoints)
        clock.publish(conversions.clock_msg(t))
        assert ros.spin_until(lambda: len(setpoints) > count)
        p, v, _ = _reference(setpoints[-1])
        position.publish(conversions.point_stamped(p, 'world', conversions.time_msg(t)))
        if k * period >= 1.5:
            gaps.append(np.linalg.norm(p - subject(k * period)))
            speeds.append(np.linalg.norm(v))
    assert np.percentile(gaps, 95) < 1e-3, f'p95 {np.percentile(gaps, 95) * 1e3:.2f} mm'
    assert np.abs(np.array(speeds) / 0.25 - 1.0).max() < 0.1
    assert 'tracking a subject' in statuses[-1].message
    # a far jump: an ordinary move, to rest on the goal
    far = np.array([0.6, 0.6, -0.6])
    goals.publish(conversions.point_stamped(far, 'world', conversions.time_msg(t + period)))
    assert ros.spin_until(lambda: 'moving to' in statuses[-1].message)
    assert not node._session.planner.subject.moving
    np.testing.assert_allclose(node._session.planner.target, far)


def _lockstep_generator(ros, overrides=SIM_TIME):
    """A trajectory generator under sim time, ticked by ``tick(t)`` with a perfect plant."""
    from rosgraph_msgs.msg import Clock
    node = ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context,
                                           parameter_overrides=overrides))
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    statuses = ros.listen(DiagnosticStatus, 'trajectory_generator/goal_status', qos.LATCHED)
    clock = ros.probe.create_publisher(Clock, '/clock', qos.CLOCK_PUB)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    assert ros.spin_until(lambda: clock.get_subscription_count() > 0
                          and position.get_subscription_count() > 0)

    def tick(t):
        count = len(setpoints)
        clock.publish(conversions.clock_msg(t))
        assert ros.spin_until(lambda: len(setpoints) > count)
        p, v, a = _reference(setpoints[-1])
        position.publish(conversions.point_stamped(p, 'world', conversions.time_msg(t)))
        return p, v, a

    return node, statuses, position, tick


def test_under_sim_time_a_command_takes_effect_at_its_stamp_plus_command_delay(ros):
    """command_delay 0.05 s (as shipped): a goal stamped S is taken at the first tick at or after
    S + 0.05 s, whether it arrives half a tick or 15 ticks after S or 0.5 s ahead of it, so the
    reference leaves at the same time after the stamp; an unstamped goal, and one stamped more
    than 1 s ahead, count from their arrival; one that arrives after S + 0.05 s is taken at once
    and counted as late in diagnostics."""
    rig = load_rig()
    period = rig.control.period  # 2 ms; the stamps below lie half a tick off the ticks
    node, statuses, position, tick = _lockstep_generator(ros, [
        Parameter('use_sim_time', value=True), Parameter('command_delay', value=0.05)])
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: goals.get_subscription_count() > 0)
    ends = [np.array([1.5, 0.6, -0.6]), np.array([1.55, 0.6, -0.6])]
    position.publish(conversions.point_stamped(ends[0], 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    k = 0
    held = tick(10.0)[0]

    def departure(stamp_after: float | None) -> float:
        """Send the next goal stamped ``stamp_after`` from the last tick (None: unstamped) and
        tick on: the time from its stamp (unstamped: from that tick) to the tick the reference
        leaves; then fly it to rest."""
        nonlocal k, held
        now = 10.0 + k * period
        stamp = None if stamp_after is None else now + stamp_after
        msg = conversions.point_stamped(ends[1], 'world', conversions.time_msg(stamp or 0.0))
        waiting, late = node._session.scheduled, node._session.counts.late_commands
        goals.publish(msg)
        assert ros.spin_until(lambda: node._session.scheduled > waiting
                              or node._session.counts.late_commands > late)
        for _ in range(500):
            k += 1
            if np.linalg.norm(tick(10.0 + k * period)[0] - held) > 1e-9:
                break
        else:
            raise AssertionError('the reference did not leave within 1 s')
        left = 10.0 + k * period - (now if stamp is None else stamp)
        for _ in range(3000):
            k += 1
            held = tick(10.0 + k * period)[0]
            if _values(statuses[-1]).get('state') == 'reached':
                break
        np.testing.assert_allclose(held, ends[1], atol=1e-9)
        for _ in range(int(round(0.6 / period))):  # stamps > max_gap apart: goals, not a stream
            k += 1
            tick(10.0 + k * period)
        ends.reverse()
        return left

    on_time = departure(-0.001)  # half a tick in DDS
    assert 0.05 <= on_time <= 0.05 + 3 * period
    assert departure(-0.031) == pytest.approx(on_time, abs=1e-6)  # 15.5 ticks in DDS
    assert departure(0.499) == pytest.approx(on_time, abs=1e-6)  # stamped ahead of the clock
    # unstamped and stamped 5 s ahead: from the arrival (a tick, so half a tick sooner)
    assert departure(None) == pytest.approx(on_time - 0.001, abs=1e-6)
    assert departure(4.999) == pytest.approx(on_time - 5.0, abs=1e-6)
    assert node._session.counts.late_commands == 0
    late = departure(-0.101)  # 0.101 s after its stamp: taken at once, counted
    assert late <= 0.101 + 3 * period
    assert node._session.counts.late_commands == 1
    goals_diag = {s.name: s for s in node._diagnostics.publish().status}
    assert _values(goals_diag['trajectory_generator: goals'])['commands late (sim time)'] == '1'


def _twist(v, frame='world'):
    from geometry_msgs.msg import TwistStamped
    msg = TwistStamped()
    msg.header.frame_id = frame
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(x) for x in v)
    return msg


def test_cmd_vel_flies_within_the_limits_stops_on_the_dead_man_and_yields_to_a_goal(ros):
    """In lockstep: cmd_vel at 20 Hz moves the reference at the commanded velocity within
    v_max and a_max; bad frames and NaN are refused, nothing changed; 0.25 s of sim time
    without cmd_vel brakes it to rest; a goal supersedes teleop and cmd_vel the goal; a plant
    that stops following ends teleop, and the stick still pushed does not restart it until
    released."""
    from geometry_msgs.msg import TwistStamped
    rig = load_rig()
    lim, period = rig.trajectory, rig.control.period
    node, statuses, position, tick = _lockstep_generator(ros)
    sticks = ros.probe.create_publisher(TwistStamped, 'cmd_vel', qos.COMMAND_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    safety = ros.probe.create_publisher(DiagnosticStatus, 'safety_state', qos.LATCHED)
    assert ros.spin_until(lambda: sticks.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0)
    start = np.array([1.5, 0.6, -0.6])
    position.publish(conversions.point_stamped(start, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    for bad, words in (([0.1, 0.0, 0.0], "frame_id 'map'"), ([np.nan, 0.0, 0.0], 'not finite')):
        rejected = node._session.counts.rejected
        sticks.publish(_twist(bad, 'map' if 'frame' in words else 'world'))
        assert ros.spin_until(lambda: node._session.counts.rejected == rejected + 1)
        assert words in node._session.last_rejection and node._session.state is GoalState.HOLDING
    command = np.array([0.1, -0.05, 0.02])
    t, track = 5.0, []

    def fly(seconds, stick=None):
        nonlocal t
        for k in range(int(round(seconds / period))):
            if stick is not None and k % 25 == 0:
                received = node._session.counts.cmd_vels
                sticks.publish(_twist(stick))
                assert ros.spin_until(lambda: node._session.counts.cmd_vels == received + 1)
            t += period
            track.append(tick(t))

    fly(1.0, command)
    assert node._session.state is GoalState.TELEOP
    assert ros.spin_until(lambda: 'teleop: cmd_vel drives' in statuses[-1].message)
    p, v, a = (np.array(x) for x in zip(*track))
    np.testing.assert_allclose(v[-1], command, atol=1e-9)  # at the commanded velocity
    assert np.linalg.norm(v, axis=1).max() <= lim.max_speed * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= lim.max_acceleration * (1 + 1e-9)
    # the dead man: no cmd_vel for 0.25 s of sim time, then a stop within a_max, at rest
    released = len(track)
    fly(1.0)
    v = np.array([x[1] for x in track[released:]])
    speed = np.linalg.norm(v, axis=1)
    dead = int(round((0.25 - 0.05) / period))  # (the last cmd_vel came 0.05 s before)
    assert np.abs(v[:dead - 1] - command).max() <= 1e-9  # still flying until then
    assert speed[dead + 5] < speed[dead - 2] - 1e-4  # then braking (jerk-limited)
    assert speed[-1] == 0.0 and node._session.state is GoalState.STOPPED
    assert ros.spin_until(lambda: 'teleop ended' in statuses[-1].message)
    # a goal supersedes teleop, and cmd_vel the goal
    fly(0.2, command)
    goals.publish(conversions.point_stamped([1.2, 0.6, -0.6], 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: 'teleop superseded' in statuses[-1].message)
    assert node._session.state is GoalState.ACCEPTED
    fly(0.1, command)
    assert node._session.state is GoalState.TELEOP
    assert ros.spin_until(lambda: 'goal under way is superseded' in statuses[-1].message)
    # the plant stops following: teleop ends at the carrier and the pushed stick waits
    safety.publish(_safety_state('stopped'))
    assert ros.spin_until(lambda: node._session.state is GoalState.ABORTED)
    safety.publish(_safety_state('following'))
    assert ros.spin_until(lambda: node._session.plant_state == 'following')
    here = track[-1][0]
    fly(0.5, command)
    assert node._session.state is GoalState.ABORTED and not node._session.planner.teleoperated
    np.testing.assert_allclose(track[-1][0], here, atol=1e-12)  # did not move
    fly(0.1, [0.0, 0.0, 0.0])  # released: the stick drives again
    fly(0.3, command)
    assert node._session.state is GoalState.TELEOP and np.linalg.norm(track[-1][0] - here) > 0.01


def test_carrier_path_is_flown_through_without_stopping_and_bad_paths_are_refused(ros):
    """In lockstep: a path of three waypoints (once) is flown within the limits, past the
    middle one within the blend radius without stopping, to rest on the last (reached); a path
    in another frame or with a waypoint outside the workspace is refused naming it, nothing
    changed; a goal supersedes a path."""
    rig = load_rig()
    lim, period = rig.trajectory, rig.control.period
    node, statuses, position, tick = _lockstep_generator(ros)
    paths = ros.probe.create_publisher(Path, 'carrier_path', qos.COMMAND_PUB)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: paths.get_subscription_count() > 0
                          and goals.get_subscription_count() > 0)
    start = np.array([1.0, 0.6, -0.6])
    position.publish(conversions.point_stamped(start, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    waypoints = np.array([[1.3, 0.6, -0.6], [1.3, 0.8, -0.6], [1.6, 0.8, -0.5]])
    stamp = conversions.time_msg(0)
    for msg, words in ((conversions.path_msg(waypoints, 'map', stamp), "frame 'map'"),
                       (conversions.path_msg(np.vstack([waypoints, [1.5, 0.6, 0.5]]),
                                             'world', stamp), 'waypoint 3 [1.5, 0.6, 0.5]')):
        rejected = node._session.counts.rejected
        paths.publish(msg)
        assert ros.spin_until(lambda: node._session.counts.rejected == rejected + 1)
        assert words in node._session.last_rejection, node._session.last_rejection
        assert node._session.state is GoalState.HOLDING \
            and node._session.planner.path is None  # nothing changed
    paths.publish(conversions.path_msg(waypoints, 'world', stamp))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED
                          and node._session.planner.path is not None)
    assert ros.spin_until(lambda: 'following a path of 3 waypoints (once, blend 0.05 m)'
                          in statuses[-1].message)
    t, track = 5.0, []
    for _ in range(int(6.0 / period)):
        t += period
        track.append(tick(t))
        if node._session.state is GoalState.REACHED:
            break
    assert node._session.state is GoalState.REACHED
    p, v, a = (np.array(x) for x in zip(*track))
    np.testing.assert_allclose(p[-1], waypoints[-1], atol=1e-9)
    assert np.linalg.norm(v, axis=1).max() <= lim.max_speed * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= lim.max_acceleration * (1 + 1e-9)
    near = np.linalg.norm(p - waypoints[1], axis=1)
    assert near.min() <= 0.05  # within the blend radius of the middle waypoint
    # and it did not stop there: a right-angle corner slows nearly to rest anyway (doc/motion.md,
    # "Paths"); the jerk-limited plans of the elastic plant pass it at 0.06 m/s
    assert np.linalg.norm(v[np.argmin(near)]) > 0.03
    # a goal supersedes a path under way
    paths.publish(conversions.path_msg(waypoints[::-1], 'world', stamp))
    assert ros.spin_until(lambda: 'following a path' in statuses[-1].message)
    for _ in range(100):
        t += period
        tick(t)
    goals.publish(conversions.point_stamped([1.2, 0.6, -0.6], 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: 'path superseded' in statuses[-1].message)
    assert node._session.planner.path is None


@pytest.mark.parametrize('mode, back', [('loop', 0), ('ping-pong', 1)])
def test_carrier_path_loop_and_ping_pong_fly_on_until_another_command(ros, mode, back):
    """path_mode loop goes from the last waypoint to the first, ping-pong turns back to the
    one before it; neither ends, and the state says 'path' until a stop."""
    from rclpy.parameter import Parameter as P
    rig = load_rig()
    node = ros.add(TrajectoryGeneratorNode(sources=PROBE, context=ros.context,
                                           parameter_overrides=[
                                               *SIM_TIME, P('path_mode', value=mode)]))
    from rosgraph_msgs.msg import Clock
    setpoints = ros.listen(MultiDOFJointTrajectory, 'carrier_setpoint')
    clock = ros.probe.create_publisher(Clock, '/clock', qos.CLOCK_PUB)
    position = ros.probe.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    paths = ros.probe.create_publisher(Path, 'carrier_path', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: clock.get_subscription_count() > 0
                          and paths.get_subscription_count() > 0)
    waypoints = np.array([[1.0, 0.6, -0.6], [1.3, 0.6, -0.6], [1.3, 0.8, -0.6]])
    position.publish(conversions.point_stamped(waypoints[0], 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    paths.publish(conversions.path_msg(waypoints, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.state is GoalState.PATH)
    t, seen = 5.0, []
    for _ in range(int(6.0 / rig.control.period)):
        t += rig.control.period
        count = len(setpoints)
        clock.publish(conversions.clock_msg(t))
        assert ros.spin_until(lambda: len(setpoints) > count)
        p = _reference(setpoints[-1])[0]
        position.publish(conversions.point_stamped(p, 'world', conversions.time_msg(t)))
        if not seen or seen[-1] != node._session.planner.path.index:
            seen.append(node._session.planner.path.index)
        if len(seen) >= 4:
            break
    assert seen[:4] == [1, 2, back, 1 if back == 0 else 0], seen
    assert node._session.state is GoalState.PATH and not node._session.planner.done


# -- the rope and motor check in the node (core/motion/tension.py) -------------------------

def _fly(node, tick, t, seconds, until=None):
    """Tick the lockstep generator for up to ``seconds`` (until ``until()``); the reference
    samples and the planner's time-scaling at each."""
    track, scales = [], []
    for _ in range(int(round(seconds / load_rig().control.period))):
        t += load_rig().control.period
        track.append(tick(t))
        scales.append(node._session.planner.scale)
        if until is not None and until():
            break
    p, v, a = (np.array(x) for x in zip(*track))
    return t, p, v, a, np.array(scales)


def _motor_voltages(p, v, a, rig):
    """Eq. 3 along a reference with the tension distribution of statics (not the check's)."""
    from ccpr_ros.core.model.actuator import ActuatorModel
    from ccpr_ros.core.model.statics import required_rope_force, tension_distribution
    _, theta_d, theta_dd = kinematics.winch_reference(p, v, a, rig)
    forces = required_rope_force(a, np.zeros(3), rig)
    tensions = np.array([tension_distribution(pi, fi, rig).tensions
                         for pi, fi in zip(p, forces)])
    u = ActuatorModel.from_rig(rig).voltage(theta_dd, theta_d, -rig.winch_radius * tensions)
    return u, tensions


def test_a_goal_the_motors_cannot_fly_at_full_speed_is_flown_time_scaled(ros):
    """In lockstep: at the paper's 0.417 m/s (a live limit) the paper move needs about 24 V of
    winch 1 (U_max 22.5 V); the node flies it slowed until eq. 3 stays within 80 % of U_max,
    says so in goal_status, and the reference keeps the scaled limits v s, a s^2, j s^3."""
    from ccpr_ros.core.motion.tension import CONTROLLER_MARGIN
    rig = load_rig()
    period = rig.control.period
    node, statuses, position, tick = _lockstep_generator(ros)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: goals.get_subscription_count() > 0)
    assert node.set_parameters([Parameter('trajectory.max_speed', value=0.417)])[0].successful
    position.publish(conversions.point_stamped(START, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    goals.publish(_goal(GOAL))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED)
    assert ros.spin_until(lambda: 'moving to' in statuses[-1].message)
    scale = node._session.planner.scale
    assert 0.5 < scale < 0.9, scale
    assert f'slowed to {scale:.2f} of the limits' in statuses[-1].message
    _, p, v, a, _ = _fly(node, tick, 5.0, 8.0,
                         until=lambda: node._session.state is GoalState.REACHED)
    assert node._session.state is GoalState.REACHED
    np.testing.assert_allclose(p[-1], GOAL, atol=1e-9)
    lim, jerk = rig.trajectory, node._session.check.jerk
    assert jerk == rig.trajectory.elastic_jerk > 0.0  # the shipped plant is elastic
    assert np.linalg.norm(v, axis=1).max() <= 0.417 * scale * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= lim.max_acceleration * scale ** 2 * (1 + 1e-6)
    j = np.linalg.norm(np.diff(a, axis=0), axis=1) / period
    assert j.max() <= jerk * scale ** 3 * (1 + 1e-6)
    u, tensions = _motor_voltages(p, v, a, rig)
    u_plan = (1 - CONTROLLER_MARGIN) * rig.motor.voltage_limit
    # the check samples every 20 ms; between two samples eq. 3 moves by at most 1 % here
    assert np.abs(u).max() <= u_plan * 1.01, np.abs(u).max()
    assert np.abs(u).max() > 0.9 * u_plan  # slowed no more than needed (bisection to 1/32)
    assert tensions.min() >= rig.rope.tension_min + rig.trajectory.tension_margin


def test_a_path_with_blended_legs_is_flown_with_the_check_inside_the_envelope(ros):
    """In lockstep: the three-waypoint path that a check slowing the whole plan (braking
    included, at a s^2) flew 25 cm past its corner (y 1.05 m, where no tensions hold) and then
    dropped: the legs are re-planned from the moving state, the last one time-scaled after the
    current motion is absorbed at the full limits; the corner is cut within the blend radius,
    y never exceeds the middle waypoint's by more than 5 mm, every sample passes the check, and
    it ends at rest on the last waypoint."""
    from ccpr_ros.core.motion.fences import Fences
    rig = load_rig()
    node, statuses, position, tick = _lockstep_generator(ros)
    paths = ros.probe.create_publisher(Path, 'carrier_path', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: paths.get_subscription_count() > 0)
    start = np.array([1.0, 0.6, -0.6])
    position.publish(conversions.point_stamped(start, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    waypoints = np.array([[1.3, 0.6, -0.6], [1.3, 0.8, -0.6], [1.6, 0.8, -0.5]])
    paths.publish(conversions.path_msg(waypoints, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED
                          and node._session.planner.path is not None)
    _, p, v, a, scales = _fly(node, tick, 5.0, 10.0,
                              until=lambda: node._session.state is GoalState.REACHED)
    assert node._session.state is GoalState.REACHED, statuses[-1].message
    np.testing.assert_allclose(p[-1], waypoints[-1], atol=1e-9)
    assert p[:, 1].max() <= 0.8 + 0.005, p[:, 1].max()  # (was 1.052 m)
    assert p[:, 0].max() <= 1.6 + 1e-9 and p[:, 2].max() <= -0.5 + 1e-9
    assert p[:, 0].min() >= 1.0 - 1e-9 and p[:, 1].min() >= 0.6 - 1e-9
    for k in (0, 1):  # each corner cut within the blend radius (at right angles the fastest
        # re-plan brakes nearly to rest in the corner: doc/motion.md, "Paths")
        assert np.linalg.norm(p - waypoints[k], axis=1).min() <= 0.05
    assert scales.min() < 1.0  # a leg was slowed (its motors: eq. 3 within 80 % of U_max)
    result = node._session.check.check(p, v, a)
    assert result.ok, result.reason
    assert Fences(rig).penetration(p).max() <= 0.0  # inside the planner's fences
    lim = rig.trajectory
    assert np.linalg.norm(v, axis=1).max() <= lim.max_speed * (1 + 1e-9)


def test_a_goal_the_ropes_cannot_hold_at_rest_is_refused_naming_it(ros):
    """In lockstep: [1.5, 1.1, -0.6] is inside the goal workspace and held by tensions within
    [t_min, t_max], but not 5 N above t_min (the planning floor): refused in goal_status with
    the reason and the goal's coordinates; the carrier holds where it was."""
    node, statuses, position, tick = _lockstep_generator(ros)
    goals = ros.probe.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: goals.get_subscription_count() > 0)
    start = np.array([1.5, 0.6, -0.6])
    position.publish(conversions.point_stamped(start, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    bad = [1.5, 1.1, -0.6]
    goals.publish(_goal(bad))
    assert ros.spin_until(lambda: statuses and _values(statuses[-1]).get('state') == 'rejected')
    status = statuses[-1]
    assert status.level == diagnostics.ERROR
    assert 'the ropes cannot hold the carrier at [1.5, 1.1, -0.6]' in status.message
    assert 'no rope tensions in [rope.tension_min + trajectory.tension_margin' in status.message
    values = _values(status)
    assert [float(values[k]) for k in 'xyz'] == bad
    _, p, v, _, _ = _fly(node, tick, 5.0, 0.2)
    np.testing.assert_allclose(p, np.tile(start, (len(p), 1)), atol=1e-12)
    assert node._session.state is GoalState.HOLDING and node._session.planner.done


def test_in_real_time_path_legs_are_planned_ahead_and_swapped_in_without_a_jump(
        ros, generator, follower):
    """In real time (the loop thread): a goal and then a path are planned on forks outside the
    loop's lock; each next leg of the path is planned ahead by the legs thread and taken over
    at its blend step. The setpoints never jump (each step within v_max times the time between
    their stamps) and the path arrives. Margin: a leg lasts over 1 s; planning it ahead takes
    under 0.1 s even on a loaded host (the legs thread looks every 20 ms)."""
    node, setpoints, statuses, _, _, goals = generator
    rig = load_rig()
    paths = ros.probe.create_publisher(Path, 'carrier_path', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: paths.get_subscription_count() > 0)
    waypoints = np.array([[1.5, 0.4, -0.45], [1.5, 0.7, -0.55], [1.2, 0.7, -0.6]])
    first = len(setpoints)
    paths.publish(conversions.path_msg(waypoints, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.state is GoalState.ACCEPTED
                          and node._session.planner.path is not None)
    assert ros.spin_until(lambda: node._session.state is GoalState.REACHED,
                          timeout=30.0), statuses[-1].message
    assert node._session.counts.legs_ahead == 2  # both legs after the first, none in the loop
    # the setpoint at the last waypoint may still be on its way to the probe
    ros.spin_until(lambda: np.allclose(_reference(setpoints[-1])[0], waypoints[-1], atol=1e-9),
                   timeout=5.0)
    samples = [_reference(m)[0] for m in setpoints[first:]]
    stamps = np.array([conversions.seconds(m.header.stamp) for m in setpoints[first:]])
    steps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    # a tick advances the plan by the periods elapsed since the last, rounded (at least one)
    periods = np.maximum(np.round(np.diff(stamps) / rig.control.period), 1.0)
    assert np.all(steps <= rig.trajectory.max_speed * rig.control.period * periods
                  * (1 + 1e-6)), (steps / periods).max()
    np.testing.assert_allclose(samples[-1], waypoints[-1], atol=1e-9)
    goals_diag = {s.name: s for s in node._diagnostics.publish().status}
    assert _values(goals_diag['trajectory_generator: goals'])['path legs planned ahead'] == '2'


def test_a_path_over_max_path_waypoints_is_refused_naming_its_count_and_the_limit(ros):
    """In lockstep: a carrier_path of trajectory.max_path_waypoints + 1 (1,001) waypoints is
    refused at once, naming its count and the limit; the carrier holds, nothing changed."""
    rig = load_rig()
    node, statuses, position, tick = _lockstep_generator(ros)
    paths = ros.probe.create_publisher(Path, 'carrier_path', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: paths.get_subscription_count() > 0)
    start = np.array([1.5, 0.6, -0.6])
    position.publish(conversions.point_stamped(start, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.planner is not None)
    count = rig.trajectory.max_path_waypoints + 1
    angles = np.arange(count) * 2 * np.pi / 50
    waypoints = start + 0.25 * np.c_[np.cos(angles), np.sin(angles), np.zeros(count)]
    paths.publish(conversions.path_msg(waypoints, 'world', conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._session.counts.rejected == 1)
    assert node._session.last_rejection == ('carrier_path: it has 1001 waypoints, more than '
                                            'trajectory.max_path_waypoints (1000)')
    assert ros.spin_until(lambda: 'rejected carrier_path: it has 1001' in statuses[-1].message)
    assert node._session.state is GoalState.HOLDING and node._session.planner.path is None
