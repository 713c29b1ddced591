# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Teleoperation and fences (core/motion/teleop.py, fences.py, _kernels.py), headless.

The reference is sampled every control step and compared with the limits and the fences; the
braking profile is checked against braking steps themselves; random stick episodes run through
the compiled elastic closed loop (scripts/bench_fences.py runs 10,000 of them).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion.fences import Fences, planning_clearance
from ccpr_ros.core.studies.stick_episodes import run_episodes
from ccpr_ros.core.motion.teleop import FENCE_SHARE, TeleopSettings
from ccpr_ros.core.motion.tension import TensionCheck

BOX = [1.2, 0.4, -0.8, 1.6, 0.8, -0.5]  # a keep-out box in the middle of the workspace
# (the shipped preset 'centre' lies in that box: a rig with it would be refused)
SHIPPED = dataclasses.replace(load_rig(), presets={}).replace({'safety.keep_out': BOX})
# unlimited jerk (exact stops and ramps; the shipped teleop jerk limit: the episodes)
RIG = SHIPPED.replace({'trajectory.teleop_jerk': 0.0})
DT = RIG.control.period
LIM = RIG.trajectory
TOL = 1 + 1e-9
CENTRE = np.array([0.6, 0.6, -0.6])


def fly(planner, command, seconds, stop_commanding=np.inf):
    """Send ``command`` every 20 ms until ``stop_commanding``; return the reference."""
    out = {'p': [], 'v': [], 'a': []}
    for k in range(int(round(seconds / DT))):
        if k % 10 == 0 and k * DT < stop_commanding:
            planner.set_velocity(command)
        state = planner.update()
        for key, x in zip('pva', (state.position, state.velocity, state.acceleration)):
            out[key].append(x)
    return {k: np.array(v) for k, v in out.items()}


def assert_within(track, limits=LIM):
    """Every limit kept to the rounding (1e-9 relative), from the first sample on (which
    starts at rest, as every track here does)."""
    speed = np.linalg.norm(track['v'], axis=1)
    accel = np.linalg.norm(track['a'], axis=1)
    assert speed.max() <= limits.max_speed * TOL
    assert accel.max() <= limits.max_acceleration * TOL
    # position is the integral of velocity, velocity of acceleration (semi-implicit Euler)
    np.testing.assert_allclose(np.diff(track['p'], axis=0), track['v'][1:] * DT, atol=1e-15)
    np.testing.assert_allclose(np.diff(track['v'], axis=0), track['a'][1:] * DT, atol=1e-12)
    if limits.teleop_jerk > 0.0:
        jerk = np.linalg.norm(np.diff(track['a'], axis=0, prepend=0.0), axis=1) / DT
        assert jerk.max() <= limits.teleop_jerk * TOL


def test_the_planner_fences_lie_between_the_goal_workspace_and_the_envelope():
    clearance = planning_clearance(RIG)
    assert clearance == pytest.approx(0.02)  # min(0.05-0.02, 0.05-0.03, 0.20-0.10)
    fences = Fences(RIG)
    np.testing.assert_allclose(fences.low, [0.04, 0.04, -1.16])
    np.testing.assert_allclose(fences.high, [2.96, 1.16, -0.05])
    assert fences.radius == pytest.approx(0.12)
    np.testing.assert_allclose(fences.boxes[0], [[1.18, 0.38, -0.82], [1.62, 0.82, -0.48]])


@pytest.mark.parametrize('d', [0.0, 1e-6, 3e-4, 0.004, 0.05, 0.3])
def test_braking_speed_stops_exactly_in_the_distance(d):
    """Steps that brake by a dt each from the braking speed cover d (and no more)."""
    fences, a = Fences(RIG), FENCE_SHARE * LIM.max_acceleration
    v = float(fences.braking_speed(np.array(d), a, 0.0, DT))
    travelled = 0.0
    while v > 1e-15:
        travelled += v * DT
        v = max(v - a * DT, 0.0)
    assert travelled == pytest.approx(d, abs=1e-12)
    if d > 0.01:  # the continuous braking distance, up to half a step
        assert float(fences.braking_speed(np.array(d), a, 0.0, DT)) == pytest.approx(
            np.sqrt(2 * a * d), rel=0.01)


def test_commands_within_speed_and_acceleration_and_the_dead_man_stops_smoothly():
    planner = OnlinePlanner(DT, LIM, CENTRE, fences=Fences(RIG),
                            teleop=TeleopSettings(timeout=0.25))
    track = fly(planner, [0.0, 0.9, 0.0], 3.0, stop_commanding=1.0)  # 0.9 m/s asked
    assert_within(track)
    speed = np.linalg.norm(track['v'], axis=1)
    t = np.arange(len(speed)) * DT
    assert speed[(t > 0.5) & (t < 1.0)] == pytest.approx(LIM.max_speed)  # clipped to v_max
    # last command at 0.98 s: it holds until 0.98 + 0.25 s, then brakes at a_max to rest
    release = 0.98 + 0.25
    assert speed[t < release - DT].min() >= 0.0
    assert speed[np.argmax(t >= release) - 1] >= LIM.max_speed - LIM.max_acceleration * DT * TOL
    braking = speed[t >= release + DT]
    assert np.all(np.diff(braking) <= 1e-12)
    stopped = release + LIM.max_speed / LIM.max_acceleration
    assert np.all(speed[t > stopped + 2 * DT] == 0.0)
    assert planner.done and not planner.teleoperated


def test_jerk_limited_teleop_keeps_the_jerk_limit():
    limits = dataclasses.replace(LIM, teleop_jerk=20.0)
    planner = OnlinePlanner(DT, limits, CENTRE, fences=Fences(RIG))
    track = fly(planner, [0.3, 0.2, -0.1], 2.0, stop_commanding=1.0)
    assert_within(track, limits)
    assert planner.done


@pytest.mark.parametrize('fence, start, push', [
    ('x low', [0.5, 0.6, -0.6], [-1, 0, 0]), ('x high', [2.5, 0.6, -0.6], [1, 0, 0]),
    ('y low', [0.6, 0.5, -0.6], [0, -1, 0]), ('y high', [0.6, 0.7, -0.6], [0, 1, 0]),
    ('bottom', [0.6, 0.6, -0.7], [0, 0, -1]), ('top', [0.6, 0.6, -0.5], [0, 0, 1]),
    ('box x', [0.8, 0.6, -0.65], [1, 0, 0]), ('box y', [1.4, 0.1, -0.65], [0, 1, 0]),
    ('box z', [1.4, 0.6, -0.2], [0, 0, -1]), ('anchor', [2.5, 0.5, -0.4], [1, -1, 1])])
def test_stick_pushed_into_every_fence_stops_on_it(fence, start, push):
    """Full stick into each face, the keep-out box and an anchor's sphere: the reference
    stops on the fence (within 0.1 mm), never beyond, within the limits."""
    fences = Fences(RIG)
    planner = OnlinePlanner(DT, LIM, start, fences=fences)
    push = np.array(push, dtype=float) / np.linalg.norm(push)
    track = fly(planner, 2.0 * push, 6.0)
    assert fences.penetration(track['p']).max() == 0.0
    assert_within(track)
    d, _ = fences.distances(track['p'][-1])
    assert d.min() <= 1e-4, f'{fence}: stopped {d.min() * 1e3:.2f} mm short'
    assert np.linalg.norm(track['v'][-1]) <= 1e-3  # pushed on: stays there


PUSHES = [  # (name, start, push direction): every face, every face and a corner of the box
    ('x low', [0.5, 0.6, -0.6], [-1, 0, 0]), ('x high', [2.5, 0.6, -0.6], [1, 0, 0]),
    ('y low', [0.6, 0.5, -0.6], [0, -1, 0]), ('y high', [0.6, 0.7, -0.6], [0, 1, 0]),
    ('bottom', [0.6, 0.6, -0.7], [0, 0, -1]), ('top', [0.6, 0.6, -0.5], [0, 0, 1]),
    ('box -x face', [0.8, 0.6, -0.65], [1, 0, 0]), ('box +x face', [1.9, 0.6, -0.65], [-1, 0, 0]),
    ('box -y face', [1.4, 0.1, -0.65], [0, 1, 0]), ('box +y face', [1.4, 1.05, -0.65], [0, -1, 0]),
    ('box top', [1.4, 0.6, -0.2], [0, 0, -1]), ('box bottom', [1.4, 0.6, -1.0], [0, 0, 1]),
    ('box corner', [1.0, 0.2, -0.3], [1, 1, -1]), ('anchor', [2.5, 0.5, -0.4], [1, -1, 1]),
    ('top corner', [0.4, 0.4, -0.4], [-1, -1, 1])]


def push_track(planner, push, seconds=5.0):
    push = np.array(push, dtype=float) / np.linalg.norm(push)
    return fly(planner, 2.0 * push, seconds), push


@pytest.mark.parametrize('fence, start, push', PUSHES)
def test_jerk_limited_stick_pushed_into_every_fence_keeps_every_limit(fence, start, push):
    """The shipped limits (trajectory.teleop_jerk): full stick into each fence, the reference
    keeps speed, acceleration and jerk (the old last cut at the fence broke the jerk limit up
    to 9 times and the speed by j dt^2) and stops on the fence, never beyond."""
    limits = SHIPPED.trajectory
    assert limits.teleop_jerk > 0.0
    fences = Fences(SHIPPED)
    track, _ = push_track(OnlinePlanner(DT, limits, start, fences=fences), push)
    assert fences.penetration(track['p']).max() == 0.0
    assert_within(track, limits)
    d, n = fences.distances(track['p'][-1])
    assert d.min() <= 1e-4, f'{fence}: stopped {d.min() * 1e3:.2f} mm short'
    # pushed on: stays on it (a push at an angle slides along it, into nothing)
    assert track['v'][-1] @ n[d.argmin()] <= 1e-9


@pytest.mark.parametrize('command, moves', [([0.2, 0, 0], True), ([0, 0.2, 0], True),
                                             ([-0.2, 0, 0], False)])
def test_a_reference_beyond_a_fence_leaves_or_slides_but_goes_no_deeper(command, moves):
    """Teleop that starts 1 mm beyond the x-low fence (at a carrier that lagged its reference):
    the stick moves it away or along the fence, never deeper; pushed into it, it stays."""
    limits = SHIPPED.trajectory
    fences = Fences(SHIPPED)
    start = np.array([fences.low[0] - 0.001, 0.6, -0.6])
    track = fly(OnlinePlanner(DT, limits, start, fences=fences), command, 1.0)
    assert fences.penetration(track['p']).max() <= 0.001 + 1e-15
    assert_within(track, limits)
    travelled = np.linalg.norm(track['p'][-1] - start)
    assert travelled > 0.1 if moves else travelled == 0.0


def _hold_gap(check, p, direction, reach=0.05):
    """How far along ``direction`` from ``p`` the ropes still hold the carrier at rest [m]."""
    lo, hi = 0.0, reach
    if check.hold_rejection(p + reach * direction) is None:
        return reach
    while hi - lo > 1e-5:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if check.hold_rejection(p + mid * direction) is None else (lo, mid)
    return lo


@pytest.mark.parametrize('fence, start, push', [
    x for x in PUSHES if x[0] not in ('box -y face', 'box +y face')])  # (starts not held)
def test_where_the_rope_guard_acts_the_stick_keeps_every_limit(fence, start, push):
    """The same pushes with the rope and motor guard: where it slows or stops the stick (near
    the top and the walls the ropes flatten) the reference still keeps every limit and every
    fence, ends within 10 mm of the limit it was pushed at (a fence, or the edge of what the
    ropes hold at rest), and is held there."""
    limits = SHIPPED.trajectory
    fences, check = Fences(SHIPPED), TensionCheck(SHIPPED)
    assert check.hold_rejection(start) is None
    track, push = push_track(OnlinePlanner(DT, limits, start, fences=fences, check=check), push)
    free, _ = push_track(OnlinePlanner(DT, limits, start, fences=fences), push)
    assert np.abs(track['p'] - free['p']).max() > 1e-6  # the guard acted
    assert fences.penetration(track['p']).max() == 0.0
    assert_within(track, limits)
    end = track['p'][-1]
    assert check.hold_rejection(end) is None
    d, _ = fences.distances(end)
    gap = min(d.min(), _hold_gap(check, end, push))
    assert gap <= 0.01, f'{fence}: stopped {gap * 1e3:.1f} mm short of the limit'


def test_a_goal_cancels_teleop_and_teleop_cancels_a_goal():
    planner = OnlinePlanner(DT, LIM, CENTRE, fences=Fences(RIG))
    planner.set_target([0.6, 0.9, -0.6])
    for _ in range(100):
        planner.update()
    planner.set_velocity([0.1, 0.0, 0.0])
    assert planner.teleoperated and planner.target is None
    for _ in range(100):
        planner.update()
    planner.set_target([0.6, 0.6, -0.6])
    assert not planner.teleoperated
    track = {'v': [planner.update().velocity for _ in range(3000)]}
    assert planner.done
    np.testing.assert_array_equal(planner.state.position, [0.6, 0.6, -0.6])
    assert np.linalg.norm(track['v'], axis=1).max() <= LIM.max_speed * TOL


def test_teleop_needs_fences_and_a_finite_command():
    with pytest.raises(TrajectoryError, match='fences'):
        OnlinePlanner(DT, LIM, CENTRE).set_velocity([0.1, 0.0, 0.0])
    planner = OnlinePlanner(DT, LIM, CENTRE, fences=Fences(RIG))
    with pytest.raises(TrajectoryError, match='finite'):
        planner.set_velocity([float('nan'), 0.0, 0.0])
    assert not planner.teleoperated  # nothing changed


def test_the_guard_stops_at_the_edge_of_what_the_ropes_hold():
    """Toward the top the ropes flatten and cannot hold the carrier long before the fence: the
    guarded reference stops where they still do."""
    check = TensionCheck(RIG)
    planner = OnlinePlanner(DT, LIM, [0.9, 0.6, -0.7], fences=Fences(RIG), check=check)
    track = fly(planner, [0.0, 0.0, 1.0], 6.0)
    end = track['p'][-1]
    assert check.hold_rejection(end) is None
    assert check.hold_rejection(end + [0.0, 0.0, 0.01]) is not None  # 10 mm on: not held
    assert_within(track)


def test_the_stick_reference_never_asks_the_ropes_below_the_planning_floor():
    """Batch 34 of scripts/bench_fences.py, the reference only: 250 episodes whose quasi-static
    tensions (at the reference's own acceleration) never fall below the planning floor. With
    the brake checked every 20 ms (not every step) the brake's acceleration peaks fell between
    checks and this batch's reference came to 0.79 N below it; and a stick sliding along the
    floor toward the edge of what the ropes hold braked and released in turn at 12 Hz (the
    edge was looked for along the stick, which pointed into the floor): a rope rang down to
    1.83 N in the closed loop."""
    stats = run_episodes(SHIPPED, 250, seed=34, closed_loop=False)
    assert stats.reference_penetrations == 0
    assert stats.plan_margin >= -1e-9, stats.plan_margin


def test_random_stick_episodes_in_the_closed_loop():
    """A fast subset of scripts/bench_fences.py: the reference never crosses a fence, the
    elastic carrier never leaves the safety envelope, no rope below t_min (the shipped teleop
    jerk limit and planning floor: trajectory.teleop_jerk, trajectory.tension_margin)."""
    stats = run_episodes(SHIPPED, 24, seed=7)
    assert stats.reference_penetrations == 0 and stats.reference_depth == 0.0
    assert stats.outside_envelope == 0
    assert stats.carrier_depth < planning_clearance(RIG) / 4
    assert stats.below_t_min == 0
    # every limit to the rounding (the old last cut at the fences broke a_max here by 0.07 %)
    assert stats.max_speed <= LIM.max_speed * TOL
    assert stats.max_acceleration <= LIM.max_acceleration * TOL
    assert stats.max_jerk <= SHIPPED.trajectory.teleop_jerk * TOL
    gaps = np.array(stats.end_gap)
    assert np.median(gaps) <= 0.01
