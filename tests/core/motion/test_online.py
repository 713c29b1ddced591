# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Trajectories: the paper's straight trapezoid in closed form and the online re-planner.

Every check is a number: boundary values, the duration formula, the path limits sampled
densely, straightness, finite differences between position, velocity and acceleration, and
continuity of the reference when goals change while the carrier moves.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig, TrajectoryLimits
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError, TrapezoidalMove

START = np.array([1.8, 0.3, -0.3])  # paper section III
END = np.array([1.2, 0.9, -0.9])
DT = 0.002  # [s] the configured 500 Hz control period
SPEED_TOL = 1 + 1e-6  # relative slack on limits for rounding in ruckig and the frame turn


@pytest.fixture(scope='module', params=['configured', 'half-second ramp'])
def limits(request) -> TrajectoryLimits:
    """The shipped limits, and a 0.5 s ramp (another reading of the untimed trapezoid)."""
    # the paper's path speed (config/scenarios/paper.yaml; the rig's default is slower)
    configured = dataclasses.replace(load_rig().trajectory, max_speed=0.417)
    if request.param == 'configured':
        return configured
    return dataclasses.replace(configured, max_acceleration=2 * configured.max_speed)


def run(planner: OnlinePlanner, steps: int) -> dict[str, np.ndarray]:
    """Advance ``steps`` times; stack positions, velocities, accelerations and done flags."""
    states = [planner.update() for _ in range(steps)]
    return {'p': np.array([s.position for s in states]),
            'v': np.array([s.velocity for s in states]),
            'a': np.array([s.acceleration for s in states]),
            'done': np.array([s.done for s in states])}


def run_until_done(planner: OnlinePlanner, max_steps: int = 20000) -> dict[str, np.ndarray]:
    states = []
    while not planner.done:
        states.append(planner.update())
        assert len(states) < max_steps, 'planner never came to rest'
    return {'p': np.array([s.position for s in states]).reshape(-1, 3),
            'v': np.array([s.velocity for s in states]).reshape(-1, 3),
            'a': np.array([s.acceleration for s in states]).reshape(-1, 3)}


def assert_within_limits(track: dict[str, np.ndarray], lim: TrajectoryLimits) -> None:
    """Path speed and path acceleration norms, and the discrete continuity they imply."""
    speed = np.linalg.norm(track['v'], axis=-1)
    accel = np.linalg.norm(track['a'], axis=-1)
    assert speed.max() <= lim.max_speed * SPEED_TOL
    assert accel.max() <= lim.max_acceleration * SPEED_TOL
    # Velocity is continuous: between samples it changes by at most a_max * dt.
    dv = np.linalg.norm(np.diff(track['v'], axis=0), axis=-1)
    assert dv.max(initial=0.0) <= lim.max_acceleration * DT * SPEED_TOL
    dp = np.linalg.norm(np.diff(track['p'], axis=0), axis=-1)
    assert dp.max(initial=0.0) <= lim.max_speed * DT * SPEED_TOL


# -- TrapezoidalMove ---------------------------------------------------------------------------


def test_paper_move_with_configured_limits(limits):
    v, a = limits.max_speed, limits.max_acceleration
    move = TrapezoidalMove(START, END, v, a)
    assert v == pytest.approx(0.417)  # paper section III, read as the path speed
    assert move.length == pytest.approx(0.6 * math.sqrt(3), abs=1e-15)
    np.testing.assert_allclose(move.direction, np.array([-1, 1, -1]) / math.sqrt(3), atol=1e-15)
    assert move.length > v * v / a  # long enough to cruise: a trapezoid, not a triangle
    assert move.accel_time == pytest.approx(v / a, rel=1e-14)
    assert move.duration == pytest.approx(1.0392304845 / v + v / a, abs=1e-9)
    assert move.peak_speed == v
    assert move.cruise_time == pytest.approx(move.duration - 2 * v / a, abs=1e-12)


def test_paper_move_with_the_proposed_half_second_ramp():
    # doc/model.md (the paper gives no timing): t_a = t_d = 0.5 s gives
    # T = 1.0392 / 0.417 + 0.5 = 2.99 s.
    move = TrapezoidalMove(START, END, 0.417, 0.834)
    assert move.accel_time == pytest.approx(0.5, abs=1e-12)
    assert move.duration == pytest.approx(2.99, abs=0.005)
    assert move.duration == pytest.approx(1.0392304845 / 0.417 + 0.5, abs=1e-9)


@pytest.mark.parametrize('length', [1e-4, 0.05, 0.2085, 0.2086, 0.5, 1.0392, 3.0])
def test_duration_formula(length):
    v, a = 0.417, 0.834  # v^2 / a = 0.2085 m: the shortest line that reaches v
    move = TrapezoidalMove([0, 0, 0], [0, length, 0], v, a)
    if length >= v * v / a:
        assert move.duration == pytest.approx(length / v + v / a, rel=1e-14)
        assert move.peak_speed == v
        assert move.accel_time == pytest.approx(v / a, rel=1e-14)
    else:
        assert move.duration == pytest.approx(2 * math.sqrt(length / a), rel=1e-14)
        assert move.peak_speed == pytest.approx(math.sqrt(length * a), rel=1e-14)
        assert move.cruise_time == 0.0
    t = np.linspace(0.0, move.duration, 20001)
    _, vel, _ = move.sample(t)
    assert np.linalg.norm(vel, axis=-1).max() == pytest.approx(move.peak_speed, rel=1e-3)


@pytest.mark.parametrize('end', [END, START + [0.0, 0.0, -0.1], START + [0.3, 0.0, 0.0]])
def test_boundary_values_and_holds(end):
    move = TrapezoidalMove(START, end, 0.417, 0.834)
    p, v, a = move.sample(0.0)
    np.testing.assert_array_equal(p, START)
    np.testing.assert_array_equal(v, 0.0)
    p, v, a = move.sample(move.duration)
    np.testing.assert_array_equal(p, end)
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    p, v, a = move.sample(np.array([-5.0, -1e-9]))
    np.testing.assert_array_equal(p, [START, START])
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    p, v, a = move.sample(np.array([move.duration + 1e-9, move.duration + 100.0]))
    np.testing.assert_array_equal(p, [end, end])
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)


@pytest.mark.parametrize('end', [END, START + [0.0, 0.0, -0.1]])
def test_limits_and_straightness_sampled_densely(end):
    v_max, a_max = 0.417, 0.834
    move = TrapezoidalMove(START, end, v_max, a_max)
    t = np.linspace(-0.5, move.duration + 0.5, 200001)
    p, v, a = move.sample(t)
    assert np.linalg.norm(v, axis=-1).max() <= v_max * (1 + 1e-15)
    assert np.linalg.norm(a, axis=-1).max() <= a_max * (1 + 1e-15)
    # Every sample lies on the segment: no distance off the line, and between the ends.
    rel = p - START
    s = rel @ move.direction
    off = rel - s[:, None] * move.direction
    assert np.linalg.norm(off, axis=-1).max() < 1e-12
    assert s.min() >= -1e-12 and s.max() <= move.length + 1e-12
    # Speed points along the line, never backwards.
    assert (v @ move.direction).min() >= 0.0


@pytest.mark.parametrize('end', [END, START + [0.0, 0.0, -0.1]])
def test_velocity_and_acceleration_are_time_derivatives(end):
    move = TrapezoidalMove(START, end, 0.417, 0.834)
    h = 1e-5
    t = np.linspace(-0.2, move.duration + 0.2, 5001)
    switches = np.array([0.0, move.accel_time, move.duration - move.accel_time, move.duration])
    smooth = np.abs(t[:, None] - switches).min(axis=1) > 2 * h
    t = t[smooth]
    p_plus, v_plus, _ = move.sample(t + h)
    p_minus, v_minus, _ = move.sample(t - h)
    _, v, a = move.sample(t)
    # Central differences are exact on quadratics, so only rounding remains (~1e-16 / h).
    np.testing.assert_allclose((p_plus - p_minus) / (2 * h), v, atol=1e-9)
    np.testing.assert_allclose((v_plus - v_minus) / (2 * h), a, atol=1e-9)
    # Integrating the sampled velocity reproduces the displacement (trapezoid rule).
    tt = np.linspace(0.0, move.duration, 100001)
    _, vv, _ = move.sample(tt)
    disp = np.trapezoid(vv, tt, axis=0) if hasattr(np, 'trapezoid') else np.trapz(vv, tt, axis=0)
    np.testing.assert_allclose(disp, end - START, atol=1e-7)


def test_zero_length_move():
    move = TrapezoidalMove(START, START, 0.417, 0.834)
    assert move.duration == 0.0 and move.length == 0.0 and move.peak_speed == 0.0
    np.testing.assert_array_equal(move.direction, 0.0)
    p, v, a = move.sample(np.array([-1.0, 0.0, 1.0]))
    np.testing.assert_array_equal(p, [START] * 3)
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)


def test_sample_shapes():
    move = TrapezoidalMove(START, END, 0.417, 0.834)
    assert all(x.shape == (3,) for x in move.sample(1.0))
    assert all(x.shape == (7, 3) for x in move.sample(np.linspace(0, 3, 7)))
    assert all(x.shape == (2, 4, 3) for x in move.sample(np.zeros((2, 4))))


@pytest.mark.parametrize('kwargs, name', [
    ({'start': [np.nan, 0.3, -0.3]}, 'start'),
    ({'end': [1.2, 0.9]}, 'end'),
    ({'end': [[1.2, 0.9, -0.9]]}, 'end'),
    ({'end': 'far'}, 'end'),
    ({'max_speed': 0.0}, 'max_speed'),
    ({'max_speed': -0.4}, 'max_speed'),
    ({'max_speed': math.nan}, 'max_speed'),
    ({'max_acceleration': math.inf}, 'max_acceleration'),
    ({'max_acceleration': None}, 'max_acceleration'),
])
def test_move_bad_input(kwargs, name):
    args = {'start': START, 'end': END, 'max_speed': 0.417, 'max_acceleration': 0.834, **kwargs}
    with pytest.raises(TrajectoryError, match=name) as info:
        TrapezoidalMove(**args)
    assert isinstance(info.value, ValueError)


def test_move_rejects_nan_time():
    with pytest.raises(TrajectoryError, match='finite'):
        TrapezoidalMove(START, END, 0.417, 0.834).sample(np.nan)


# -- OnlinePlanner -----------------------------------------------------------------------------


def test_planner_from_rest_is_the_paper_trapezoid(limits):
    planner = OnlinePlanner(DT, limits, START)
    assert planner.done
    duration = planner.set_target(END)
    move = TrapezoidalMove(START, END, limits.max_speed, limits.max_acceleration)
    assert duration == move.duration and planner.time_to_go == move.duration
    steps = math.ceil(move.duration / DT) + 50
    track = run(planner, steps)
    p, v, a = move.sample(DT * np.arange(1, steps + 1))
    np.testing.assert_allclose(track['p'], p, atol=1e-12)
    np.testing.assert_allclose(track['v'], v, atol=1e-12)
    np.testing.assert_allclose(track['a'], a, atol=1e-12)
    np.testing.assert_array_equal(track['p'][-1], END)
    assert track['done'][-1] and planner.time_to_go == 0.0 and planner.distance_to_go == 0.0
    # done switches on exactly when the duration has passed.
    assert np.argmax(track['done']) + 1 == math.ceil(move.duration / DT - 1e-9)


@pytest.mark.parametrize('switch_time', [0.2, 1.2, 2.7])  # accelerating, cruising, braking
@pytest.mark.parametrize('target', [[1.5, 0.2, -0.5], [2.4, 0.9, -0.2], [1.8, 0.3, -0.3],
                                    [1.0, 1.1, -1.1]])
def test_replan_while_moving_is_continuous_and_within_limits(limits, switch_time, target):
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    before = run(planner, round(switch_time / DT))
    old = planner.state
    assert np.linalg.norm(old.velocity) > 0.05  # really moving
    planner.set_target(target)
    assert not planner.done and planner.time_to_go > 0.0
    p0, v0, _ = planner.preview(0.0)
    # The new plan starts where the old reference is: no jump in position or velocity.
    p_new, v_new, _ = planner.preview(np.array([0.0, 1e-9]))
    assert np.abs(p_new[1] - old.position).max() < 1e-9
    assert np.abs(v_new[1] - old.velocity).max() < 1e-9
    np.testing.assert_array_equal(p0, old.position)
    after = run_until_done(planner)
    both = {k: np.concatenate([before[k], after[k]]) for k in ('p', 'v', 'a')}
    assert_within_limits(both, limits)
    # Per-axis acceleration never beyond a_max either (implied by the norm, asserted anyway).
    assert np.abs(after['a']).max() <= limits.max_acceleration * SPEED_TOL
    np.testing.assert_array_equal(after['p'][-1], target)
    held = run(planner, 100)
    np.testing.assert_array_equal(held['p'], np.tile(target, (100, 1)))
    assert held['done'].all() and np.all(held['v'] == 0.0) and np.all(held['a'] == 0.0)


def test_replanned_velocity_and_acceleration_are_time_derivatives(limits):
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 600)
    planner.set_target([1.5, 0.2, -0.5])
    h = 1e-6
    t = np.linspace(2 * h, planner.time_to_go - 2 * h, 3001)
    p_plus, v_plus, _ = planner.preview(t + h)
    p_minus, v_minus, _ = planner.preview(t - h)
    _, v, a = planner.preview(t)
    np.testing.assert_allclose((p_plus - p_minus) / (2 * h), v, atol=1e-7)
    # Acceleration is piecewise constant (unlimited jerk): compare away from its switches.
    fd = (v_plus - v_minus) / (2 * h)
    smooth = np.all(np.abs(fd - a) < 1e-6, axis=1)
    assert smooth.mean() > 0.99
    _, _, a_plus = planner.preview(t + h)
    _, _, a_minus = planner.preview(t - h)
    kinks = np.any(a_plus != a_minus, axis=1)
    assert np.all(smooth | kinks)


def test_goal_further_along_the_line_keeps_the_line(limits):
    """A goal in the direction of motion continues the straight trapezoid (one axis in ruckig)."""
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(START + 0.5 * (END - START))
    run(planner, 400)
    planner.set_target(END)
    track = run_until_done(planner)
    d = (END - START) / np.linalg.norm(END - START)
    rel = track['p'] - START
    off = rel - (rel @ d)[:, None] * d
    assert np.linalg.norm(off, axis=-1).max() < 1e-12
    speed = np.linalg.norm(track['v'], axis=-1)
    assert speed.max() == pytest.approx(limits.max_speed, rel=1e-9)  # cruises at v_max again
    assert_within_limits(track, limits)
    np.testing.assert_array_equal(track['p'][-1], END)


def circle(t: np.ndarray | float) -> np.ndarray:
    """Moving object: 0.2 m radius circle about the box centre, 0.2 m/s, 0.2 m/s^2 centripetal."""
    t = np.asarray(t, dtype=float)
    return np.stack([1.5 + 0.2 * np.cos(t), 0.6 + 0.2 * np.sin(t), np.full_like(t, -0.6)], -1)


# Each goal is planned to be reached at rest, so in steady state the reference trails the object
# by about its braking distance v^2 / (2 a_max) plus the distance the object moves in one goal
# period. Measured at v = 0.2 m/s with goals at 20 Hz: 0.0332 m for a_max = 0.834 m/s^2 (bound
# 0.0340), 0.0207 m for 1.668 (0.0220), 0.0492 m for 0.5 (0.0500).
GOAL_PERIOD = 0.05  # [s]
OBJECT_SPEED = 0.2  # [m/s]


def circle_lag_bound(max_acceleration: float) -> float:
    return OBJECT_SPEED ** 2 / (2 * max_acceleration) + OBJECT_SPEED * GOAL_PERIOD


def test_follows_a_goal_stream_on_a_moving_circle(limits):
    planner = OnlinePlanner(DT, limits, circle(0.0))
    per_goal = round(GOAL_PERIOD / DT)  # goals at 20 Hz
    steps, lags, tracks = 0, [], []
    for k in range(300):  # 15 s
        goal_time = k * GOAL_PERIOD
        before = planner.state
        planner.set_target(circle(goal_time))
        p0, v0, _ = planner.preview(np.array([1e-12]))
        assert np.abs(p0[0] - before.position).max() < 1e-9
        assert np.abs(v0[0] - before.velocity).max() < 1e-9
        track = run(planner, per_goal)
        tracks.append(track)
        steps += per_goal
        if goal_time > 5.0:  # after the start-up transient
            t = DT * np.arange(steps - per_goal + 1, steps + 1)
            lags.append(np.linalg.norm(track['p'] - circle(t), axis=-1).max())
    whole = {key: np.concatenate([tr[key] for tr in tracks]) for key in ('p', 'v', 'a')}
    assert_within_limits(whole, limits)
    assert max(lags) < circle_lag_bound(limits.max_acceleration)
    # The reference really travels with the object: mean speed close to the object's 0.2 m/s.
    assert np.linalg.norm(whole['v'][2500:], axis=-1).mean() == pytest.approx(0.2, rel=0.05)
    # The stream ends: the last goal is reached and held.
    last = circle(299 * GOAL_PERIOD)
    run_until_done(planner)
    np.testing.assert_array_equal(planner.state.position, last)


def test_stop_brakes_at_a_max_and_holds(limits):
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 600)  # cruising
    moving = planner.state
    speed = np.linalg.norm(moving.velocity)
    assert speed == pytest.approx(limits.max_speed, rel=1e-12)
    t_stop = planner.stop()
    assert planner.stopping and planner.target is None
    # Unlimited jerk: a straight deceleration at a_max, v / a long, v^2 / (2 a) far.
    assert t_stop == pytest.approx(speed / limits.max_acceleration, rel=1e-9)
    track = run_until_done(planner)
    assert_within_limits(track, limits)
    accel = np.linalg.norm(track['a'][:-1], axis=-1)
    np.testing.assert_allclose(accel, limits.max_acceleration, rtol=1e-9)
    rest = planner.state
    assert rest.done and not planner.stopping
    np.testing.assert_array_equal(rest.velocity, 0.0)
    travel = rest.position - moving.position
    assert np.linalg.norm(travel) == pytest.approx(speed ** 2 / (2 * limits.max_acceleration),
                                                   rel=1e-9)
    np.testing.assert_allclose(travel / np.linalg.norm(travel), moving.velocity / speed,
                               atol=1e-12)
    held = run(planner, 200)
    np.testing.assert_array_equal(held['p'], np.tile(rest.position, (200, 1)))
    assert held['done'].all()


def test_stop_while_turning_and_stop_at_rest(limits):
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 300)
    planner.set_target([1.5, 0.2, -0.5])
    run(planner, 100)  # now on a curved ruckig plan
    planner.stop()
    track = run_until_done(planner)
    assert_within_limits(track, limits)
    np.testing.assert_array_equal(planner.state.velocity, 0.0)
    assert planner.stop() == 0.0 and planner.done  # stopping at rest is a no-op


def test_reset_holds_without_jump(limits):
    measured = np.array([1.4, 0.5, -0.7])
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 200)
    state = planner.reset(measured)
    np.testing.assert_array_equal(state.position, measured)
    assert state.done and planner.target is None and planner.time_to_go == 0.0
    held = run(planner, 10)
    np.testing.assert_array_equal(held['p'], np.tile(measured, (10, 1)))
    np.testing.assert_array_equal(held['v'], 0.0)
    # A goal equal to the held position is reached at once.
    assert planner.set_target(measured) == 0.0 and planner.done


def test_live_limit_change_applies_from_the_next_goal(limits):
    reference = OnlinePlanner(DT, limits, START)
    reference.set_target(END)
    unchanged = run_until_done(reference)
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    before = run(planner, 500)
    slow = dataclasses.replace(limits, max_speed=0.2)
    planner.set_limits(slow)
    assert planner.limits is slow
    # The move under way keeps its plan, sample for sample.
    after = run_until_done(planner)
    np.testing.assert_array_equal(np.concatenate([before['p'], after['p']]), unchanged['p'])
    # The next goal, planned from the moving reference, brakes to the new limit and keeps it.
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 500)
    planner.set_limits(slow)
    planner.set_target(END)
    track = run_until_done(planner)
    speed = np.linalg.norm(track['v'], axis=-1)
    # Brakes at a_max to the new speed, then never exceeds it.
    t_brake = (limits.max_speed - 0.2) / limits.max_acceleration
    k = math.ceil(t_brake / DT) + 1
    assert np.all(np.diff(speed[:k]) <= 1e-12)
    assert speed[k:].max() <= 0.2 * SPEED_TOL
    assert_within_limits(track, limits)
    np.testing.assert_array_equal(track['p'][-1], END)


def test_jerk_limited_plans(limits):
    jerky = dataclasses.replace(limits, max_jerk=5.0)
    planner = OnlinePlanner(DT, jerky, START)
    planner.set_target(END)
    first = run(planner, 700)
    old = planner.state
    planner.set_target([1.5, 0.2, -0.5])
    _, _, a0 = planner.preview(np.array([1e-12]))
    assert np.abs(a0[0] - old.acceleration).max() < 1e-9  # acceleration continuous too
    second = run_until_done(planner)
    # From rest the jerk-limited plan is still the straight line.
    d = (END - START) / np.linalg.norm(END - START)
    rel = first['p'] - START
    assert np.linalg.norm(rel - (rel @ d)[:, None] * d, axis=-1).max() < 1e-12
    both = {k: np.concatenate([first[k], second[k]]) for k in ('p', 'v', 'a')}
    assert_within_limits(both, jerky)
    jerk = np.linalg.norm(np.diff(both['a'], axis=0), axis=-1) / DT
    assert jerk.max() <= jerky.max_jerk * SPEED_TOL
    np.testing.assert_array_equal(second['p'][-1], [1.5, 0.2, -0.5])


@pytest.mark.parametrize('target', [[np.nan, 0.0, -0.5], [1.0, 0.5], [[1.0, 0.5, -0.5]],
                                    [1.0, math.inf, -0.5], None, 'home'])
def test_bad_target_raises_and_keeps_the_plan(limits, target):
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 100)
    before = planner.time_to_go
    with pytest.raises(TrajectoryError, match='target') as info:
        planner.set_target(target)
    assert isinstance(info.value, ValueError)
    assert planner.time_to_go == before
    np.testing.assert_array_equal(planner.target, END)


@pytest.mark.parametrize('field, value', [('max_speed', 0.0), ('max_acceleration', -1.0),
                                          ('max_jerk', -1.0), ('max_speed', math.nan)])
def test_bad_limits_raise(limits, field, value):
    bad = dataclasses.replace(limits, **{field: value})
    with pytest.raises(TrajectoryError, match=f'trajectory.{field}'):
        OnlinePlanner(DT, bad, START)
    planner = OnlinePlanner(DT, limits, START)
    with pytest.raises(TrajectoryError, match=f'trajectory.{field}'):
        planner.set_limits(bad)
    assert planner.limits is limits


@pytest.mark.parametrize('dt', [0.0, -0.002, math.nan])
def test_bad_time_step_raises(limits, dt):
    with pytest.raises(TrajectoryError, match='dt'):
        OnlinePlanner(dt, limits, START)


def test_bad_start_raises(limits):
    with pytest.raises(TrajectoryError, match='position'):
        OnlinePlanner(DT, limits, [0.0, math.nan, 0.0])


@pytest.mark.parametrize('side', [[0.0, 0.0, -0.3], [0.3, 0.3, 0.3], [0.5, -0.5, 0.5]])
def test_turn_at_full_speed_is_never_slower_than_stop_and_go(limits, side):
    """Goal across (or behind) the motion while cruising: braking first keeps the limits exact."""
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, round(1.5 / DT))
    moving = planner.state
    speed = np.linalg.norm(moving.velocity)
    assert speed == pytest.approx(limits.max_speed, rel=1e-12)
    goal = moving.position + np.array(side)
    duration = planner.set_target(goal)
    stop_point = moving.position + moving.velocity * speed / (2 * limits.max_acceleration)
    stop_and_go = speed / limits.max_acceleration + TrapezoidalMove(
        stop_point, goal, limits.max_speed, limits.max_acceleration).duration
    assert duration <= stop_and_go + 1e-12
    track = run_until_done(planner)
    assert_within_limits(track, limits)
    np.testing.assert_array_equal(track['p'][-1], goal)


def test_random_replans_hold_the_limits_exactly(limits):
    """Seeded stress: goals and stops at random instants, limits checked on every plan."""
    rng = np.random.default_rng(2026)
    low, high = np.array([0.3, 0.2, -1.0]), np.array([2.7, 1.0, -0.2])
    planner = OnlinePlanner(DT, limits, rng.uniform(low, high))
    track = {'p': [], 'v': [], 'a': []}
    for _ in range(60):
        before = planner.state
        if rng.random() < 0.2:
            planner.stop()
        else:
            planner.set_target(rng.uniform(low, high))
        p0, v0, _ = planner.preview(np.array([1e-12]))
        assert np.abs(p0[0] - before.position).max() < 1e-9
        assert np.abs(v0[0] - before.velocity).max() < 1e-9
        _, v, a = planner.preview(np.linspace(0.0, planner.time_to_go, 300))
        assert np.linalg.norm(v, axis=-1).max() <= limits.max_speed * SPEED_TOL
        assert np.linalg.norm(a, axis=-1).max() <= limits.max_acceleration * SPEED_TOL
        part = run(planner, int(rng.integers(1, 400)))
        for key in track:
            track[key].append(part[key])
    assert_within_limits({k: np.concatenate(v) for k, v in track.items()}, limits)


def test_core_module_imports_no_ros():
    import subprocess
    import sys
    code = ('import sys, ccpr_ros.core.motion; '
            "print([m for m in sys.modules if m.startswith(('rclpy', 'rosidl')) "
            "or m.endswith(('_msgs', '_srvs'))])")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == '[]'


@pytest.mark.parametrize('max_jerk', [1.0, 5.0, 50.0])
def test_jerk_limited_random_replans_hold_every_limit(limits, max_jerk):
    """Seeded stream of goals and stops under a jerk limit: |v|, |a| and |j| all within limits."""
    jerky = dataclasses.replace(limits, max_jerk=max_jerk)
    rng = np.random.default_rng(7)
    low, high = np.array([0.3, 0.2, -1.0]), np.array([2.7, 1.0, -0.2])
    planner = OnlinePlanner(DT, jerky, rng.uniform(low, high))
    parts = []
    for _ in range(40):
        before = planner.state
        if rng.random() < 0.15:
            planner.stop()
        else:
            planner.set_target(rng.uniform(low, high))
        p0, v0, a0 = planner.preview(np.array([1e-12]))
        assert np.abs(p0[0] - before.position).max() < 1e-9
        assert np.abs(v0[0] - before.velocity).max() < 1e-9
        # ruckig solves jerk-limited profiles to ~1e-8 in acceleration (seen: 4e-8 m/s^2)
        assert np.abs(a0[0] - before.acceleration).max() < 1e-6
        parts.append(run(planner, int(rng.integers(1, 400))))
    goal = planner.target
    parts.append(run_until_done(planner))
    track = {k: np.concatenate([part[k] for part in parts]) for k in ('p', 'v', 'a')}
    assert_within_limits(track, jerky)
    jerk = np.linalg.norm(np.diff(track['a'], axis=0), axis=-1) / DT
    assert jerk.max() <= max_jerk * SPEED_TOL
    if goal is not None:
        np.testing.assert_array_equal(track['p'][-1], goal)


def test_jerk_limited_lowered_speed_limit(limits):
    jerky = dataclasses.replace(limits, max_jerk=5.0)
    planner = OnlinePlanner(DT, jerky, START)
    planner.set_target(END)
    run(planner, round(1.2 / DT))
    planner.set_limits(dataclasses.replace(jerky, max_speed=0.2))
    planner.set_target(END)  # the new limits apply from the next goal
    assert not planner.waiting
    speed = np.linalg.norm(run_until_done(planner)['v'], axis=-1)
    slow = np.argmax(speed <= 0.2 * SPEED_TOL)
    assert 0 < slow and speed[slow:].max() <= 0.2 * SPEED_TOL
    assert np.all(np.diff(speed[:slow]) <= 1e-12)  # cruising (a = 0): it only slows down
    np.testing.assert_array_equal(planner.state.position, END)


def test_a_goal_that_cannot_be_planned_yet_waits_on_the_current_plan(limits, monkeypatch):
    """The waiting mechanism (jerk limit only): old plan goes on, retries, then the new goal."""
    import ccpr_ros.core.motion.online as trajectory  # where OnlinePlanner finds _plan
    planner = OnlinePlanner(DT, limits, START)
    planner.set_target(END)
    run(planner, 300)
    real_plan, calls = trajectory._plan, []

    def refuse_twice(*args):
        calls.append(args[0].copy())
        if len(calls) <= 2:
            raise trajectory._Deferred('test')
        return real_plan(*args)

    monkeypatch.setattr(trajectory, '_plan', refuse_twice)
    move = TrapezoidalMove(START, END, limits.max_speed, limits.max_acceleration)
    goal = np.array([1.5, 0.2, -0.5])
    estimate = planner.set_target(goal)
    assert planner.waiting and not planner.done
    np.testing.assert_array_equal(planner.target, goal)
    assert estimate > planner.time_to_go
    # Until the retry succeeds the reference stays on the old straight move.
    old = run(planner, trajectory._RETRY_STEPS)
    p, _, _ = move.sample(DT * np.arange(301, 301 + trajectory._RETRY_STEPS))
    np.testing.assert_allclose(old['p'], p, atol=1e-12)
    assert len(calls) == 2 and planner.waiting  # retried once after _RETRY_STEPS, refused
    rest = run(planner, trajectory._RETRY_STEPS)
    assert len(calls) == 3 and not planner.waiting
    track = {k: np.concatenate([old[k], rest[k], v]) for k, v in run_until_done(planner).items()}
    assert_within_limits(track, limits)
    np.testing.assert_array_equal(planner.state.position, goal)
