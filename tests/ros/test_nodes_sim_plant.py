# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""sim_plant node: equilibrium start, bad commands dropped and counted, watchdog, lockstep."""

import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
import numpy as np  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from ccpr_ros import conversions, qos  # noqa: E402
from ccpr_ros.core.config import load_rig  # noqa: E402
from ccpr_ros.nodes.sim_plant import SimPlantNode  # noqa: E402

START = np.array([1.8, 0.3, -0.3])


def _setup(ros, **overrides):
    node = ros.add(SimPlantNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    commands = ros.probe.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
    assert ros.spin_until(lambda: commands.get_subscription_count() > 0)
    return node, commands


def _command(names, u):
    return conversions.joint_state_msg(names, conversions.time_msg(0), effort=np.asarray(u))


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


def test_bad_commands_are_dropped_and_counted(ros):
    rig = load_rig()
    node, commands = _setup(ros)
    joints = list(rig.joints)
    hold = node._u.copy()
    bad = [
        _command(joints[:3], [1.0, 1.0, 1.0]),                            # missing joint
        _command(joints[:3] + ['winch_9'], [1.0] * 4),                    # unknown joint
        _command(joints + ['winch_9'], [1.0] * 5),                        # extra joint
        _command(joints, [1.0, 1.0, 1.0]),                                # wrong length
        _command(joints, [1.0, np.nan, 1.0, 1.0]),                        # NaN
    ]
    for k, msg in enumerate(bad, start=1):
        commands.publish(msg)
        assert ros.spin_until(lambda: node._dropped == k), f'command {k} not dropped'
    assert node._commands == 0
    np.testing.assert_allclose(node._u, hold)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    watchdog = statuses['sim_plant: command watchdog']
    assert watchdog.level == b'\x01'
    assert {kv.key: kv.value for kv in watchdog.values}['dropped commands'] == '5'
    # a good command in another joint order is applied by name
    order = [3, 2, 1, 0]
    commands.publish(_command([joints[i] for i in order], np.array([1.0, 2.0, 3.0, 4.0])[order]))
    assert ros.spin_until(lambda: node._commands == 1)
    np.testing.assert_allclose(node._u, [1.0, 2.0, 3.0, 4.0])


def test_watchdog_zeroes_voltage(ros):
    rig = load_rig()
    node, commands = _setup(ros, command_timeout=0.05)
    commands.publish(_command(rig.joints, [2.0, 2.0, 2.0, 2.0]))
    assert ros.spin_until(lambda: node._commands == 1)
    np.testing.assert_allclose(node._applied_voltage(), 2.0)
    assert ros.spin_until(lambda: node._watchdog_tripped, timeout=2.0)
    np.testing.assert_allclose(node._applied_voltage(), 0.0)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    assert statuses['sim_plant: command watchdog'].level == b'\x02'
    commands.publish(_command(rig.joints, [2.0, 2.0, 2.0, 2.0]))
    assert ros.spin_until(lambda: not node._watchdog_tripped)


def test_disable_gives_zero_voltage(ros):
    rig = load_rig()
    node, commands = _setup(ros)
    client = ros.probe.create_client(SetBool, 'sim_plant/enable')
    assert ros.spin_until(client.service_is_ready)
    future = client.call_async(SetBool.Request(data=False))
    assert ros.spin_until(future.done)
    assert future.result().success
    commands.publish(_command(rig.joints, [2.0, 2.0, 2.0, 2.0]))
    assert ros.spin_until(lambda: node._commands == 1)
    np.testing.assert_allclose(node._applied_voltage(), 0.0)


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
        msg = _command(rig.joints, node._plant.hold_voltage)
        msg.header.stamp = states[-1].header.stamp
        commands.publish(msg)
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
    msg.wrench.force = Vector3(x=0.0, y=40.0, z=0.0)
    pub.publish(msg)
    assert ros.spin_until(lambda: np.any(node._extra_force))
    assert ros.spin_until(lambda: node._state.position[1] - y0 > 2e-3, timeout=3.0)
    # a force in another frame is ignored
    msg.header.frame_id = 'map'
    msg.wrench.force = Vector3(x=0.0, y=-400.0, z=0.0)
    pub.publish(msg)
    ros.spin_for(0.1)
    np.testing.assert_allclose(node._extra_force, [0.0, 40.0, 0.0])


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
