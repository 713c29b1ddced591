# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Statics: the paper's projection mapping (eqs. 13-18) and the tension distribution."""

import numpy as np
import pytest

from ccpr_ros.core.model import kinematics, statics
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.model.kinematics import jacobian


@pytest.fixture(scope='module')
def rig():
    return load_rig()


def test_projection_matches_eq13_for_rope_k(rig):
    # Rope k runs from the origin (winch 4): F_k = x/k Fx + y/k Fy + z/k Fz, k = |p| (eq. 13).
    p = np.array([1.8, 0.3, -0.3])
    force = np.array([120.0, -40.0, 49.05])
    k = np.sqrt(p @ p)
    f_k = p[0] / k * force[0] + p[1] / k * force[1] + p[2] / k * force[2]
    forces = statics.paper_rope_forces(p, force, rig)
    assert forces[3] == pytest.approx(f_k, rel=1e-14)
    # Every rope is the same construction about its own anchor (eqs. 14-17).
    for i in range(4):
        d = p - rig.anchors[i]
        assert forces[i] == pytest.approx(d @ force / np.linalg.norm(d), rel=1e-14)


def test_projection_matrix_is_r_times_jacobian(rig):
    p = np.array([1.2, 0.9, -0.9])
    np.testing.assert_allclose(statics.projection_matrix(p, rig),
                               rig.winch_radius * jacobian(p, rig), rtol=1e-15)


def test_projection_does_not_balance_the_force(rig):
    # Documented property of eq. 18: C^T C != I, so the ropes' projected forces do not add up to F.
    c = statics.projection_matrix(np.array([1.5, 0.6, -0.6]), rig)
    ctc = c.T @ c
    assert abs(ctc[0, 0] - 3.03) < 0.01 and abs(ctc[2, 2] - 0.49) < 0.01


@pytest.mark.parametrize('p', [[1.8, 0.3, -0.3], [1.5, 0.6, -0.6], [1.2, 0.9, -0.9],
                               [0.6, 0.3, -1.0]])
def test_distribution_balances_gravity_within_bounds(rig, p):
    p = np.array(p)
    f = statics.required_rope_force(np.zeros(3), np.zeros(3), rig)
    result = statics.tension_distribution(p, f, rig)
    w = statics.structure_matrix(p, rig)
    assert np.linalg.norm(w @ result.tensions - f) < 1e-9
    assert result.residual < 1e-9
    assert result.feasible
    assert np.all(result.tensions >= rig.rope.tension_min - 1e-9)
    assert np.all(result.tensions <= rig.rope.tension_max + 1e-9)
    assert result.margin == pytest.approx(
        np.min(np.minimum(result.tensions - rig.rope.tension_min,
                          rig.rope.tension_max - result.tensions)), abs=1e-9)


def test_distribution_maximises_the_margin(rig):
    # Any other balancing distribution T + s n has a smaller (or equal) margin.
    p = np.array([1.8, 0.3, -0.3])
    f = statics.required_rope_force(np.zeros(3), np.array([150.0, 0.0, 0.0]), rig)
    best = statics.tension_distribution(p, f, rig)
    n = np.linalg.svd(statics.structure_matrix(p, rig))[2][-1]
    for s in np.linspace(-50, 50, 201):
        t = best.tensions + s * n
        margin = np.min(np.minimum(t - rig.rope.tension_min, rig.rope.tension_max - t))
        assert margin <= best.margin + 1e-9


def test_infeasible_force_is_reported_with_negative_margin(rig):
    p = np.array([1.5, 0.6, -0.6])
    # A net upward pull the ropes would have to push for: cables can only pull towards anchors,
    # so a downward rope force on the carrier is impossible.
    f = np.array([0.0, 0.0, -50.0])
    result = statics.tension_distribution(p, f, rig)
    assert not result.feasible
    assert result.margin < 0
    # A force beyond tension_max is infeasible too.
    big = statics.tension_distribution(p, np.array([0.0, 0.0, 5000.0]), rig)
    assert not big.feasible
    # Balance still holds for the compromise: the bound is what breaks, not equilibrium.
    assert big.residual < 1e-9


def test_wind_peak_at_start_point_is_feasible_but_tight(rig):
    p = np.array([1.8, 0.3, -0.3])
    f = statics.required_rope_force(np.zeros(3), np.array([259.8, 0.0, 0.0]), rig)
    result = statics.tension_distribution(p, f, rig)
    assert result.feasible
    assert result.margin < 10.0


@pytest.mark.parametrize('accel', [[0.0, 0.0, 0.0], [0.8, -0.5, 1.2]])
def test_elastic_winch_reference_gives_the_elastic_ropes_the_centred_tensions(rig, accel):
    """The rope law EA (l - L0) / L0 of the free lengths it commands gives exactly the centred
    tensions of m (a + g e_z); its rates are the rigid ones scaled by the same stretch."""
    p = np.array([[1.5, 0.6, -0.6], [0.3, 1.0, -0.2], [2.7, 0.2, -1.0]])
    a = np.broadcast_to(np.array(accel), p.shape)
    v = np.array([0.1, -0.2, 0.05])
    theta, theta_d, theta_dd = statics.elastic_winch_reference(p, v, a, rig)
    free = theta * rig.winch_radius
    length = kinematics.rope_lengths(p, rig.anchors)
    pull = rig.rope.axial_stiffness * (length - free) / free
    wanted = [statics.tension_distribution(x, f, rig).tensions for x, f in
              zip(p, statics.required_rope_force(a, np.zeros(3), rig))]
    np.testing.assert_allclose(pull, wanted, rtol=1e-9)
    stretch = length / free
    rigid = kinematics.winch_reference(p, v, a, rig)
    np.testing.assert_allclose(theta_d * stretch, rigid[1], rtol=1e-12)
    np.testing.assert_allclose(theta_dd * stretch, rigid[2], rtol=1e-12)
