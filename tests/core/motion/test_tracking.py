# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Following a moving subject (core/motion/tracking.py): the planner's reference against
the subject's true motion, in simulated time (500 Hz ticks, goals at 20 Hz, exact stamps).

Physics against physics: the reference is compared with the subject's own trajectory, its
limits are sampled every tick, and the fit is checked on motions whose derivatives are known.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion.tracking import SubjectFilter, TrackingSettings

RIG = load_rig()
DT = RIG.control.period
GOAL_EVERY = 25  # ticks: goals at 20 Hz
CENTRE = np.array([1.5, 0.6, -0.6])
TOL = 1 + 1e-6


def circle(t: float, radius: float = 0.25, speed: float = 0.25) -> np.ndarray:
    w = speed / radius
    return CENTRE + radius * np.array([np.cos(w * t), np.sin(w * t), 0.0])


def fly(subject, seconds: float, limits=RIG.trajectory, start=None, goals_until=np.inf):
    """Tick a planner fed with the subject's stamped goals; return the reference and truth."""
    planner = OnlinePlanner(DT, limits, subject(0.0) if start is None else start)
    ref = {'p': [], 'v': [], 'a': [], 'truth': []}
    for k in range(int(round(seconds / DT))):
        t = k * DT
        if k % GOAL_EVERY == 0 and t < goals_until:
            planner.track(subject(t), t, now=t)
        state = planner.update()
        for key, value in zip('pva', (state.position, state.velocity, state.acceleration)):
            ref[key].append(value)
        ref['truth'].append(subject(t + DT))
    out = {key: np.array(value) for key, value in ref.items()}
    out['planner'] = planner
    return out


def assert_within(track, limits) -> None:
    speed = np.linalg.norm(track['v'], axis=1)
    accel = np.linalg.norm(track['a'], axis=1)
    assert speed.max() <= limits.max_speed * TOL
    assert accel.max() <= limits.max_acceleration * TOL
    dv = np.linalg.norm(np.diff(track['v'], axis=0), axis=1)
    assert dv.max() <= limits.max_acceleration * DT * TOL  # velocity continuous
    dp = np.linalg.norm(np.diff(track['p'], axis=0), axis=1)
    assert dp.max() <= limits.max_speed * DT * TOL
    if limits.max_jerk > 0.0:
        da = np.linalg.norm(np.diff(track['a'], axis=0), axis=1)
        assert da.max() <= limits.max_jerk * DT * (1 + 1e-3)


@pytest.mark.parametrize('jerk', [0.0, 20.0])
def test_circling_subject_is_followed_without_lag(jerk):
    """0.25 m/s on a 0.25 m circle, goals at 20 Hz (the issue's case): after the first lap
    the reference is within a fraction of a millimetre of the subject, at its speed."""
    limits = dataclasses.replace(RIG.trajectory, max_jerk=jerk)
    track = fly(circle, 12.0, limits)
    settled = np.arange(len(track['p'])) * DT > 2 * np.pi  # after one lap
    distance = np.linalg.norm(track['p'] - track['truth'], axis=1)[settled]
    speed = np.linalg.norm(track['v'], axis=1)[settled]
    p95 = np.percentile(distance, 95)
    # Goal: p95 <= 10 mm (the carrier adds its own tracking error to this in the graph).
    assert p95 < (1e-3 if jerk == 0.0 else 5e-3), f'p95 {p95 * 1e3:.2f} mm'
    assert 0.6 * 0.25 <= speed.min() and speed.max() <= 1.4 * 0.25
    assert np.abs(speed / 0.25 - 1.0).max() < 0.1  # in fact within 10 %
    assert_within(track, limits)


@pytest.mark.parametrize('deceleration', [0.5, 1.0])
def test_a_subject_that_stops_is_stopped_on_without_overshoot(deceleration):
    """Straight at 0.25 m/s, then braking to rest: the reference stops on it, at most 5 mm past."""
    start, u, v0, t_brake = np.array([1.0, 0.6, -0.6]), np.array([1.0, 0.0, 0.0]), 0.25, 2.0
    t_rest = t_brake + v0 / deceleration
    stop = start + u * (v0 * t_brake + v0 * v0 / (2 * deceleration))

    def subject(t):
        if t < t_brake:
            return start + u * v0 * t
        if t < t_rest:
            tau = t - t_brake
            return start + u * (v0 * t_brake + v0 * tau - 0.5 * deceleration * tau * tau)
        return stop

    track = fly(subject, 5.0)
    overshoot = float(((track['p'] - stop) @ u).max())
    assert overshoot <= 5e-3, f'{overshoot * 1e3:.2f} mm past the stop'
    assert track['planner'].done
    np.testing.assert_allclose(track['p'][-1], stop, atol=1e-12)
    assert not track['v'][-1].any()
    assert_within(track, RIG.trajectory)


def test_a_jump_is_an_ordinary_move():
    """A far new goal during a stream: the same plan as set_target from that state."""
    jump_at = 100 * GOAL_EVERY
    far = np.array([0.6, 0.9, -0.9])
    planner = OnlinePlanner(DT, RIG.trajectory, circle(0.0))
    for k in range(jump_at):
        if k % GOAL_EVERY == 0:
            planner.track(circle(k * DT), k * DT, now=k * DT)
        planner.update()
    state = planner.state
    twin = OnlinePlanner(DT, RIG.trajectory, state.position)
    twin._p, twin._v, twin._a = state.position, state.velocity, state.acceleration  # same state
    duration = planner.track(far, jump_at * DT, now=jump_at * DT)
    assert not planner.subject.moving
    assert duration == pytest.approx(twin.set_target(far), abs=1e-12)
    for _ in range(int(duration / DT) + 2):
        a, b = planner.update(), twin.update()
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)
    assert planner.done and np.array_equal(planner.state.position, far)


def test_single_goals_are_the_paper_trapezoid():
    """One goal (stamp 0, as from ros2 topic pub), then another much later: ordinary moves."""
    start, end = np.array([1.8, 0.3, -0.3]), np.array([1.2, 0.9, -0.9])
    planner = OnlinePlanner(DT, RIG.trajectory, start)
    twin = OnlinePlanner(DT, RIG.trajectory, start)
    assert planner.track(end, 0.0) == twin.set_target(end)
    while not planner.done:
        np.testing.assert_array_equal(planner.update().position, twin.update().position)
    assert planner.track(start, 0.0) == pytest.approx(twin.set_target(start))  # stamp not later


def test_lost_subject_stops_on_its_predicted_path():
    """Goals stop coming while the subject moves: the reference comes to rest within the
    coast and the predicted stop, never running on."""
    track = fly(circle, 8.0, goals_until=5.0)
    last = circle(4.95)  # the last goal
    planner = track['planner']
    assert planner.done
    # 1.5 goal periods on its acceleration and 2.5 coasting at 0.25 m/s, then a stop at
    # max(|a|, a_max / 4) (tracking._STOP_SHARE)
    bound = 0.25 * 4.0 * 0.05 + 0.25 ** 2 / (2 * 0.25 * RIG.trajectory.max_acceleration)
    assert 0.9 * bound <= np.linalg.norm(planner.state.position - last) <= 1.03 * bound
    assert_within(track, RIG.trajectory)


def test_filter_is_exact_on_a_parabola_and_starts_over_on_jumps_and_gaps():
    f = SubjectFilter(TrackingSettings())
    p0, v, a = np.array([1.0, 0.5, -0.5]), np.array([0.2, -0.1, 0.05]), np.array([0.3, 0.2, 0.0])
    for k in range(6):
        t = 10.0 + 0.05 * k
        est = f.add(p0 + v * (t - 10) + 0.5 * a * (t - 10) ** 2, t)
    tau = 0.25
    np.testing.assert_allclose(est.velocity, v + a * tau, atol=1e-9)
    np.testing.assert_allclose(est.acceleration, a, atol=1e-7)
    assert est.moving and est.period == pytest.approx(0.05)
    assert not f.add(est.position + [0.2, 0, 0], 10.30).moving  # 0.2 m off the prediction
    assert not f.add(est.position, 11.0).moving  # a gap of 0.7 s > max_gap
    f.add(est.position + [0.01, 0, 0], 11.05)
    assert f.estimate.moving
    assert not f.add(est.position + [0.01, 0, 0], 11.10).moving  # the same point: it stands
    with pytest.raises(TrajectoryError, match='stamp'):
        f.add(est.position, float('nan'))


def _streams_leaving_the_workspace(count: int, seed: int = 22):
    """Random subjects that run out of the goal workspace: a start inside it, a direction
    (down toward the floor in half of them), a speed up to the subject's share of v_max and a
    sideways acceleration; goals at 20 Hz while the subject is inside the workspace (the goal
    check refuses the rest)."""
    from ccpr_ros.core.model.kinematics import in_workspace
    rng = np.random.default_rng(seed)
    lo, hi = np.array([0.5, 0.3, -1.0]), np.array([2.5, 0.9, -0.3])
    streams = []
    while len(streams) < count:
        start = lo + rng.random(3) * (hi - lo)
        if not in_workspace(start, RIG):
            continue
        u = rng.normal(size=3)
        if len(streams) % 2:
            u[2] = -abs(u[2]) - 1.0
        u /= np.linalg.norm(u)
        speed = rng.uniform(0.15, 0.45)
        side = np.cross(u, rng.normal(size=3))
        side *= rng.uniform(0.0, 0.4) / max(np.linalg.norm(side), 1e-9)

        def subject(t, start=start, u=u, speed=speed, side=side):
            return start + u * speed * t + 0.5 * side * t * t
        stop = next(k * GOAL_EVERY * DT for k in range(1, 400)
                    if not in_workspace(subject(k * GOAL_EVERY * DT), RIG))
        streams.append((subject, stop))
    return streams


def _excursion(subject, stop: float, fences) -> tuple[float, object]:
    """[m] how far the reference goes beyond the safety envelope, and the flight."""
    from ccpr_ros.core.motion.fences import Fences, planning_clearance
    envelope = Fences(RIG, grow=planning_clearance(RIG))  # the fences at the envelope itself
    planner = OnlinePlanner(DT, RIG.trajectory, subject(0.0), fences=fences)
    ref = {'p': [], 'v': [], 'a': []}
    for k in range(int(round((stop + 5.0) / DT))):  # until the reference rests
        t = k * DT
        if k % GOAL_EVERY == 0 and t < stop:
            planner.track(subject(t), t, now=t)
        elif t >= stop and planner.done:
            break
        state = planner.update()
        for key, value in zip('pva', (state.position, state.velocity, state.acceleration)):
            ref[key].append(value)
    track = {key: np.array(value) for key, value in ref.items()}
    return float(envelope.penetration(track['p']).max()), track


def test_subject_streams_that_leave_the_workspace_keep_the_reference_inside_the_envelope():
    """40 random subject streams run out of the workspace. Without the fences the prediction
    coasts on and the reference leaves the envelope in some of them; with the planner's fences
    no reference sample of any stream lies outside it, and the limits hold."""
    from ccpr_ros.core.motion.fences import Fences
    fences = Fences(RIG)
    before, after = [], []
    for subject, stop in _streams_leaving_the_workspace(40):
        before.append(_excursion(subject, stop, None)[0])
        beyond, track = _excursion(subject, stop, fences)
        after.append(beyond)
        assert_within(track, RIG.trajectory)
    before, after = np.array(before), np.array(after)
    print(f'beyond the envelope without fences: {int((before > 0).sum())} of 40 streams, up to '
          f'{before.max() * 1e3:.1f} mm; with: {int((after > 0).sum())} of 40, up to '
          f'{after.max() * 1e3:.1f} mm')
    assert (before > 0).sum() >= 1  # the case exists
    assert after.max() == 0.0


def test_goals_in_bursts_are_fitted_by_their_stamps_across_the_bursts():
    """Two goals every 0.25 s (stamps 0.05 s apart, the three between lost): the goals' spacing
    is the longest stamp gap (0.2 s, so the coast covers the wait for the next burst) and the
    fit spans the burst before, so it sees the parabola, not one burst's chord."""
    f = SubjectFilter(TrackingSettings())
    p0, v, a = np.array([1.0, 0.5, -0.5]), np.array([0.2, -0.1, 0.05]), np.array([0.3, 0.2, 0.0])
    for burst in range(4):
        for k in (5 * burst, 5 * burst + 1):
            t = 0.05 * k
            est = f.add(p0 + v * t + 0.5 * a * t ** 2, 10.0 + t)
    assert est.moving and est.period == pytest.approx(0.2)
    np.testing.assert_allclose(est.acceleration, a, atol=1e-7)
    np.testing.assert_allclose(est.velocity, v + a * 0.8, atol=1e-9)
