# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Kinematics against geometry and finite differences."""

import numpy as np
import pytest

from ccpr_ros.core.model import kinematics as kin
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import WorkspaceError


@pytest.fixture(scope='module')
def rig():
    return load_rig()


def workspace_grid(rig, n=7):
    m = rig.workspace_margin + 0.05
    xs = np.linspace(m, rig.box[0] - m, n)
    ys = np.linspace(m, rig.box[1] - m, n)
    zs = np.linspace(-rig.box[2] + m, -m - 0.2, n)
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing='ij'), axis=-1).reshape(-1, 3)
    return grid[kin.in_workspace(grid, rig)]


def test_rope_length_is_distance_to_anchor(rig):
    p = np.array([1.8, 0.3, -0.3])
    # A1 = (3, 0, 0): sqrt(1.2^2 + 0.3^2 + 0.3^2); A4 = origin: |p| (rope k of eq. 13).
    expected = [np.sqrt(1.44 + 0.09 + 0.09), np.sqrt(1.44 + 0.81 + 0.09),
                np.sqrt(3.24 + 0.81 + 0.09), np.sqrt(3.24 + 0.09 + 0.09)]
    np.testing.assert_allclose(kin.rope_lengths(p, rig.anchors), expected, rtol=1e-15)
    np.testing.assert_allclose(kin.winch_angles(p, rig), np.array(expected) / 0.05, rtol=1e-15)


def test_ik_fk_round_trip_over_workspace_grid(rig):
    points = workspace_grid(rig)
    assert len(points) > 200
    theta = kin.winch_angles(points, rig)
    fk = kin.forward_kinematics(theta, rig)
    assert fk.converged
    assert np.max(np.abs(fk.position - points)) < 1e-9
    assert np.max(fk.residual) < 1e-12


def test_fk_residual_measures_inconsistent_ropes(rig):
    p = np.array([1.5, 0.6, -0.6])
    theta = kin.winch_angles(p, rig)
    theta[0] += 0.01 / rig.winch_radius  # rope 1 paid out 10 mm too far
    fk = kin.forward_kinematics(theta, rig)
    # Four lengths, three unknowns: one mm-scale inconsistency cannot be absorbed.
    assert 1e-4 < float(fk.residual) < 0.01


def test_fk_from_a_degenerate_start_does_not_raise(rig):
    """A warm start in the anchor plane (z = 0: every rope horizontal, J^T J singular in z) or
    angles from a wildly implausible drive feedback give a finite answer whose residual says it
    is wrong; a 500 Hz loop must never die of a singular matrix."""
    p = np.array([1.5, 0.6, -0.6])
    fk = kin.forward_kinematics(kin.winch_angles(p, rig), rig, guess=np.array([1.5, 0.6, 0.0]),
                                max_iterations=10)
    assert np.all(np.isfinite(fk.position))
    # stuck in the plane: the ropes' lengths disagree with it by decimetres
    assert float(fk.residual) > 0.05
    wild = kin.forward_kinematics(np.array([1e6, 0.0, 1e6, 0.0]), rig, max_iterations=10)
    assert float(wild.residual) > 1e3


def test_symmetric_point_gives_mirrored_rope_lengths(rig):
    centre = np.array([rig.box[0] / 2, rig.box[1] / 2, 0.0])
    p = np.array([1.8, 0.3, -0.3])
    mirrored = 2 * centre - p  # point reflection about the box's vertical axis
    mirrored[2] = p[2]
    lengths, lengths_m = kin.rope_lengths(p, rig.anchors), kin.rope_lengths(mirrored, rig.anchors)
    # Reflection through the vertical centre axis swaps anchors 1<->3 and 2<->4.
    np.testing.assert_allclose(lengths_m, lengths[[2, 3, 0, 1]], rtol=1e-14)
    # Mirror in x only (x -> a - x) swaps 1<->4 and 2<->3.
    mx = p.copy()
    mx[0] = rig.box[0] - p[0]
    np.testing.assert_allclose(kin.rope_lengths(mx, rig.anchors), lengths[[3, 2, 1, 0]],
                               rtol=1e-14)
    # The box centre is equidistant from all four anchors.
    c = np.array([1.5, 0.6, -0.6])
    assert np.ptp(kin.rope_lengths(c, rig.anchors)) < 1e-15


def test_jacobian_matches_finite_differences(rig):
    rng = np.random.default_rng(0)
    points = workspace_grid(rig, 5)
    h = 1e-6
    for p in points[::7]:
        jac = kin.jacobian(p, rig)
        fd = np.column_stack([(kin.winch_angles(p + h * e, rig) - kin.winch_angles(p - h * e, rig))
                              / (2 * h) for e in np.eye(3)])
        assert np.max(np.abs(jac - fd)) / np.max(np.abs(jac)) < 1e-6
        v = rng.normal(size=3)
        jdot = kin.jacobian_dot(p, v, rig)
        fd_dot = (kin.jacobian(p + h * v, rig) - kin.jacobian(p - h * v, rig)) / (2 * h)
        assert np.max(np.abs(jdot - fd_dot)) / np.max(np.abs(jdot)) < 1e-6


def test_winch_acceleration_is_second_derivative_along_a_path(rig):
    def path(t):
        return np.array([1.5 + 0.3 * np.sin(t), 0.6 + 0.2 * np.cos(2 * t), -0.6 + 0.1 * t])

    def vel(t):
        return np.array([0.3 * np.cos(t), -0.4 * np.sin(2 * t), 0.1])

    def acc(t):
        return np.array([-0.3 * np.sin(t), -0.8 * np.cos(2 * t), 0.0])

    t, h = 0.7, 1e-4
    fd = (kin.winch_angles(path(t + h), rig) - 2 * kin.winch_angles(path(t), rig)
          + kin.winch_angles(path(t - h), rig)) / h ** 2
    exact = kin.winch_accelerations(path(t), vel(t), acc(t), rig)
    np.testing.assert_allclose(exact, fd, rtol=1e-5, atol=1e-6)
    # the one-pass form of inverse_kinematics: same derivatives of the same angles
    theta, rate, accel = kin.winch_reference(path(t), vel(t), acc(t), rig)
    fd_rate = (kin.winch_angles(path(t + h), rig) - kin.winch_angles(path(t - h), rig)) / (2 * h)
    np.testing.assert_allclose(theta, kin.winch_angles(path(t), rig), rtol=1e-15)
    np.testing.assert_allclose(rate, fd_rate, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(accel, fd, rtol=1e-5, atol=1e-6)
    # and vectorised over points
    ts = np.linspace(0.0, 2.0, 7)
    batch = kin.winch_reference(np.array([path(x) for x in ts]), np.array([vel(x) for x in ts]),
                                np.array([acc(x) for x in ts]), rig)
    np.testing.assert_allclose(batch[2][3], kin.winch_accelerations(path(ts[3]), vel(ts[3]),
                                                                    acc(ts[3]), rig), rtol=1e-12)


def test_vectorised_jacobian_matches_pointwise(rig):
    points = workspace_grid(rig, 4)
    batch = kin.jacobian(points, rig)
    for k in (0, len(points) // 2, -1):
        np.testing.assert_array_equal(batch[k], kin.jacobian(points[k], rig))


@pytest.mark.parametrize('point, words', [
    ([1.5, 0.6, 0.1], 'z = 0.1'),
    ([3.5, 0.6, -0.6], 'x = 3.5'),
    ([1.5, -0.2, -0.6], 'y = -0.2'),
    ([1.5, 0.6, -1.5], 'z = -1.5'),
    ([0.1, 0.1, -0.1], 'anchor of cable_4'),
    ([float('nan'), 0.6, -0.6], 'not finite'),
])
def test_workspace_error_names_the_broken_limit(rig, point, words):
    with pytest.raises(WorkspaceError, match=words.replace('.', r'\.')):
        kin.check_workspace(np.array(point), rig)
    assert not kin.in_workspace(np.array(point), rig)


def test_paper_points_are_inside(rig):
    for p in ([1.8, 0.3, -0.3], [1.2, 0.9, -0.9]):
        kin.check_workspace(np.array(p), rig)
