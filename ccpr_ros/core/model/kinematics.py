# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Kinematics of the four-rope carrier: rope lengths, winch angles, Jacobian, FK, workspace.

Conventions (doc/design.md, "Frames"): frame ``world`` z up, origin at the anchor of rope k
(winch 4, paper eq. 17), anchors in the plane z = 0, carrier below. Ropes are straight and
massless. A winch angle is the drum angle after the gear with +theta paying rope out, and its zero
is a rope wound up to its anchor: ``theta_i = l_i / R``. Homing on hardware (the CAN driver)
makes encoder angles absolute in this convention.

Every function takes positions of shape ``(..., 3)`` and works on any number of points at once.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.errors import WorkspaceError
from ccpr_ros.core.model.region import Region

_MIN_LENGTH = 1e-9  # [m] guards the division by a rope length at an anchor


def rope_vectors(p: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Vectors from each anchor to the carrier, shape ``(..., 4, 3)`` [m]."""
    return np.asarray(p, dtype=float)[..., None, :] - anchors


def rope_lengths(p: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Straight rope lengths ``l_i = |p - A_i|``, shape ``(..., 4)`` [m]."""
    return np.linalg.norm(rope_vectors(p, anchors), axis=-1)


def rope_directions(p: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Unit vectors from anchor to carrier, ``u_i = (p - A_i) / l_i``, shape ``(..., 4, 3)``."""
    d = rope_vectors(p, anchors)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), _MIN_LENGTH)


def winch_angles(p: np.ndarray, rig: Rig) -> np.ndarray:
    """Inverse kinematics: winch angles ``theta_i = l_i / R`` of carrier positions [rad]."""
    return rope_lengths(p, rig.anchors) / rig.winch_radius


def jacobian(p: np.ndarray, rig: Rig) -> np.ndarray:
    """J of eqs. 1-2, ``theta_dot = J p_dot``; row i is ``u_i^T / R``. Shape ``(..., 4, 3)``."""
    return rope_directions(p, rig.anchors) / rig.winch_radius


def jacobian_dot(p: np.ndarray, v: np.ndarray, rig: Rig) -> np.ndarray:
    """Time derivative of J along a motion with velocity ``v``, shape ``(..., 4, 3)``.

    ``dJ_i/dt = (v - u_i (u_i . v)) / (R l_i)``: the rate of change of a unit vector is the part
    of the velocity normal to it, over the rope length.
    """
    d = rope_vectors(p, rig.anchors)
    length = np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), _MIN_LENGTH)
    u = d / length
    v = np.asarray(v, dtype=float)[..., None, :]
    return (v - u * np.sum(u * v, axis=-1, keepdims=True)) / (rig.winch_radius * length)


def winch_rates(p: np.ndarray, v: np.ndarray, rig: Rig) -> np.ndarray:
    """``theta_dot = J p_dot`` (eq. 1), shape ``(..., 4)`` [rad/s]."""
    return np.einsum('...ij,...j->...i', jacobian(p, rig), v)


def winch_accelerations(p: np.ndarray, v: np.ndarray, a: np.ndarray, rig: Rig) -> np.ndarray:
    """``theta_ddot = J p_ddot + dJ/dt p_dot``, shape ``(..., 4)`` [rad/s^2]."""
    return (np.einsum('...ij,...j->...i', jacobian(p, rig), a)
            + np.einsum('...ij,...j->...i', jacobian_dot(p, v, rig), v))


def winch_reference(p: np.ndarray, v: np.ndarray, a: np.ndarray, rig: Rig
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Winch angles, rates and accelerations of a carrier reference ``(p, v, a)``, each
    ``(..., 4)``: :func:`winch_angles`, :func:`winch_rates` and :func:`winch_accelerations` in
    one pass over the rope vectors (the 500 Hz path of inverse_kinematics).

    With ``u_i`` the rope direction and ``l_i`` its length, ``theta_dot_i = (u_i . v) / R`` and,
    since ``du_i/dt = (v - u_i (u_i . v)) / l_i``,
    ``theta_ddot_i = (u_i . a + (|v|^2 - (u_i . v)^2) / l_i) / R``.
    """
    # Elementwise products and sums rather than einsum: on one (4, 3) sample, at 500 Hz,
    # einsum's subscript parsing costs more than the arithmetic.
    d = rope_vectors(p, rig.anchors)
    v = np.asarray(v, dtype=float)[..., None, :]
    a = np.asarray(a, dtype=float)[..., None, :]
    length = np.sqrt((d * d).sum(axis=-1))
    safe = np.maximum(length, _MIN_LENGTH)
    along = (d * v).sum(axis=-1) / safe  # u_i . v
    curvature = ((v * v).sum(axis=-1) - along * along) / safe
    r = rig.winch_radius
    return length / r, along / r, ((d * a).sum(axis=-1) / safe + curvature) / r


@dataclasses.dataclass(frozen=True)
class FkResult:
    """Forward kinematics of four winch angles.

    :ivar position: least-squares carrier position [m], shape ``(..., 3)``.
    :ivar residual: RMS mismatch between the four rope lengths and those of ``position`` [m]:
        zero for consistent ropes; a measure of how far the four angles disagree.
    :ivar converged: whether Gauss-Newton met its tolerance.
    :ivar iterations: iterations used.
    """

    position: np.ndarray
    residual: np.ndarray
    converged: bool
    iterations: int


def forward_kinematics(theta: np.ndarray, rig: Rig, guess: np.ndarray | None = None,
                       tol: float = 1e-12, max_iterations: int = 50) -> FkResult:
    """Carrier position from four winch angles by least squares on the rope lengths.

    Four lengths over-determine three coordinates, so this minimises
    ``sum_i (|p - A_i| - R theta_i)^2`` by Gauss-Newton from ``guess`` (default: the box centre),
    and reports the residual as a rope-consistency measure.

    :param theta: winch angles [rad], shape ``(..., 4)``.
    :param guess: start point [m], shape ``(..., 3)`` or ``(3,)``.
    """
    theta = np.asarray(theta, dtype=float)
    target = theta * rig.winch_radius
    centre = np.array([rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2])
    p = np.broadcast_to(centre if guess is None else np.asarray(guess, dtype=float),
                        theta.shape[:-1] + (3,)).copy()
    converged = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        d = rope_vectors(p, rig.anchors)
        length = np.maximum(np.linalg.norm(d, axis=-1), _MIN_LENGTH)
        r = length - target
        jac = d / length[..., None]  # d l_i / d p
        jtj = np.einsum('...ki,...kj->...ij', jac, jac)
        jtr = np.einsum('...ki,...k->...i', jac, r)
        try:
            step = np.linalg.solve(jtj, jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            # a rank-deficient J^T J (the carrier in the anchor plane, or thrown far out by
            # implausible angles): the least-norm step; the residual then says how bad it is
            step = (np.linalg.pinv(jtj) @ jtr[..., None])[..., 0]
        p -= step
        if np.max(np.abs(step), initial=0.0) < tol:
            converged = True
            break
    residual = rope_lengths(p, rig.anchors) - target
    rms = np.sqrt(np.mean(residual * residual, axis=-1))
    return FkResult(position=p, residual=rms, converged=converged, iterations=iterations)


def workspace_violation(p: np.ndarray, rig: Rig) -> str | None:
    """Say which limit of the goal workspace (:meth:`Region.goal_workspace`) a single point
    breaks, or ``None`` if it is inside."""
    p = np.asarray(p, dtype=float)
    if p.shape != (3,):
        return f'position must have 3 coordinates, got shape {p.shape}'
    return Region.goal_workspace(rig).violation(p.tolist())


def check_workspace(p: np.ndarray, rig: Rig) -> None:
    """Raise :class:`WorkspaceError` naming the broken limit if ``p`` is outside the workspace."""
    reason = workspace_violation(p, rig)
    if reason is not None:
        raise WorkspaceError(f'point {np.asarray(p).tolist()} is outside the workspace: {reason}')


def in_workspace(p: np.ndarray, rig: Rig) -> np.ndarray:
    """Vectorised goal-workspace test, shape ``(...)`` of bool."""
    return Region.goal_workspace(rig).contains(p)


def refine_position(lengths, anchors, guess, iterations: int = 12, tol: float = 1e-7
                    ) -> tuple[tuple[float, float, float], float]:
    """Least-squares carrier position from four rope lengths, warm-started: Gauss-Newton steps
    of :func:`forward_kinematics` in plain floats (cheap enough for every control tick, and from
    the previous position at the control rate a few steps converge; doc/performance.md, "Costs
    in the code") until a step is below ``tol``.

    :returns: ``(position, rms length mismatch [m])`` at the last iterate.
    """
    x, y, z = (float(c) for c in guess)
    for k in range(iterations + 1):
        a11 = a12 = a13 = a22 = a23 = a33 = b1 = b2 = b3 = sq = 0.0
        for (ax, ay, az), target in zip(anchors, lengths):
            dx, dy, dz = x - ax, y - ay, z - az
            length = math.sqrt(dx * dx + dy * dy + dz * dz) or _MIN_LENGTH
            r = length - target
            sq += r * r
            ux, uy, uz = dx / length, dy / length, dz / length
            a11 += ux * ux
            a12 += ux * uy
            a13 += ux * uz
            a22 += uy * uy
            a23 += uy * uz
            a33 += uz * uz
            b1 += ux * r
            b2 += uy * r
            b3 += uz * r
        if k == iterations:
            return (x, y, z), math.sqrt(sq / len(lengths))
        # the 3x3 normal equations (symmetric), by Cramer's rule
        c11, c12, c13 = a22 * a33 - a23 * a23, a13 * a23 - a12 * a33, a12 * a23 - a13 * a22
        det = a11 * c11 + a12 * c12 + a13 * c13
        if det == 0.0:
            return (x, y, z), math.sqrt(sq / len(lengths))
        c22, c23, c33 = a11 * a33 - a13 * a13, a12 * a13 - a11 * a23, a11 * a22 - a12 * a12
        dx = (c11 * b1 + c12 * b2 + c13 * b3) / det
        dy = (c12 * b1 + c22 * b2 + c23 * b3) / det
        dz = (c13 * b1 + c23 * b2 + c33 * b3) / det
        x, y, z = x - dx, y - dy, z - dz
        if abs(dx) + abs(dy) + abs(dz) < tol:
            iterations = k + 1  # one more pass for the mismatch at the final point
    raise AssertionError('unreachable')
