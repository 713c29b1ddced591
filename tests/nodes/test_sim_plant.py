# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""sim_plant node: equilibrium start, bad commands dropped and counted, watchdog, lockstep."""

import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from ccpr_ros.ros import conversions, qos  # noqa: E402
from ccpr_ros.core.safety import supervisor as safety  # noqa: E402
from ccpr_ros.core.safety.supervisor import State  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402

START = np.array([1.8, 0.3, -0.3])


def _setup(ros, **overrides):
    overrides.setdefault('command_source', '/probe')  # the probe node plays the controller
    node = ros.add(SimPlantNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    commands = ros.probe.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: commands.get_subscription_count() > 0)
    return node, commands


def _command(names, u, stamp=None):
    return conversions.joint_state_msg(names, stamp if stamp is not None else
                                       conversions.time_msg(0), effort=np.asarray(u))


def _answer(node, u, names=None):
    """A command answering the plant's newest state, stamped with it as pd_controller does."""
    return _command(names or node._rig.joints, u, _time(node._published_stamp))


def _time(ns):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def test_starts_at_rest_in_equilibrium(ros):
    rig = load_rig()
    node, _ = _setup(ros)
    positions = ros.listen(PointStamped, 'carrier_position')
    states = ros.listen(JointState, 'joint_states')
    assert ros.spin_until(lambda: len(positions) > 50)
    p = conversions.vector(positions[-1].point)
    np.testing.assert_allclose(p, START, atol=1e-6)
    assert positions[-1].header.frame_id == rig.world_frame
    assert list(states[-1].name) == list(rig.joints)
    np.testing.assert_allclose(states[-1].velocity, 0.0, atol=1e-6)
    assert node._supervisor.state is State.WAITING


def test_bad_commands_are_ignored_and_counted(ros):
    rig = load_rig()
    node, commands = _setup(ros)
    joints = list(rig.joints)
    hold = node._u.copy()
    bad = [
        _answer(node, [1.0, 1.0, 1.0], joints[:3]),                       # missing joint
        _answer(node, [1.0] * 4, joints[:3] + ['winch_9']),               # unknown joint
        _answer(node, [1.0] * 5, joints + ['winch_9']),                   # extra joint
        _answer(node, [1.0, 1.0, 1.0]),                                   # wrong length
        _answer(node, [1.0, np.nan, 1.0, 1.0]),                           # NaN
    ]
    counts = node._safety.log.counts
    for k, msg in enumerate(bad, start=1):
        commands.publish(msg)
        assert ros.spin_until(lambda: counts.get('malformed') == k), f'command {k} not dropped'
    # Well formed but not an answer to this plant's states: a stamp it never published, one in
    # the future, one older than the command timeout.
    newest = node._published_stamp
    for k, stamp_ns in enumerate((newest - 1, newest + 10**9, newest - 10**9), start=1):
        commands.publish(_command(joints, [9.0] * 4, _time(stamp_ns)))
        assert ros.spin_until(lambda: counts.get('stamp') == k), f'stamp {k} not refused'
    assert node._commands == 0
    np.testing.assert_allclose(node._u, hold)
    assert node._supervisor.state is State.WAITING
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    values = {kv.key: kv.value for kv in statuses['sim_plant: safety'].values}
    assert values['rejected: malformed'] == '5' and values['rejected: stamp'] == '3'
    # a good command in another joint order is applied by name. It must answer a state of the
    # last command_timeout (0.1 s): a loaded host can deliver it later than that, and then it is
    # refused as stale, rightly; so it answers the newest state again until one is applied.
    order = [3, 2, 1, 0]

    def answered():
        if node._commands == 0:
            commands.publish(_answer(node, np.array([1.0, 2.0, 3.0, 4.0])[order],
                                     [joints[i] for i in order]))
        return node._commands >= 1
    assert ros.spin_until(answered)
    np.testing.assert_allclose(node._u, [1.0, 2.0, 3.0, 4.0])
    assert node._supervisor.state is State.FOLLOWING


def test_watchdog_trips_a_controlled_stop_that_latches(ros):
    load_rig()
    node, commands = _setup(ros, command_timeout=0.05)
    states = ros.listen(DiagnosticStatus, 'safety_state', qos.LATCHED)
    commands.publish(_answer(node, node._plant.hold_voltage))
    assert ros.spin_until(lambda: node._commands == 1)
    assert ros.spin_until(lambda: node._supervisor.state.tripped, timeout=2.0)
    trip = node._supervisor.trips[0]
    assert trip.cause == safety.WATCHDOG and trip.controlled
    # The supervisor holds the carrier itself (not zero volts): it stays where it was.
    ros.spin_for(0.5)
    assert node._supervisor.state is State.HOLDING
    np.testing.assert_allclose(node._state.position, START, atol=2e-3)
    assert not node._plant.locked
    assert ros.spin_until(lambda: states and _value(states[-1], 'state') == 'holding')
    assert states[-1].level == DiagnosticStatus.ERROR and 'command watchdog' in states[-1].message
    # Commands coming back do not clear it: only ~/reset_faults does.
    commands.publish(_answer(node, node._plant.hold_voltage))
    ros.spin_for(0.1)
    assert node._supervisor.state is State.HOLDING
    result = ros.call(Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert result.success and 'command watchdog' in result.message
    assert node._supervisor.state is State.FOLLOWING
    # With nothing latched, a reset changes nothing.
    again = ros.call(Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert again.success and again.message == 'no faults latched'


def _value(status, key):
    return {kv.key: kv.value for kv in status.values}[key]


def test_disable_brakes_the_winches_and_enable_blends_in(ros):
    load_rig()
    node, commands = _setup(ros)
    result = ros.call(SetBool, 'sim_plant/enable', SetBool.Request(data=False))
    assert result.success
    commands.publish(_answer(node, [2.0, 2.0, 2.0, 2.0]))
    assert ros.spin_until(lambda: node._commands == 1)
    ros.spin_for(0.3)
    assert node._plant.locked and node._supervisor.state is State.DISABLED
    np.testing.assert_allclose(node._plant.voltage, 0.0)
    # The brakes hold the winches: they do not turn.
    theta = node._state.theta.copy()
    ros.spin_for(0.3)
    np.testing.assert_allclose(node._state.theta, theta, atol=1e-12)
    result = ros.call(SetBool, 'sim_plant/enable', SetBool.Request(data=True))
    assert result.success and node._supervisor.state is State.FOLLOWING
    assert ros.spin_until(lambda: not node._plant.locked)


def test_a_foreign_publisher_on_motor_commands_stops_the_rig(ros):
    from rclpy.node import Node
    node, commands = _setup(ros, command_timeout=5.0)  # the probe answers once only
    commands.publish(_answer(node, node._plant.hold_voltage))
    assert ros.spin_until(lambda: node._commands == 1)
    rogue = ros.add(Node('rogue', context=ros.context))
    rogue_pub = rogue.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
    # Its commands (0 V and 1e308 V, stamped "now") are never applied.
    for u in (0.0, 1e308):
        rogue_pub.publish(_command(node._rig.joints, [u] * 4, rogue.get_clock().now().to_msg()))
    assert ros.spin_until(lambda: node._supervisor.state.tripped, timeout=3.0)
    trip = node._supervisor.trips[0]
    assert trip.cause == safety.COMMAND_SOURCE and '/rogue' in trip.detail
    assert np.all(np.abs(node._plant.voltage) < 5.0)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    assert statuses['sim_plant: command source'].level == DiagnosticStatus.ERROR
    assert '/rogue' in statuses['sim_plant: command source'].message
    refused = ros.call(Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert not refused.success and '/rogue' in refused.message
    rogue.destroy_publisher(rogue_pub)
    assert ros.spin_until(lambda: not node._safety.reset_blocker(), timeout=5.0)
    result = ros.call(Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert result.success


def test_a_state_that_runs_away_is_restored_and_braked(ros):
    node, commands = _setup(ros)
    ros.spin_for(0.1)
    before = node._state.position.copy()
    node._plant.set_state(theta_dot=[np.nan] * 4)  # what a blown-up integration leaves
    assert ros.spin_until(lambda: node._supervisor.state is State.FAULTED, timeout=2.0)
    assert node._supervisor.trips[0].cause == safety.STATE
    assert node._plant.locked
    ros.spin_for(0.2)
    state = node._state
    assert np.all(np.isfinite(state.theta_dot)) and np.all(np.isfinite(state.position))
    np.testing.assert_allclose(state.position, before, atol=1e-3)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    assert statuses['sim_plant: safety'].level == DiagnosticStatus.ERROR
    result = ros.call(Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert result.success
    assert ros.spin_until(lambda: not node._plant.locked)


def test_lockstep_advances_one_period_per_command(ros):
    rig = load_rig()
    node, commands = _setup(ros, lockstep=True, command_timeout=5.0,
                            lockstep_timeout=5.0)  # no watchdog coasting
    clocks = ros.listen(Clock, '/clock')
    states = ros.listen(JointState, 'joint_states')
    assert ros.spin_until(lambda: len(states) > 0)
    t0 = node._plant.time
    for k in range(1, 11):
        # answer the latest state, stamped with it, as pd_controller does
        commands.publish(_command(rig.joints, node._plant.hold_voltage,
                                  states[-1].header.stamp))
        assert ros.spin_until(lambda: node._commands == k and len(states) > k)
    assert node._plant.time == pytest.approx(t0 + 10 * rig.control.period)
    # a second answer to the same state is applied but does not step the plant again
    stale = _command(rig.joints, node._plant.hold_voltage)
    stale.header.stamp = states[-2].header.stamp
    commands.publish(stale)
    assert ros.spin_until(lambda: node._late_answers == 1)
    assert node._plant.time == pytest.approx(t0 + 10 * rig.control.period)
    assert ros.spin_until(lambda: conversions.seconds(clocks[-1].clock)
                          == pytest.approx(node._plant.time))


def test_markers_show_anchors_ropes_carrier_and_box(ros):
    from visualization_msgs.msg import MarkerArray
    rig = load_rig()
    _setup(ros, markers_rate_hz=50.0)
    markers = ros.listen(MarkerArray, 'markers')
    assert ros.spin_until(lambda: len(markers) > 0)
    by_ns = {m.ns: m for m in markers[-1].markers}
    assert set(by_ns) == {'anchors', 'ropes', 'carrier', 'workspace'}
    assert len(by_ns['anchors'].points) == 4
    assert len(by_ns['ropes'].points) == 8 and len(by_ns['ropes'].colors) == 8
    assert len(by_ns['workspace'].points) == 24
    assert by_ns['carrier'].header.frame_id == rig.world_frame
    np.testing.assert_allclose(conversions.vector(by_ns['carrier'].pose.position), START,
                               atol=1e-6)


def test_disturbance_topic_pushes_the_carrier(ros):
    from geometry_msgs.msg import Vector3, WrenchStamped
    node, _ = _setup(ros)
    pub = ros.probe.create_publisher(WrenchStamped, 'disturbance', qos.STATE_PUB)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    y0 = node._state.position[1]
    msg = WrenchStamped()
    msg.header.frame_id = 'world'
    msg.wrench.force = Vector3(x=0.0, y=8.0, z=0.0)
    pub.publish(msg)
    assert ros.spin_until(lambda: np.any(node._extra_force))
    assert ros.spin_until(lambda: node._state.position[1] - y0 > 2e-4, timeout=3.0)
    counts = node._safety.log.counts
    # a force in another frame is ignored
    msg.header.frame_id = 'map'
    msg.wrench.force = Vector3(x=0.0, y=-5.0, z=0.0)
    pub.publish(msg)
    assert ros.spin_until(lambda: counts.get('disturbance') == 1)
    # a force above safety.max_disturbance (finite or not) is refused
    msg.header.frame_id = 'world'
    for k, fy in enumerate((1e6, 1e308), start=2):
        msg.wrench.force = Vector3(x=0.0, y=fy, z=0.0)
        pub.publish(msg)
        assert ros.spin_until(lambda: counts.get('disturbance') == k)
    np.testing.assert_allclose(node._extra_force, [0.0, 8.0, 0.0])
    assert node._supervisor.state is State.WAITING  # nothing tripped


@pytest.mark.parametrize('frame, force, ok', [
    ('world', (50.0, 0.0, 0.0), True), ('', (0.0, -20.0, 5.0), True),
    ('map', (50.0, 0.0, 0.0), False), ('world', (float('nan'), 0.0, 0.0), False)])
def test_disturbance_message_is_checked(frame, force, ok):
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force
    if ok:
        np.testing.assert_array_equal(conversions.disturbance_force(msg, 'world'), force)
    else:
        with pytest.raises(conversions.MessageError, match="must be finite and in 'world'"):
            conversions.disturbance_force(msg, 'world')


def test_tf_world_to_carrier_at_its_rate_and_the_static_mount(ros):
    """A subscriber of the standard tf2_msgs/TFMessage gets world -> carrier, equal to the
    carrier_position of the same stamp, at most tf_rate_hz of the 500 Hz state stamps; one
    that subscribes later still gets the static carrier -> camera_mount."""
    from tf2_msgs.msg import TFMessage
    from ccpr_ros.ros.tf import TF_QOS, TF_STATIC_QOS
    rig = load_rig()
    node, _ = _setup(ros, tf_rate_hz=50.0)
    dynamic = ros.listen(TFMessage, '/tf', TF_QOS)
    positions = ros.listen(PointStamped, 'carrier_position')
    assert ros.spin_until(lambda: len(dynamic) >= 6 and node.count_subscribers('/tf') >= 1)
    by_stamp = {conversions.nanoseconds(m.header.stamp): conversions.vector(m.point)
                for m in positions}
    stamps = []
    for msg in dynamic:
        (t,) = msg.transforms
        assert (t.header.frame_id, t.child_frame_id) == (rig.world_frame, 'carrier')
        stamp = conversions.nanoseconds(t.header.stamp)
        stamps.append(stamp)
        if stamp in by_stamp:  # (the listener may have joined after the first ones)
            np.testing.assert_array_equal(conversions.vector(t.transform.translation),
                                          by_stamp[stamp])
    assert sum(s in by_stamp for s in stamps) >= 3
    assert np.diff(stamps).min() >= 20_000_000  # 50 Hz of the state stamps, never more
    static = ros.listen(TFMessage, '/tf_static', TF_STATIC_QOS)
    assert ros.spin_until(lambda: len(static) == 1)
    (mount,) = static[0].transforms
    assert (mount.header.frame_id, mount.child_frame_id) == ('carrier', 'camera_mount')
    np.testing.assert_allclose(conversions.vector(mount.transform.translation),
                               rig.camera.mount[:3])


def test_real_time_states_are_stamped_on_the_control_grid(ros):
    """In real time each state carries the instant of the grid point it was stepped to: stamps
    a whole number of control periods apart, however late the loop woke (a publish-time stamp
    put a late wake-up's 2 ms of physics 0.2 ms after the previous state, which pd_controller
    refused as a winch turning too fast). Load-proof: lateness changes how many periods lie
    between two states, never that the gap is whole."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rig = load_rig()
    _setup(ros)
    states = ros.listen(JointState, 'joint_states',
                        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert ros.spin_until(lambda: len(states) > 300, timeout=60.0)
    stamps = np.array([conversions.nanoseconds(m.header.stamp) for m in states])
    periods = np.diff(stamps) / (rig.control.period * 1e9)
    assert np.all(periods >= 0.999), periods.min()  # strictly later, at least a period
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-3)  # 2 us of 2 ms
    # ROS time: the newest state is behind the probe's clock by its delivery, not ahead
    lag = ros.probe.get_clock().now().nanoseconds - stamps[-1]
    assert 0 <= lag < 1e9, lag
