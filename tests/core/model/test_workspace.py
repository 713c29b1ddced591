# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Wrench feasibility in closed form against linear programming, and the workspace map."""

import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import linprog

from ccpr_ros.core.model import statics, workspace
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ConfigError


@pytest.fixture(scope='module')
def rig():
    return load_rig()


def _random_cases(rig, count, seed):
    """Points inside the box (not on its walls) and rope forces: gravity of 0.5-20 kg plus a
    random force on the carrier of up to 300 N a component: about half feasible."""
    rng = np.random.default_rng(seed)
    box = rig.box
    points = rng.uniform([0.01, 0.01, -box[2]], [box[0] - 0.01, box[1] - 0.01, -0.01],
                         (count, 3))
    gravity = np.zeros((count, 3))
    gravity[:, 2] = rng.uniform(0.5, 20.0, count) * rig.gravity
    forces = gravity - rng.uniform(-300.0, 300.0, (count, 3)) * rng.uniform(0, 1, (count, 1))
    return points, forces


def _lp_margins(points, forces, rig, block=100):
    """The best tension margin of each case by linprog (HiGHS): maximise s subject to
    W T = f and t_min + s <= T_i <= t_max - s. Cases are independent, so ``block`` of them go
    into one LP with the sum of their s as objective; its optimum has every s at its own
    optimum (a separable LP), which is what one LP per case would give, 50x faster."""
    t_lo, t_hi = rig.rope.tension_min, rig.rope.tension_max
    out = np.empty(len(points))
    for start in range(0, len(points), block):
        idx = range(start, min(start + block, len(points)))
        k = len(idx)
        w = [sparse.csr_matrix(np.hstack([statics.structure_matrix(points[i], rig),
                                          np.zeros((3, 1))])) for i in idx]
        a_eq = sparse.block_diag(w)
        b_eq = np.concatenate([forces[i] for i in idx])
        one = np.hstack([np.eye(4), np.ones((4, 1))])   # T_i + s <= t_hi
        two = np.hstack([-np.eye(4), np.ones((4, 1))])  # -T_i + s <= -t_lo
        a_ub = sparse.block_diag([sparse.csr_matrix(np.vstack([one, two]))] * k)
        b_ub = np.tile(np.r_[np.full(4, t_hi), np.full(4, -t_lo)], k)
        c = np.tile(np.r_[np.zeros(4), -1.0], k)
        result = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=(None, None),
                         method='highs')
        assert result.status == 0, result.message
        out[start:start + k] = result.x.reshape(k, 5)[:, 4]
    return out


def test_feasibility_agrees_with_linprog_on_10000_random_points(rig):
    points, forces = _random_cases(rig, 10_000, seed=12)
    lp = _lp_margins(points, forces, rig)
    feasible = np.empty(len(points), dtype=bool)
    margin = np.empty(len(points))
    for k in range(len(points)):  # the scalar path, as the planner calls it
        feasible[k] = statics.is_wrench_feasible(points[k], forces[k], rig)
        margin[k] = statics.tension_margin(points[k], forces[k], rig)
    assert 0.2 < feasible.mean() < 0.8  # a real mix of both answers
    # 100 % agreement: no case is within the LP's tolerance of the border.
    assert np.min(np.abs(lp)) > 1e-5
    np.testing.assert_array_equal(feasible, lp >= 0.0)
    np.testing.assert_allclose(margin, lp, atol=1e-6 * rig.rope.tension_max)
    # The vectorised path gives the same, point by point (one force each).
    for k in range(0, 10_000, 997):
        f_many, m_many = statics.wrench_feasibility(points[k:k + 1], forces[k], rig)
        assert f_many[0] == feasible[k] and m_many[0] == pytest.approx(margin[k], abs=1e-9)


def test_interval_is_exactly_the_set_of_balancing_tensions_within_bounds(rig):
    points, forces = _random_cases(rig, 200, seed=3)
    t_lo, t_hi = rig.rope.tension_min, rig.rope.tension_max
    checked = 0
    for p, f in zip(points, forces):
        line = statics.feasible_tension_interval(p, f, rig)
        w = statics.structure_matrix(p, rig)
        # t0 balances f, n is the unit null vector, t0 is the minimum-norm solution.
        np.testing.assert_allclose(w @ line.t0, f, atol=1e-9 * max(1.0, np.abs(f).max()))
        np.testing.assert_allclose(w @ line.n, 0.0, atol=1e-12)
        assert np.linalg.norm(line.n) == pytest.approx(1.0, abs=1e-12)
        assert abs(line.t0 @ line.n) < 1e-9 * max(1.0, np.abs(line.t0).max())
        if not line.feasible:
            continue
        checked += 1
        for lam in (line.lam_low, 0.5 * (line.lam_low + line.lam_high), line.lam_high):
            t = line.tensions(lam)
            assert np.all(t >= t_lo - 1e-9) and np.all(t <= t_hi + 1e-9)
        # One newton past either end, some rope leaves its bounds.
        for lam in (line.lam_low - 1.0, line.lam_high + 1.0):
            t = line.tensions(lam)
            assert np.any(t < t_lo - 1e-9) or np.any(t > t_hi + 1e-9)
    assert checked > 50


def test_margin_equals_the_tension_distribution_margin(rig):
    points, forces = _random_cases(rig, 100, seed=5)
    for p, f in zip(points, forces):
        assert statics.tension_margin(p, f, rig) == pytest.approx(
            statics.tension_distribution(p, f, rig).margin, abs=1e-8)


def test_degenerate_poses_are_infeasible(rig):
    weight = np.array([0.0, 0.0, rig.carrier_mass * rig.gravity])
    for p in ([1.5, 0.6, 0.0], rig.anchors[0]):  # ropes in one plane; carrier at an anchor
        line = statics.feasible_tension_interval(p, weight, rig)
        assert not line.feasible and np.all(np.isnan(line.t0))
        assert statics.tension_margin(p, weight, rig) == -np.inf


def test_a_segment_of_forces_is_held_iff_both_ends_are(rig):
    # Why the wind envelope needs only its two extreme forces: at points where both ends are
    # feasible every force between them is, and the least margin over the segment is at an end.
    points, _ = _random_cases(rig, 300, seed=8)
    ends = workspace.rope_forces(rig, workspace.parse_disturbance('wind', rig))
    f_ends, m_ends = statics.wrench_feasibility(points, ends, rig)
    assert 0 < f_ends.sum() < len(points)
    for k in range(0, 300, 7):  # the one-pose path takes the same set as rows
        assert statics.is_wrench_feasible(points[k], ends, rig) == f_ends[k]
    for s in np.linspace(0.0, 1.0, 41):
        f_s, m_s = statics.wrench_feasibility(points, (1 - s) * ends[0] + s * ends[1], rig)
        assert np.all(f_s[f_ends])
        assert np.all(m_s >= m_ends - 1e-9)


def test_wind_envelope_is_the_papers_peak_both_ways(rig):
    low, high = workspace.wind_extremes(rig)
    exact = 200 * np.sin(np.pi / 3) + 100 * np.sin(2 * np.pi / 3)  # at 4 pi t = pi / 3
    assert high == pytest.approx(exact, abs=1e-3) and low == pytest.approx(-exact, abs=1e-3)


def test_map_equals_pointwise_feasibility_and_is_symmetric(rig):
    x, y, z = workspace.grid_axes(rig, 0.1)
    assert (x[0], x[-1], y[-1], z[0], z[-1]) == pytest.approx((0.0, 3.0, 1.2, -1.2, 0.0))
    for name in ('none', 'wind', 'constant:30,-20,10'):
        dist = workspace.parse_disturbance(name, rig)
        feasible, margin = workspace.feasibility_map(rig, x, y, z, dist)
        assert feasible.shape == margin.shape == (x.size, y.size, z.size)
        grid = np.stack(np.meshgrid(x, y, z, indexing='ij'), axis=-1).reshape(-1, 3)
        f_pts, m_pts = statics.wrench_feasibility(grid, workspace.rope_forces(rig, dist), rig)
        np.testing.assert_array_equal(feasible.reshape(-1), f_pts)
        np.testing.assert_allclose(margin.reshape(-1), m_pts, rtol=1e-6, atol=1e-3)
        assert not feasible[:, :, -1].any()  # the anchor plane holds no weight
    # Gravity and the x-axis wind are symmetric under the box's mirror planes.
    for name in ('none', 'wind'):
        feasible, _ = workspace.feasibility_map(rig, x, y, z,
                                                workspace.parse_disturbance(name, rig))
        np.testing.assert_array_equal(feasible, feasible[::-1, :, :])
        np.testing.assert_array_equal(feasible, feasible[:, ::-1, :])


def test_wind_shrinks_the_workspace(rig):
    x, y, z = workspace.grid_axes(rig, 0.04)
    share = {name: workspace.feasibility_map(rig, x, y, z, workspace.parse_disturbance(
        name, rig))[0].mean() for name in ('none', 'wind', 'constant:259.8,0,0')}
    # Measured at 1 cm: 74.9 % without wind, 14.9 % for the wind's peak one way, 5.1 % both.
    assert 0.70 < share['none'] < 0.80
    assert 0.12 < share['constant:259.8,0,0'] < 0.18
    assert 0.03 < share['wind'] < 0.08


@pytest.mark.parametrize('text', ['breeze', 'constant:1,2', 'constant:a,b,c',
                                  'constant:1,2,inf'])
def test_bad_disturbance_is_refused(rig, text):
    with pytest.raises(ConfigError, match=r'--disturbance .*expected none, constant:FX,FY,FZ'):
        workspace.parse_disturbance(text, rig)


@pytest.mark.parametrize('resolution, words', [(0.0, 'must be in'), (5.0, 'must be in'),
                                               (1e-4, 'over the limit of 250,000,000')])
def test_bad_resolution_is_refused(rig, resolution, words):
    with pytest.raises(ConfigError, match=words):
        workspace.grid_axes(rig, resolution)


def test_surface_is_the_shell_of_the_feasible_set():
    feasible = np.zeros((6, 6, 6), dtype=bool)
    feasible[1:5, 1:5, 1:5] = True
    shell = workspace.surface(feasible)
    assert shell.sum() == 4 ** 3 - 2 ** 3 and not shell[2:4, 2:4, 2:4].any()
    full = np.ones((3, 3, 3), dtype=bool)  # the grid's own walls are a boundary too
    assert workspace.surface(full).sum() == 26
