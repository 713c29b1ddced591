# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""pd_controller node: one command per joint_states with the eq. 20 voltage; live gains."""

import pytest

pytest.importorskip('rclpy')

import numpy as np  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from ccpr_ros.ros import conversions, qos  # noqa: E402
from ccpr_ros.core.model import kinematics  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.pd_controller import PdControllerNode  # noqa: E402


P = np.array([1.5, 0.6, -0.6])
THETA = kinematics.winch_angles(P, load_rig())  # winch angles of a carrier in the box
#: the probe node plays the plant and inverse_kinematics
PROBE = {'joint_states': 'probe', 'winch_setpoint': 'probe'}


def _setup(ros, **overrides):
    node = ros.add(PdControllerNode(sources=PROBE, context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    commands = ros.listen(JointState, 'motor_commands')
    setpoints = ros.probe.create_publisher(JointTrajectory, 'winch_setpoint', qos.COMMAND_PUB)
    states = ros.probe.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    assert ros.spin_until(lambda: setpoints.get_subscription_count() > 0
                          and states.get_subscription_count() > 0
                          and node.count_subscribers('motor_commands') > 0)
    return node, commands, setpoints, states


def _state(joints, theta, dtheta, t):
    return conversions.joint_state_msg(joints, conversions.time_msg(t), theta, dtheta,
                                       np.zeros(4))


def test_holds_measured_position_without_setpoint(ros):
    rig = load_rig()
    node, commands, _, states = _setup(ros)
    theta = THETA.copy()
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.0))
    assert ros.spin_until(lambda: len(commands) == 1)
    np.testing.assert_allclose(commands[0].effort, np.zeros(4), atol=1e-12)
    # the hold target is the first measured position, so an offset now pulls back to it
    states.publish(_state(rig.joints, theta + 1e-3, np.zeros(4), 1.002))
    assert ros.spin_until(lambda: len(commands) == 2)
    np.testing.assert_allclose(commands[1].effort, -rig.control.kp * 1e-3, rtol=1e-9)


def test_one_command_per_state_with_eq20_value(ros):
    rig = load_rig()
    # The setpoint must stay fresh for all five states: on a loaded host they came more than
    # the shipped 0.1 s after it, and the node rightly held it with zero rate (its own test:
    # test_stale_state_raises_error_and_stale_setpoint_holds).
    node, commands, setpoints, states = _setup(ros, setpoint_timeout=30.0)
    joints = list(rig.joints)
    theta_ref = THETA.copy()
    rate_ref = np.array([0.5, -0.2, 0.1, 0.0])
    # the setpoint is sent in a different joint order: the node must reorder by name
    order = [2, 0, 3, 1]
    msg = conversions.winch_setpoint_msg([joints[i] for i in order], theta_ref[order],
                                         rate_ref[order], np.zeros(4), conversions.time_msg(0))
    setpoints.publish(msg)
    assert ros.spin_until(lambda: node._setpoint is not None)
    rng = np.random.default_rng(3)
    expected = []
    for k in range(5):
        theta = theta_ref + rng.normal(0.0, 0.005, 4)
        dtheta = rng.normal(0.0, 0.3, 4)
        states.publish(_state(joints, theta, dtheta, 1.0 + k * 0.002))
        assert ros.spin_until(lambda: len(commands) == k + 1)
        u = rig.control.kp * (theta_ref - theta) + rig.control.kd * (rate_ref - dtheta)
        expected.append(np.clip(u, -rig.motor.voltage_limit, rig.motor.voltage_limit))
    assert len(commands) == 5
    for msg, u in zip(commands, expected):
        assert list(msg.name) == joints
        np.testing.assert_allclose(msg.effort, u, rtol=1e-12, atol=1e-12)
    assert commands[-1].header.stamp == conversions.time_msg(1.008)


def test_saturation_is_reported_per_motor(ros):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros)
    theta = THETA.copy()
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, theta, np.zeros(4),
                                                     np.zeros(4), conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    states.publish(_state(rig.joints, theta - np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(4), 1.0))
    assert ros.spin_until(lambda: len(commands) == 1)
    assert commands[0].effort[0] == pytest.approx(rig.motor.voltage_limit)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    assert statuses['pd_controller: winch_1 saturation'].level == b'\x01'
    assert statuses['pd_controller: winch_2 saturation'].level == b'\x00'


def test_bad_live_gain_refused_and_old_kept(ros):
    node, _, _, _ = _setup(ros)
    old = node.get_parameter('control.kp').value
    result = node.set_parameters([Parameter('control.kp', value=[600.0, -1.0, 600.0, 600.0])])[0]
    assert not result.successful
    assert 'control.kp[1]' in result.reason and '-1.0' in result.reason
    assert list(node.get_parameter('control.kp').value) == list(old)
    np.testing.assert_allclose(node._controller.kp, old)
    # a good change is applied to the controller
    result = node.set_parameters([Parameter('control.kd', value=[5.0, 5.0, 5.0, 5.0])])[0]
    assert result.successful
    np.testing.assert_allclose(node._controller.kd, 5.0)
    # geometry is read-only at run time
    result = node.set_parameters([Parameter('carrier.mass', value=6.0)])[0]
    assert not result.successful


def test_stale_state_raises_error_and_stale_setpoint_holds(ros):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros, state_timeout=0.05, setpoint_timeout=0.05)
    theta = THETA.copy()
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, theta, np.full(4, 0.5),
                                                     np.zeros(4), conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    ros.spin_for(0.1)  # the setpoint is now stale: its rate must no longer be commanded
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.0))
    assert ros.spin_until(lambda: len(commands) == 1)
    np.testing.assert_allclose(commands[0].effort, np.zeros(4), atol=1e-12)
    assert ros.spin_until(lambda: node._state_stale, timeout=2.0)
    statuses = {s.name: s for s in node._diagnostics.publish().status}
    assert statuses['pd_controller: control loop'].level == b'\x02'


def test_lockstep_waits_for_the_setpoint_of_the_same_instant(ros):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros, wait_for_setpoint='always',
                                               setpoint_wait=0.05)
    theta = THETA.copy()

    def setpoint(offset, t):
        return conversions.winch_setpoint_msg(rig.joints, theta + offset, np.zeros(4),
                                              np.zeros(4), conversions.time_msg(t))

    setpoints.publish(setpoint(0.0, 1.0))
    assert ros.spin_until(lambda: node._setpoint is not None)
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.002))
    ros.spin_for(0.02)
    assert commands == []  # waits for the reference of t = 1.002
    setpoints.publish(setpoint(0.01, 1.002))
    assert ros.spin_until(lambda: len(commands) == 1)
    np.testing.assert_allclose(commands[0].effort, rig.control.kp * 0.01, rtol=1e-12)
    # no setpoint for t = 1.004: answered with the latest one after setpoint_wait
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.004))
    assert ros.spin_until(lambda: len(commands) == 2, timeout=2.0)
    np.testing.assert_allclose(commands[1].effort, rig.control.kp * 0.01, rtol=1e-12)
    assert node._sync_timeouts == 1


def test_feedforward_adds_the_core_model_voltage(ros):
    from ccpr_ros.core.model import kinematics
    from ccpr_ros.core.control.feedforward import winch_feedforward
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros)
    assert node.set_parameters([Parameter('control.feedforward', value=True)])[0].successful
    p = np.array([1.5, 0.6, -0.6])
    v = np.array([0.2, -0.2, 0.1])
    a = np.array([0.5, 0.3, -0.2])
    theta_ref = kinematics.winch_angles(p, rig)
    rate_ref = kinematics.winch_rates(p, v, rig)
    accel_ref = kinematics.winch_accelerations(p, v, a, rig)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, theta_ref, rate_ref, accel_ref,
                                                     conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    states.publish(_state(rig.joints, theta_ref, rate_ref, 1.0))  # on the reference: PD = 0
    assert ros.spin_until(lambda: len(commands) == 1)
    expected, p_used = winch_feedforward(theta_ref, rate_ref, accel_ref, rig)
    np.testing.assert_allclose(p_used, p, atol=1e-9)  # the Cartesian reference is recovered
    np.testing.assert_allclose(commands[0].effort, np.clip(expected, -rig.motor.voltage_limit,
                                                           rig.motor.voltage_limit), rtol=1e-9)
    assert np.any(np.abs(commands[0].effort) > 0.1)


def test_auto_wait_stops_when_the_plant_does_not_wait(ros):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros, use_sim_time=True)
    assert node._sync  # auto + use_sim_time
    theta = THETA.copy()
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, theta, np.zeros(4), np.zeros(4),
                                                     conversions.time_msg(1.0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.002))
    ros.spin_for(0.01)
    assert commands == []
    # the plant goes on without a command (real_time_factor mode): answer at once from now on
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.004))
    assert ros.spin_until(lambda: len(commands) == 1)
    assert not node._sync
    states.publish(_state(rig.joints, theta, np.zeros(4), 1.006))
    assert ros.spin_until(lambda: len(commands) == 2)


def test_implausible_joint_states_are_not_answered(ros):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros)
    states.publish(_state(rig.joints, THETA, np.zeros(4), 1.0))
    assert ros.spin_until(lambda: len(commands) == 1)
    # a rogue stream 2 rad off, 2 ms later, and a sample with an impossible speed
    counts = node._log.counts
    states.publish(_state(rig.joints, THETA + [2.0, 0.0, 0.0, 0.0], np.zeros(4), 1.002))
    assert ros.spin_until(lambda: counts.get('implausible joint_states') == 1)
    states.publish(_state(rig.joints, THETA, [0.0, 200.0, 0.0, 0.0], 1.004))
    assert ros.spin_until(lambda: counts.get('implausible joint_states') == 2)
    assert len(commands) == 1
    # the plant's own next sample is answered (the winches moved what they can in 4 ms)
    states.publish(_state(rig.joints, THETA + 0.01, np.zeros(4), 1.006))
    assert ros.spin_until(lambda: len(commands) == 2)
    assert commands[-1].header.stamp == conversions.time_msg(1.006)


@pytest.mark.parametrize('where, words', [
    ([1.5, 0.6, -0.01], 'envelope'),       # 1 cm below the anchor plane (a rogue setpoint)
    ([1.5, 0.6, -1.19], 'envelope'),       # below the floor of the box
    ([3.1, 0.6, -0.6], 'envelope'),        # outside the box
    (None, 'fit no carrier'),              # four angles no point has
])
def test_setpoints_outside_the_envelope_are_refused_and_the_last_good_held(ros, where, words):
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, THETA, np.full(4, 0.1),
                                                     np.zeros(4), conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    bad = THETA + [1.0, -1.0, 0.5, 0.0] if where is None else \
        kinematics.winch_angles(np.array(where), rig)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, bad, np.zeros(4), np.zeros(4),
                                                     conversions.time_msg(0.002)))
    assert ros.spin_until(lambda: node._log.counts.get('setpoint outside the envelope') == 1)
    assert words in node._last_error, node._last_error
    theta_ref, rate_ref, _ = node._setpoint
    np.testing.assert_allclose(theta_ref, THETA)
    np.testing.assert_allclose(rate_ref, 0.0)  # held: no rate


def test_a_consistent_setpoint_far_away_is_refused_as_a_jump_and_the_last_good_held(ros):
    """A fabricated winch_setpoint 0.7 m away, inside the envelope and consistent (four angles
    of one carrier position): refused, as is one far from the measured state."""
    rig = load_rig()
    node, commands, setpoints, states = _setup(ros)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, THETA, np.zeros(4),
                                                     np.zeros(4), conversions.time_msg(0)))
    assert ros.spin_until(lambda: node._setpoint is not None)
    far = kinematics.winch_angles(P + [0.7, 0.0, 0.0], rig)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, far, np.zeros(4), np.zeros(4),
                                                     conversions.time_msg(0.002)))
    assert ros.spin_until(lambda: node._log.counts.get('setpoint jump') == 1)
    assert 'jumps' in node._last_error and 'safety.max_speed' in node._last_error
    np.testing.assert_allclose(node._setpoint[0], THETA)
    np.testing.assert_allclose(node._setpoint[1], 0.0)
    # a measured state, then a set-point of a carrier 0.3 m away, 10 s later (as continuous
    # as the widest window allows, but far from the measured state)
    states.publish(_state(rig.joints, THETA, np.zeros(4), 0.004))
    assert ros.spin_until(lambda: len(commands) == 1)
    lead = kinematics.winch_angles(P + [0.3, 0.0, 0.0], rig)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, lead, np.zeros(4), np.zeros(4),
                                                     conversions.time_msg(10.0)))
    assert ros.spin_until(lambda: node._log.counts.get('setpoint jump') == 2)
    assert 'from the measured state' in node._last_error, node._last_error
    # the plant's own reference, a step at the speed limit from the last good one: followed
    step = kinematics.winch_angles(P + [0.001, 0.0, 0.0], rig)
    setpoints.publish(conversions.winch_setpoint_msg(rig.joints, step, np.zeros(4), np.zeros(4),
                                                     conversions.time_msg(0.006)))
    assert ros.spin_until(lambda: np.allclose(node._setpoint[0], step))
    assert node._log.counts.get('setpoint jump') == 2


def test_joint_states_from_another_node_are_ignored_and_named(ros):
    from rclpy.node import Node
    rig = load_rig()
    node, commands, _, _ = _setup(ros)
    rogue = ros.add(Node('rogue', context=ros.context))
    fake = rogue.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    assert ros.spin_until(lambda: fake.get_subscription_count() > 0)
    for k in range(5):
        fake.publish(_state(rig.joints, THETA, np.zeros(4), 1.0 + 0.002 * k))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: node.sources.ignored('joint_states') == 5)
    assert commands == []  # never answered
    status = [s for s in node._statuses() if s[0] == 'sources'][0]
    assert status[1] == b'\x02' and '/rogue (GID ' in status[2], status


def test_unstable_gains_are_refused_live_and_at_start(ros):
    from ccpr_ros.core.rig.errors import ConfigError
    node, _, _, _ = _setup(ros)
    for kp, kd in (([13500.0] * 4, None), (None, [70.0] * 4)):
        changes = [Parameter('control.kp', value=kp)] if kp else []
        changes += [Parameter('control.kd', value=kd)] if kd else []
        result = node.set_parameters_atomically(changes)
        assert not result.successful
        assert 'unstable at 500 Hz' in result.reason and 'spectral radius' in result.reason
    np.testing.assert_allclose(node._controller.kp, 600.0)
    np.testing.assert_allclose(node._controller.kd, 10.0)
    # above the static bound the descriptor refuses it already
    result = node.set_parameters([Parameter('control.kp', value=[1e308] * 4)])[0]
    assert not result.successful
    result = node.set_parameters([Parameter('use_sim_time', value=True)])[0]
    assert not result.successful and 'read-only' in result.reason
    with pytest.raises(ConfigError, match='unstable at 500 Hz'):
        PdControllerNode(sources=PROBE, context=ros.context, parameter_overrides=[
            Parameter('control.kd', value=[70.0] * 4)])
