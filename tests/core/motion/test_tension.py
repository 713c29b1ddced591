# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Only motions the ropes and motors can hold (core/motion/tension.py).

The closed-form margin is checked against a linear program and against the tension
distribution the core already has; the plan check against eq. 3 evaluated independently; the
time-scaled plans against the compiled elastic closed loop (scripts/bench_tension.py runs 1,000
sequences).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import linprog

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.model.statics import (centred_tensions, disturbance_margin, required_rope_force,
                                         structure_matrix, tension_distribution)
from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError, TrapezoidalMove
from ccpr_ros.core.studies.goal_sequences import run_sequences
from ccpr_ros.core.motion.tension import CONTROLLER_MARGIN, TensionCheck

RIG = load_rig()
PAPER_SPEED = 0.417  # [m/s] the paper's path speed (section III)
START, END = np.array([1.8, 0.3, -0.3]), np.array([1.2, 0.9, -0.9])


def random_poses(n, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform([0.02, 0.02, -1.18], [2.98, 1.18, -0.02], (n, 3))
    accel = rng.normal(0.0, 3.0, (n, 3))
    return p, required_rope_force(accel, np.zeros(3), RIG)


def lp_feasible(p, f, lo, hi):
    result = linprog(np.zeros(4), A_eq=structure_matrix(p, RIG), b_eq=f,
                     bounds=[(lo, hi)] * 4, method='highs')
    return result.status == 0


def test_disturbance_margin_sign_agrees_with_a_linear_program_and_the_tension_interval():
    """Two closed forms of one question (the zonotope's facets, the tension line's interval)
    and a linear program agree on which forces the ropes hold."""
    p, f = random_poses(3000, 1)
    margin = disturbance_margin(p, f, RIG)
    lo, hi = RIG.rope.tension_min, RIG.rope.tension_max
    lp = np.array([lp_feasible(pi, fi, lo, hi) for pi, fi in zip(p, f)])
    centred = centred_tensions(p, f, RIG)[1] >= 0.0
    assert 0.2 < lp.mean() < 0.8  # both kinds of pose are there
    decided = np.abs(margin) > 1e-7  # (none is this close in practice)
    assert decided.mean() > 0.999
    np.testing.assert_array_equal((margin >= 0)[decided], lp[decided])
    np.testing.assert_array_equal((margin >= 0)[decided], centred[decided])


def test_disturbance_margin_is_the_largest_disturbance_the_ropes_still_balance():
    """f + d stays feasible for |d| up to the margin, in every direction tried, and fails
    just beyond it in the worst one."""
    rng = np.random.default_rng(2)
    p, f = random_poses(400, 3)
    margin = disturbance_margin(p, f, RIG)
    lo, hi = RIG.rope.tension_min, RIG.rope.tension_max
    inside = np.nonzero(margin > 1.0)[0][:60]
    assert len(inside) == 60
    for i in inside:
        directions = rng.normal(size=(20, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        assert all(lp_feasible(p[i], f[i] + 0.999 * margin[i] * u, lo, hi) for u in directions)
        beyond = disturbance_margin(np.repeat(p[i][None], 20, 0),
                               f[i] + 1.001 * margin[i] * directions, RIG)
        # the margin of a point moved by m u shrinks by at most m (a distance to facets)
        assert beyond.min() >= -0.002 * margin[i] - 1e-9
    # tightness: moving along the worst facet's normal by margin + 1 N is infeasible
    i = inside[0]
    worst = None
    for u in rng.normal(size=(4000, 3)):
        u /= np.linalg.norm(u)
        if not lp_feasible(p[i], f[i] + (margin[i] + 1.0) * u, lo, hi):
            worst = u
            break
    assert worst is not None


def test_centred_tensions_balance_the_force_and_have_the_linear_programs_best_margin():
    """Against an LP that maximises s subject to W T = f, t_min + s <= T <= t_max - s."""
    p, f = random_poses(300, 4)
    lo, hi = RIG.rope.tension_min, RIG.rope.tension_max
    tensions, margin = centred_tensions(p, f, RIG)
    w = structure_matrix(p, RIG)
    np.testing.assert_allclose(np.einsum('kij,kj->ki', w, tensions), f, atol=1e-9)
    np.testing.assert_allclose(margin, np.minimum(tensions - lo, hi - tensions).min(-1),
                               atol=1e-9)
    for k in range(len(p)):
        a_ub = np.vstack([np.hstack([np.eye(4), np.ones((4, 1))]),
                          np.hstack([-np.eye(4), np.ones((4, 1))])])
        result = linprog(np.r_[np.zeros(4), -1.0], A_ub=a_ub,
                         b_ub=np.r_[np.full(4, hi), np.full(4, -lo)],
                         A_eq=np.hstack([w[k], np.zeros((3, 1))]), b_eq=f[k],
                         bounds=(None, None), method='highs')
        assert margin[k] == pytest.approx(result.x[4], abs=1e-6)


def test_the_paper_move_at_its_limits_needs_more_than_the_motors_and_is_slowed_until_not():
    """Winch 1 needs about 24 V at 0.417 m/s (U_max 22.5 V): the check says so; the planner
    slows the move until eq. 3 stays within (1 - margin) U_max at every sample (the paper's
    path speed, not the config's, which is below it)."""
    check = TensionCheck(RIG, disturbance=0.0)
    limits = dataclasses.replace(RIG.trajectory, max_speed=PAPER_SPEED)
    move = TrapezoidalMove(START, END, limits.max_speed, limits.max_acceleration)
    result = check.check(*move.sample(np.linspace(0, move.duration, 400)))
    assert not result.ok and 'V' in result.reason and result.voltage_use > 1.0
    planner = OnlinePlanner(RIG.control.period, limits, START, check=check)
    duration = planner.set_target(END)
    assert 0.5 < planner.scale < 1.0 and duration > move.duration
    t = np.linspace(0.0, duration, 600)
    p, v, a = planner.preview(t)
    _, theta_d, theta_dd = kinematics.winch_reference(p, v, a, RIG)
    tensions = np.array([tension_distribution(pi, fi, RIG).tensions for pi, fi in
                         zip(p, required_rope_force(a, np.zeros(3), RIG))])
    u = ActuatorModel.from_rig(RIG).voltage(theta_dd, theta_d, -RIG.winch_radius * tensions)
    assert np.abs(u).max() <= (1 - CONTROLLER_MARGIN) * RIG.motor.voltage_limit * (1 + 1e-9)
    assert np.abs(u).max() > 0.9 * (1 - CONTROLLER_MARGIN) * RIG.motor.voltage_limit  # fast


def test_with_the_papers_wind_the_planner_says_it_cannot():
    windy = RIG.replace({'disturbance.wind.enabled': True})
    planner = OnlinePlanner(RIG.control.period, windy.trajectory, START,
                            check=TensionCheck(windy))
    with pytest.raises(TrajectoryError, match='300 N'):
        planner.set_target(END)
    assert planner.done and np.array_equal(planner.state.position, START)  # nothing moved


@pytest.mark.parametrize('disturbance', [None, 10.0])
def test_random_goal_sequences_keep_every_rope_taut_in_the_closed_loop(disturbance):
    """A subset of scripts/bench_tension.py: elastic model, 5 kg, no wind."""
    rig = RIG if disturbance is None else RIG.replace({'safety.max_disturbance': disturbance})
    stats = run_sequences(rig, 8, seed=5)
    assert stats.goals >= 6
    assert stats.below_t_min == 0 and stats.saturated == 0
    assert stats.least_tension >= rig.rope.tension_min
    assert all('hold' in reason or 'slacken' in reason for reason in stats.refusals)


def test_tracking_with_the_check_keeps_within_it_or_moves_ordinarily():
    """A subject circling at 0.25 m/s in the middle of the box: its chase passes the check and
    is tracked; the check's verdict is kept in last_check."""
    check = TensionCheck(RIG.replace({'safety.max_disturbance': 10.0}))
    dt = RIG.control.period
    centre, w = np.array([1.5, 0.6, -0.6]), 1.0

    def subject(t):
        return centre + 0.25 * np.array([np.cos(w * t), np.sin(w * t), 0.0])

    planner = OnlinePlanner(dt, RIG.trajectory, subject(0.0), check=check)
    gaps = []
    for k in range(int(8.0 / dt)):
        t = k * dt
        if k % 25 == 0:
            planner.track(subject(t), t, now=t)
        gaps.append(np.linalg.norm(planner.update().position - subject(t + dt)))
    assert planner.last_check.ok
    assert np.percentile(gaps[int(2 * np.pi / dt):], 95) < 1e-3
