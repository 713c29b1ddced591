# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The safety supervisor in the core: envelope and braking distance, the command gate, the
plausibility checks, and the controlled stop run against the plant models (physics: the stop
brakes within its deceleration, holds still, keeps the ropes taut)."""

import math

import numpy as np
import pytest

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.safety import braking, checks, supervisor as safety
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.control.pd import PdController
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.plants import make_plant
from ccpr_ros.core.safety.checks import CommandGate, SetpointCheck, StateJumpCheck
from ccpr_ros.core.safety.envelope import Envelope
from ccpr_ros.core.safety.supervisor import SafetySupervisor, State
from ccpr_ros.core.model.readout import rope_tensions
from ccpr_ros.core.model.statics import (elastic_winch_reference, required_rope_force,
                                         tension_distribution)

CENTRE = np.array([1.5, 0.6, -0.6])


@pytest.fixture(scope='module')
def rig():
    return load_rig()


@pytest.fixture(scope='module')
def fenced(rig):
    """The shipped rig with one keep-out box (a lamp hanging in the middle of the box)."""
    return rig.replace({'safety.keep_out': [1.3, 0.4, -0.5, 1.7, 0.8, -0.2]})


def test_envelope_limits(rig, fenced):
    env = Envelope(rig)
    m, depth = rig.safety.envelope_margin, rig.safety.min_depth
    assert env.violation(CENTRE) is None
    # each face, just inside and just outside
    for axis, (low, high) in enumerate(zip(env.low, env.high)):
        for edge, outward in ((low, -1.0), (high, 1.0)):
            p = CENTRE.copy()
            p[axis] = edge - outward * 1e-6
            assert env.violation(p) is None, (axis, edge)
            p[axis] = edge + outward * 1e-6
            assert 'outside the envelope' in env.violation(p), (axis, edge)
    assert env.low == pytest.approx((m, m, -rig.box[2] + m))
    assert env.high[2] == pytest.approx(-depth)
    assert 'anchor' in env.violation([0.05, 0.05, -0.05])
    assert 'not finite' in env.violation([math.nan, 0.6, -0.6])
    assert 'keep-out box 0' in Envelope(fenced).violation([1.5, 0.6, -0.3])
    # The goal workspace lies inside the envelope: every workspace point passes.
    rng = np.random.default_rng(4)
    points = rng.uniform([0, 0, -1.2], [3, 1.2, 0], (20000, 3))
    inside = kinematics.in_workspace(points, fenced)
    fenced_env = Envelope(fenced)
    assert inside.sum() > 10000
    assert all(fenced_env.violation(p) is None for p in points[inside])


def test_path_violation_finds_crossings(fenced):
    env = Envelope(fenced)
    assert env.path_violation([1.0, 0.6, -0.35], [1.2, 0.6, -0.35]) is None
    assert 'keep-out box 0' in env.path_violation([1.0, 0.6, -0.35], [2.0, 0.6, -0.35])
    # both ends clear of the anchor of cable_4, the straight path between them not
    a, b = [0.105, 0.021, -0.031], [0.021, 0.105, -0.031]
    assert env.violation(a) is None and env.violation(b) is None
    assert 'anchor' in env.path_violation(a, b)
    assert 'outside the envelope' in env.path_violation(CENTRE, [1.5, 0.6, 0.1])


def test_config_keeps_the_workspace_inside_the_envelope(rig):
    with pytest.raises(ConfigError, match='safety.envelope_margin .* less than workspace.margin'):
        rig.replace({'safety.envelope_margin': 0.06})
    with pytest.raises(ConfigError, match='limits.max_speed'):
        rig.replace({'trajectory.max_speed': 0.6})
    with pytest.raises(ConfigError, match='safety.max_speed'):
        rig.replace({'safety.max_speed': 0.4})
    with pytest.raises(ConfigError, match='6 numbers per box'):
        rig.replace({'safety.keep_out': [1.0, 2.0, 3.0]})
    with pytest.raises(ConfigError, match='minimum must be below its maximum'):
        rig.replace({'safety.keep_out': [1.0, 0.5, -0.5, 0.9, 0.6, -0.4]})


def test_stopping_point_is_the_braking_distance():
    p = (1.0, 0.5, -0.5)
    v = (0.3, -0.4, 0.0)  # 0.5 m/s
    q = braking.stopping_point(p, v, 2.5)
    assert np.linalg.norm(np.subtract(q, p)) == pytest.approx(0.5 ** 2 / 5.0)
    assert np.cross(np.subtract(q, p), v) == pytest.approx(np.zeros(3), abs=1e-15)
    # with the jerk limit: half a ramp time more at the initial speed
    q = braking.stopping_point(p, v, 2.5, 25.0)
    assert np.linalg.norm(np.subtract(q, p)) == pytest.approx(0.05 + 0.5 * 0.1 / 2)


@pytest.mark.parametrize('speed', [0.4, 0.1, 0.02])
def test_jerk_limited_stop_integrates_to_its_stopping_distance(speed):
    stop = braking.BrakingStop([1.0, 0.5, -0.5], [0.0, 0.0, -speed], 2.5, t0=0.0, jerk=25.0)
    t = np.linspace(0.0, stop.duration + 0.05, 20001)
    samples = [stop.sample(tk) for tk in t]
    p = np.array([s[0] for s in samples])
    v = np.array([s[1] for s in samples])
    a = np.array([s[2] for s in samples])
    # position, velocity and acceleration are consistent (finite differences), the deceleration
    # never exceeds its limit nor changes faster than the jerk, and it ends at rest at the
    # distance stopping_distance gives
    np.testing.assert_allclose(np.gradient(p[:, 2], t)[2:-2], v[2:-2, 2], atol=1e-5)
    np.testing.assert_allclose(np.gradient(v[:, 2], t)[2:-2], a[2:-2, 2], atol=1e-2)
    assert np.abs(a).max() <= 2.5 + 1e-12
    assert np.abs(np.diff(a[:, 2]) / np.diff(t)).max() <= 25.0 * 1.001
    assert np.all(v[:, 2] <= 1e-15)  # never reverses
    assert p[-1, 2] == pytest.approx(-0.5 - braking.stopping_distance(speed, 2.5, 25.0),
                                     abs=1e-12)


def test_braking_stop_kinematics():
    stop = braking.BrakingStop([1.0, 0.5, -0.5], [0.0, 0.4, 0.0], 2.0, t0=3.0)
    assert stop.duration == pytest.approx(0.2)
    t = 3.0 + np.linspace(0.0, 0.3, 301)
    samples = [stop.sample(tk) for tk in t]
    p = np.array([s[0] for s in samples])
    v = np.array([s[1] for s in samples])
    # velocity is the derivative of position; speed falls at 2 m/s^2 to zero and stays there
    np.testing.assert_allclose(np.gradient(p[:, 1], t)[1:190], v[1:190, 1], rtol=1e-3)
    assert np.all(np.diff(v[:, 1]) <= 1e-12)
    np.testing.assert_allclose(p[-1], [1.0, 0.5 + 0.04, -0.5])
    np.testing.assert_allclose(v[-1], 0.0)


def test_command_gate_accepts_only_answers_to_recent_states():
    gate = CommandGate(timeout=0.1, period=0.002)
    for k in range(100):
        gate.published(10**9 + k * 2_000_000)
    newest = gate.newest
    assert gate.rejection(newest) is None
    assert gate.rejection(newest - 2_000_000) is None
    assert 'future' in gate.rejection(newest + 1)
    assert 'answers no state' in gate.rejection(newest - 1)
    assert 'older' in gate.rejection(newest - 200_000_000)
    gate.published(newest)  # a re-sent state (lockstep kick) changes nothing
    assert gate.newest == newest and gate.rejection(newest) is None


def test_state_jump_check(rig):
    check = StateJumpCheck(rig)
    # twice the no-load speed of eq. 3: G theta_dd + L theta_d = U_max at theta_dd = 0
    from ccpr_ros.core.model.actuator import ActuatorModel
    act = ActuatorModel.from_rig(rig)
    assert check.max_rate == pytest.approx(2 * rig.motor.voltage_limit / act.L[0])
    theta = kinematics.winch_angles(CENTRE, rig)
    assert check.rejection(0, theta, np.zeros(4)) is None
    # what the winches can do in 2 ms passes; 2 rad does not; nor an impossible speed
    assert check.rejection(2_000_000, theta + 0.02, np.full(4, 10.0)) is None
    assert 'jumped' in check.rejection(4_000_000, theta + [2.0, 0.0, 0.0, 0.0], np.zeros(4))
    assert 'speed' in check.rejection(4_000_000, theta, [0.0, 100.0, 0.0, 0.0])
    assert 'before' in check.rejection(1_000_000, theta, np.zeros(4))
    # a rogue stamped in the future of the receiver's clock cannot become the reference
    assert 'future' in check.rejection(10**12, theta, np.zeros(4), now_ns=5_000_000)
    assert check.rejection(6_000_000, theta, np.zeros(4), now_ns=5_000_000) is None
    # after a long gap (a restarted plant) a large change is possible again
    assert check.rejection(2_000_000_000, theta + 2.0, np.zeros(4)) is None


def test_setpoint_check(rig):
    check = SetpointCheck(rig)
    p = CENTRE
    theta = kinematics.winch_angles(p, rig)
    assert check.rejection(theta, np.zeros(4)) is None
    # a whole move's reference passes, sample after sample (warm-started fit)
    for q in np.linspace([1.8, 0.3, -0.3], [1.2, 0.9, -0.9], 400):
        assert check.rejection(kinematics.winch_angles(q, rig), np.zeros(4)) is None
    assert 'envelope' in check.rejection(kinematics.winch_angles([1.5, 0.6, -0.01], rig),
                                         np.zeros(4))
    assert 'fit no carrier' in check.rejection(theta + [1.0, -1.0, 0.5, 0.0], np.zeros(4))
    assert 'faster' in check.rejection(theta, [20.0, 0.0, 0.0, 0.0])


def test_disturbance_rejection(rig):
    assert checks.disturbance_rejection([6.0, 5.0, -5.0], rig) is None
    assert 'safety.max_disturbance = 10 N' in checks.disturbance_rejection([1e6, 0, 0], rig)
    # finite components whose norm overflows are above the limit, and say so
    assert 'safety.max_disturbance' in checks.disturbance_rejection([1e308, 1e308, 0.0], rig)
    assert 'not finite' in checks.disturbance_rejection([float('nan'), 0.0, 0.0], rig)


def test_what_the_ropes_hold_near_the_middle_of_the_box(rig):
    """The physical meaning of the shipped safety.max_disturbance (10 N): in the middle of the
    box (x within 0.5 m, y and z within 0.2 m of the centre) the ropes hold it at rest in every
    direction with positive tensions below tension_max (measured there: 23.7 N); nearer the
    walls less (a force they cannot hold slackens a rope, and the supervisor stops)."""
    from ccpr_ros.core.model.statics import required_rope_force, tension_distribution
    rng = np.random.default_rng(8)
    points = CENTRE + rng.uniform([-0.5, -0.2, -0.2], [0.5, 0.2, 0.2], (40, 3))
    directions = rng.normal(size=(40, 3))
    directions = np.vstack([directions / np.linalg.norm(directions, axis=1, keepdims=True),
                            [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0]]])
    held = 2 * rig.safety.max_disturbance
    for p in points:
        for d in directions:
            force = required_rope_force(np.zeros(3), held * d, rig)
            result = tension_distribution(p, force, rig, tension_min=0.0)
            assert result.margin >= 0.0, (p, d, result.tensions)


def _run_stop(rig, model, velocity, duration=1.5):
    """The supervisor's stop on a plant moving at ``velocity`` through the box centre."""
    plant = make_plant(model, rig)
    plant.reset(CENTRE)
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    # bring the carrier (and the winches) up to speed with the ideal winch motion
    if model == 'elastic':
        plant.set_state(velocity=velocity)
    rates = kinematics.winch_rates(CENTRE, velocity, rig)
    plant.set_state(theta_dot=rates)
    state = plant.state
    sup.check(0.0, state.theta, state.position, state.velocity)
    sup.command_applied(0.0)
    assert sup.trip('test', 'stop now', 0.0)
    assert sup.state is State.STOPPING
    period = rig.control.period
    samples = []
    for k in range(int(duration / period)):
        state = plant.state
        sup.check(state.t, state.theta, state.position, state.velocity,
                  rope_tensions(state, model), state.slack)
        u = sup.output(state.t, np.full(4, 99.0), state.theta, state.theta_dot)
        plant.locked = sup.brakes
        state = plant.step(u, period)
        samples.append((state.t, state.position.copy(), state.velocity.copy(),
                        rope_tensions(state, model)))
    return sup, samples


@pytest.mark.parametrize('model', ['elastic', 'paper'])
def test_controlled_stop_brakes_within_its_deceleration_and_holds(rig, model):
    v0 = np.array([0.2, -0.15, 0.1])
    sup, samples = _run_stop(rig, model, v0)
    t = np.array([s[0] for s in samples])
    p = np.array([s[1] for s in samples])
    tensions = np.array([s[3] for s in samples])
    assert sup.state is State.HOLDING
    speed = np.linalg.norm(np.gradient(p, t, axis=0), axis=1)
    # Never faster than at the trip; at rest after the braking time plus the PD's settling.
    stop_time = np.linalg.norm(v0) / rig.safety.braking_deceleration + \
        rig.safety.braking_deceleration / rig.safety.braking_jerk
    assert speed.max() <= np.linalg.norm(v0) * 1.1
    # What still moves after the braking is the carrier swinging on its elastic ropes (that mode
    # is lightly damped, about 0.9 1/s): well under a tenth of the speed at the trip.
    settled = t >= stop_time + 0.5
    assert speed[settled].max() < 0.1 * np.linalg.norm(v0)
    # It stops close to where braking at the deceleration takes it (the PD's lag adds a few mm)
    speed0 = np.linalg.norm(v0)
    expected = CENTRE + v0 / speed0 * braking.stopping_distance(
        speed0, rig.safety.braking_deceleration, rig.safety.braking_jerk)
    assert np.linalg.norm(p[-1] - expected) < 0.01
    if model == 'elastic':
        # the ropes stay taut (the paper model's projections can be negative: no tensions)
        assert tensions.min() > 0.0
        assert tensions.max() < rig.rope.tension_max


def _cruise_then_stop(rig, trip_point, direction, how, speed=0.3, after=1.5):
    """The elastic plant under the PD law of eq. 20 (no feedforward, as shipped), following a
    reference that reaches ``speed`` along ``direction`` in 0.15 s and cruises through
    ``trip_point``, where the supervisor takes over: ``how`` = 'disable' (~/enable false) or
    'trip'. Returns (carrier at the trip, samples (t, p, tensions) after it, supervisor)."""
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    t_acc, cruise = 0.15, 0.6
    start = np.asarray(trip_point) - d * speed * cruise
    plant = make_plant('elastic', rig)
    plant.reset(start)
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    pd = PdController.from_rig(rig)
    t_trip = t_acc / 2.0 + cruise
    at_trip, after_trip = None, []
    for _ in range(int((t_trip + after) / rig.control.period)):
        state = plant.state
        t = state.t
        sup.check(t, state.theta, state.position, state.velocity,
                  rope_tensions(state, 'elastic'), state.slack)
        if at_trip is None and t >= t_trip:
            at_trip = state.position.copy()
            if how == 'disable':
                assert sup.set_enabled(False, t)[0]
            else:
                assert sup.trip('test', 'stop now', t)
        tau = min(t, t_acc)
        along = speed * tau * tau / (2.0 * t_acc) + speed * (t - tau)
        theta, rate, _ = elastic_winch_reference(start + d * along, d * speed * tau / t_acc,
                                                 d * speed / t_acc * (t < t_acc), rig)
        sup.command_applied(t)
        u = sup.output(t, pd.command(theta, rate, state.theta, state.theta_dot)[0],
                       state.theta, state.theta_dot)
        plant.locked = sup.brakes
        state = plant.step(u, rig.control.period)
        if at_trip is not None:
            after_trip.append((state.t, state.position.copy(), rope_tensions(state, 'elastic')))
    return at_trip, after_trip, sup


@pytest.mark.parametrize('how', ['disable', 'trip'])
@pytest.mark.parametrize('depth', [0.33, 0.56, 0.75])
@pytest.mark.parametrize('direction', [(-1.0, 1.0, -1.0), (0.0, 0.0, -1.0)])
def test_the_supervisor_takes_over_a_moving_carrier_bumplessly(rig, how, depth, direction):
    """The stop after a disable or a trip at 0.3 m/s keeps the ropes within 1.5 x the static
    tension at that spot (the issue's target). The bump was the loss of the PD's holding
    voltage at the switch: without the taken-over load voltage the peak was 1.76 x at 0.56 m
    and 0.75 m along (-1, 1, -1) (measured); with it, 1.40 x at most over these cases."""
    at_trip, samples, sup = _cruise_then_stop(rig, np.array([1.5, 0.6, -depth]), direction,
                                              how)
    weight = required_rope_force(np.zeros(3), np.zeros(3), rig)
    static = tension_distribution(at_trip, weight, rig).tensions.max()
    tensions = np.array([s[2] for s in samples])
    p = np.array([s[1] for s in samples])
    assert tensions.max() <= 1.5 * static, (tensions.max(), static)
    assert tensions.min() > 0.0  # taut throughout
    assert sup.state is (State.DISABLED if how == 'disable' else State.HOLDING)
    # at rest where braking takes it: 0.3 m/s at 2.5 m/s^2 and 25 m/s^3 needs 33 mm; the
    # elastic carrier settles within a few mm of that on its ropes
    stop = braking.stopping_distance(0.3, rig.safety.braking_deceleration,
                                    rig.safety.braking_jerk)
    assert abs(np.linalg.norm(p[-1] - at_trip) - stop) < 0.006
    assert np.linalg.norm(p[-1] - p[-50]) < 1e-3  # still over the last 0.1 s


def test_trips_latch_and_reset_blends_in(rig):
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    theta = kinematics.winch_angles(CENTRE, rig)
    sup.check(0.0, theta, CENTRE, np.zeros(3))
    assert sup.state is State.WAITING
    sup.command_applied(0.0)
    assert sup.state is State.FOLLOWING and sup.applies_commands
    u = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(sup.output(0.0, u, theta, np.zeros(4)), u)
    # a breach: speed
    sup.check(0.002, theta, CENTRE, np.array([0.0, 0.0, -0.8]))
    assert sup.state is State.STOPPING and sup.trips[0].cause == safety.SPEED
    assert 'safety.max_speed' in sup.fault_text()
    # latched: commands are not applied, re-enable is refused, a second trip of the same cause
    # adds nothing
    assert not np.allclose(sup.output(0.004, u, theta, np.zeros(4)), u)
    ok, message = sup.set_enabled(True, 0.004)
    assert ok and 'already' in message or not ok
    assert not sup.trip(safety.SPEED, 'again', 0.004)
    ok, message = sup.reset(0.01)
    assert ok and 'carrier speed' in message and sup.state is State.FOLLOWING
    # the blend: at the start the supervisor's hold, after enable_ramp the command
    at_start = sup.output(0.01, u, theta, np.zeros(4))
    assert np.abs(at_start).max() < 0.1
    later = sup.output(0.01 + rig.safety.enable_ramp, u, theta, np.zeros(4))
    np.testing.assert_array_equal(later, u)
    assert sup.reset(0.02) == (True, 'no faults latched')


def test_watchdog_counts_unanswered_states_only(rig):
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    theta = kinematics.winch_angles(CENTRE, rig)
    sup.command_applied(0.0)
    # the plant itself stalled for 2 s: no state went out, nothing to answer: no trip
    sup.state_published(10.0)
    sup.check(0.0, theta, CENTRE, np.zeros(3), wall=10.05)
    assert sup.state is State.FOLLOWING
    sup.check(0.0, theta, CENTRE, np.zeros(3), wall=10.11)
    assert sup.state is State.HOLDING and sup.trips[0].cause == safety.WATCHDOG  # at rest


def test_disable_brakes_and_a_non_finite_state_faults(rig):
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    theta = kinematics.winch_angles(CENTRE, rig)
    sup.command_applied(0.0)
    assert sup.set_enabled(False, 0.0)[0] and sup.brakes and sup.state is State.DISABLED
    np.testing.assert_array_equal(sup.output(0.0, np.ones(4), theta, np.zeros(4)), 0.0)
    assert sup.set_enabled(True, 0.1)[0] and not sup.brakes
    sup.check(0.2, theta, [math.nan, 0.6, -0.6], np.zeros(3))
    assert sup.state is State.FAULTED and sup.brakes and not sup.trips[0].controlled
    assert not sup.set_enabled(True, 0.3)[0]


def test_slack_longer_than_the_timeout_trips(rig):
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    theta = kinematics.winch_angles(CENTRE, rig)
    sup.command_applied(0.0)
    slack = [False, True, False, False]
    t = 0.0
    while t <= rig.safety.slack_timeout:
        sup.check(t, theta, CENTRE, np.zeros(3), [50.0, 0.0, 50.0, 50.0], slack)
        assert sup.state is State.FOLLOWING
        t += 0.01
    sup.check(t + 0.01, theta, CENTRE, np.zeros(3), [50.0, 0.0, 50.0, 50.0], slack)
    assert sup.trips[0].cause == safety.SLACK and 'cable_2' in sup.trips[0].detail
    sup2 = SafetySupervisor(rig, watchdog_timeout=0.1)
    sup2.command_applied(0.0)
    sup2.check(0.0, theta, CENTRE, np.zeros(3), [50.0, 400.0, 50.0, 50.0], None)
    assert sup2.trips[0].cause == safety.TENSION


def test_braking_distance_trips_before_the_wall(rig):
    sup = SafetySupervisor(rig, watchdog_timeout=0.1)
    env = Envelope(rig)
    sup.command_applied(0.0)
    theta = kinematics.winch_angles(CENTRE, rig)
    v = np.array([0.5, 0.0, 0.0])
    distance = braking.stopping_distance(0.5, rig.safety.braking_deceleration,
                                        rig.safety.braking_jerk)
    just_fits = np.array([env.high[0] - distance - 1e-4, 0.6, -0.6])
    sup.check(0.0, theta, just_fits, v)
    assert sup.state is State.FOLLOWING
    sup.check(0.002, theta, just_fits + [2e-4, 0.0, 0.0], v)
    assert sup.trips[0].cause == safety.BRAKING and 'would stop at' in sup.trips[0].detail


def test_state_problem(rig):
    theta = kinematics.winch_angles(CENTRE, rig)
    assert checks.state_problem(theta, np.zeros(4), CENTRE, np.zeros(3), rig) is None
    assert 'not finite' in checks.state_problem(theta, np.zeros(4), [0, np.nan, 0], np.zeros(3),
                                                rig)
    assert 'out of the box' in checks.state_problem(theta, np.zeros(4), [243.0, 0.6, -0.6],
                                                    np.zeros(3), rig)
    assert 'speed' in checks.state_problem(theta, np.zeros(4), CENTRE, [0, 0, 100.0], rig)
