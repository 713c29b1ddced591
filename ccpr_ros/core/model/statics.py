# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Rope forces: the paper's projection mapping (eqs. 7-18) and a consistent tension distribution.

Two different things are called "rope force" here, on purpose:

* :func:`paper_rope_forces` is the published model: each rope force is the projection of the
  total external force onto that rope, ``F_i = u_i . F`` (eq. 13 for rope k, eqs. 14-17 for the
  others), i.e. ``F_nabla = C F`` with the rows of C the rope unit vectors (eq. 18). With +theta
  paying rope out, ``F_i`` is the negative of a tension. It does not balance F in general
  (``C^T C != I``) and does not keep ropes taut.
* :func:`tension_distribution` is statics: four non-negative tensions that exactly balance the
  force on the carrier, with one redundant degree of freedom (4 ropes, 3 DOF) chosen to keep the
  tensions as far as possible inside ``[tension_min, tension_max]``.

Wrench feasibility (can bounded tensions hold the carrier here, under this force?) is closed
form, one set of compiled kernels for every user: :func:`feasible_tension_interval`,
:func:`is_wrench_feasible`, :func:`tension_margin` and :func:`tension_distribution` for one
pose, :func:`centred_tensions` and :func:`disturbance_margin` for many (the planner's rope check,
:mod:`ccpr_ros.core.motion.tension`, and its per-tick guard), :func:`wrench_feasibility`
for many points and a set of forces (the workspace map, :mod:`ccpr_ros.core.model.workspace`), and
:func:`elastic_winch_reference`, the elastic model's inverse kinematics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Sequence

from numba import njit, prange
import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model import kinematics
from ccpr_ros.core.model.kinematics import rope_directions


def projection_matrix(p: np.ndarray, rig: Rig) -> np.ndarray:
    """C of eq. 18, rows ``u_i^T`` (anchor to carrier), shape ``(..., 4, 3)``. ``C = R J``."""
    return rope_directions(p, rig.anchors)


def paper_rope_forces(p: np.ndarray, force: np.ndarray, rig: Rig) -> np.ndarray:
    """``F_nabla = C F`` (eqs. 13-18): the paper's rope forces for a total external force ``F``.

    :param force: F of eq. 5 [N], shape ``(..., 3)``.
    :returns: F_1..F_4 [N], shape ``(..., 4)``.
    """
    return np.einsum('...ij,...j->...i', projection_matrix(p, rig), force)


def structure_matrix(p: np.ndarray, rig: Rig) -> np.ndarray:
    """W with ``W T`` = force of the four ropes on the carrier; columns ``-u_i``, shape
    (..., 3, 4)."""
    return -np.swapaxes(rope_directions(p, rig.anchors), -1, -2)


def required_rope_force(acceleration: np.ndarray, external: np.ndarray, rig: Rig) -> np.ndarray:
    """Force the ropes must exert on the carrier: ``m (p_ddot + g e_z) - external`` [N]."""
    gravity = np.array([0.0, 0.0, rig.gravity])
    return rig.carrier_mass * (np.asarray(acceleration, dtype=float) + gravity) \
        - np.asarray(external, dtype=float)


@dataclasses.dataclass(frozen=True)
class TensionResult:
    """A rope tension distribution for one carrier position.

    :ivar tensions: T_1..T_4 [N], shape (4,); for an infeasible force, the best compromise
        (NaN for a degenerate pose).
    :ivar feasible: whether every tension lies in ``[tension_min, tension_max]``.
    :ivar margin: least distance of any tension to its bounds [N]; negative when infeasible
        (by how much the worst rope breaks its bound).
    :ivar residual: ``|W T - f|`` [N], the force balance error (about 1e-12 N).
    """

    tensions: np.ndarray
    feasible: bool
    margin: float
    residual: float


def tension_distribution(p: np.ndarray, rope_force: np.ndarray, rig: Rig,
                         tension_min: float | None = None,
                         tension_max: float | None = None) -> TensionResult:
    """Tensions that balance ``rope_force`` exactly, centred within the tension bounds.

    The solutions of ``W T = f`` form a line ``T = T_0 + lam n`` (``T_0`` the minimum-norm
    solution, ``n`` spanning the null space of W); the centred choice is the ``lam`` where the
    margin ``min_i min(T_i - t_min, t_max - T_i)`` peaks (:func:`interval_and_margin`, closed
    form, the kernels below).

    :param p: carrier position [m], shape (3,).
    :param rope_force: force the ropes must exert on the carrier [N], shape (3,); see
        :func:`required_rope_force`.
    """
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    t0, n = np.empty(4), np.empty(4)
    lo, hi, margin, lam = tension_interval(p[0], p[1], p[2], rope_force[0], rope_force[1],
                                           rope_force[2], rig.anchors, t_lo, t_hi, t0, n)
    tensions = t0 + lam * n
    w = structure_matrix(np.asarray(p, dtype=float), rig)
    return TensionResult(tensions=tensions, feasible=bool(lo <= hi), margin=float(margin),
                         residual=float(np.linalg.norm(w @ tensions - rope_force)))


def elastic_winch_reference(p: np.ndarray, v: np.ndarray, a: np.ndarray, rig: Rig
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Winch angles, rates and accelerations that give elastic ropes the centred tensions at a
    carrier reference ``(p, v, a)``, each (..., 4): the elastic model's inverse kinematics.

    A rope of free length ``L0`` stretched to ``l`` pulls ``EA (l - L0) / L0``; for the centred
    tensions ``T`` of ``m (p_dd + g e_z)`` (:func:`tension_distribution`) that is
    ``L0 = l / (1 + T / EA)``, so ``theta = L0 / R``. The plain IK (``theta = l / R``) leaves
    every rope unstretched: an elastic carrier commanded that way sags until they have
    stretched (most where the ropes are nearly horizontal: doc/safety.md, "Limits of what is
    covered"), and its own compliance picks
    the distribution, which near the walls leaves a rope below ``t_min`` at rest. The rates
    and accelerations are those of the rigid reference scaled the same way (the tension rate's
    share, ``l T_d / EA``, is below 1e-3 of them). Used by ``inverse_kinematics`` at 500 Hz and
    by the headless closed-loop studies, so both command the same angles.
    """
    theta, theta_d, theta_dd = kinematics.winch_reference(p, v, a, rig)
    tensions, _ = centred_tensions(p, required_rope_force(a, np.zeros(3), rig), rig)
    stretch = 1.0 + tensions / rig.rope.axial_stiffness
    return theta / stretch, theta_d / stretch, theta_dd / stretch


# --------------------------------------------------------------------------- wrench feasibility
#
# Four ropes, three force components: the tensions that balance a force f are the line
# T = T0 + lam n (T0 the minimum-norm solution of W T = f, n the unit null vector of W). The
# bounds t_min <= T_i <= t_max cut that line to an interval [lam_low, lam_high], empty when no
# tensions within bounds hold the carrier; the centred tensions sit where the margin to the
# bounds peaks inside it. Everything below is closed form (no LP, no SVD), in numba kernels
# shared by every user: the planner's rope check (per plan sample and per control tick), the
# elastic inverse kinematics, the workspace map and the one-pose functions.

_KERNEL = dict(cache=True, error_model='numpy')


class TensionInterval(NamedTuple):
    """The tensions that hold the carrier: ``T(lam) = t0 + lam n`` for ``lam`` in
    ``[lam_low, lam_high]``; empty (``lam_low > lam_high``) when none lie within the bounds.

    :ivar lam_low: least feasible ``lam`` [N] (``+inf`` for a degenerate pose).
    :ivar lam_high: largest feasible ``lam`` [N] (``-inf`` for a degenerate pose).
    :ivar t0: minimum-norm tensions balancing the force [N] (4,) (NaN if degenerate).
    :ivar n: unit null vector of W (4,), sign chosen so that its first non-zero entry is > 0.
    """

    lam_low: float
    lam_high: float
    t0: np.ndarray
    n: np.ndarray

    @property
    def feasible(self) -> bool:
        """Whether tensions within the bounds hold the carrier."""
        return bool(self.lam_low <= self.lam_high)

    def tensions(self, lam: float) -> np.ndarray:
        """``t0 + lam n`` [N]."""
        return self.t0 + lam * self.n


@njit(**_KERNEL)
def _det3(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """det of the 3x3 matrix with columns a, b, c."""
    return a0 * (b1 * c2 - b2 * c1) - b0 * (a1 * c2 - a2 * c1) + c0 * (a1 * b2 - a2 * b1)


@njit(**_KERNEL)
def rope_units(px, py, pz, anchors, w):
    """Write the unit vectors from the carrier at p to the anchors into the columns of ``w``
    (3, 4): column i is the pull of a unit tension in rope i. False (NaN in ``w``) for a
    carrier at an anchor."""
    for i in range(4):
        dx = anchors[i, 0] - px
        dy = anchors[i, 1] - py
        dz = anchors[i, 2] - pz
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < 1e-12:
            w[:, :] = np.nan
            return False
        w[0, i] = dx / length
        w[1, i] = dy / length
        w[2, i] = dz / length
    return True


@njit(**_KERNEL)
def tension_line(px, py, pz, fx, fy, fz, anchors, t0, n):
    """Write the balancing line ``T = t0 + lam n`` of the carrier at p under the rope force f
    into ``t0`` (4) and ``n`` (4); returns False for a degenerate pose (the carrier at an anchor,
    or the four ropes in one plane, e.g. at z = 0: W has rank < 3 and no finite tensions hold a
    vertical load), leaving NaN in both."""
    w = np.empty((3, 4))
    if not rope_units(px, py, pz, anchors, w):
        t0[:] = np.nan
        n[:] = np.nan
        return False
    # Null vector by the generalised cross product: n_i = (-1)^i det(W without column i).
    m = np.empty(4)
    for i in range(4):
        a, b, c = (1, 2, 3) if i == 0 else (0, 2, 3) if i == 1 else (0, 1, 3) if i == 2 \
            else (0, 1, 2)
        m[i] = _det3(w[0, a], w[1, a], w[2, a], w[0, b], w[1, b], w[2, b],
                     w[0, c], w[1, c], w[2, c])
    norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3])
    if norm < 1e-12:  # unit columns: the minors are O(1) for a well-posed pose
        t0[:] = np.nan
        n[:] = np.nan
        return False
    sign = 1.0
    for i in range(4):
        s = m[i] if i % 2 == 0 else -m[i]
        if s != 0.0:
            sign = 1.0 if s > 0.0 else -1.0
            break
    for i in range(4):
        n[i] = sign * (m[i] if i % 2 == 0 else -m[i]) / norm
    # A particular solution with the rope of the largest minor at zero (Cramer's rule on the
    # best-conditioned 3x3 block), then the component along n removed: the minimum-norm t0.
    j = 0
    for i in range(1, 4):
        if abs(m[i]) > abs(m[j]):
            j = i
    a, b, c = (1, 2, 3) if j == 0 else (0, 2, 3) if j == 1 else (0, 1, 3) if j == 2 \
        else (0, 1, 2)
    d = m[j]
    t0[j] = 0.0
    t0[a] = _det3(fx, fy, fz, w[0, b], w[1, b], w[2, b], w[0, c], w[1, c], w[2, c]) / d
    t0[b] = _det3(w[0, a], w[1, a], w[2, a], fx, fy, fz, w[0, c], w[1, c], w[2, c]) / d
    t0[c] = _det3(w[0, a], w[1, a], w[2, a], w[0, b], w[1, b], w[2, b], fx, fy, fz) / d
    along = t0[0] * n[0] + t0[1] * n[1] + t0[2] * n[2] + t0[3] * n[3]
    for i in range(4):
        t0[i] -= along * n[i]
    return True


@njit(**_KERNEL)
def interval_and_margin(t0, n, t_lo, t_hi):
    """``(lam_low, lam_high, margin, lam)`` of a balancing line: the feasible interval of lam,
    the tension margin ``max_lam min_i min(T_i - t_lo, t_hi - T_i)`` [N] (< 0 when
    infeasible) and the ``lam`` where it peaks (the centred tensions ``t0 + lam n``).

    With ``a_i = t0_i - (t_lo + t_hi) / 2`` the margin is ``(t_hi - t_lo) / 2 -
    min_lam max_i |a_i + lam n_i|``: a convex piecewise-linear minimum, reached where two of
    the lines ``+-(a_i + lam n_i)`` cross, so checking those 16 crossings is exact.
    """
    lo = -np.inf
    hi = np.inf
    for i in range(4):
        if n[i] > 0.0:
            lo = max(lo, (t_lo - t0[i]) / n[i])
            hi = min(hi, (t_hi - t0[i]) / n[i])
        elif n[i] < 0.0:
            lo = max(lo, (t_hi - t0[i]) / n[i])
            hi = min(hi, (t_lo - t0[i]) / n[i])
        elif t0[i] < t_lo or t0[i] > t_hi:
            lo = np.inf
            hi = -np.inf
    mid = 0.5 * (t_lo + t_hi)
    best = np.inf
    best_lam = 0.0
    for i in range(4):
        ai = t0[i] - mid
        for k in range(i, 4):
            ak = t0[k] - mid
            for sgn in (-1.0, 1.0):
                if k == i and sgn > 0.0:
                    continue
                den = n[i] - sgn * n[k]
                if den == 0.0:
                    continue
                lam = -(ai - sgn * ak) / den
                worst = 0.0
                for q in range(4):
                    worst = max(worst, abs(t0[q] - mid + lam * n[q]))
                if worst < best:
                    best, best_lam = worst, lam
    if best == np.inf:  # n == 0 cannot happen for a valid line; keep lam = 0
        best = 0.0
        for q in range(4):
            best = max(best, abs(t0[q] - mid))
    return lo, hi, 0.5 * (t_hi - t_lo) - best, best_lam


@njit(**_KERNEL)
def tension_interval(px, py, pz, fx, fy, fz, anchors, t_lo, t_hi, t0, n):
    """:func:`tension_line` then :func:`interval_and_margin`: ``(lam_low, lam_high, margin,
    lam)``; a degenerate pose is ``(inf, -inf, -inf, 0)`` with NaN in ``t0`` and ``n``."""
    if not tension_line(px, py, pz, fx, fy, fz, anchors, t0, n):
        return np.inf, -np.inf, -np.inf, 0.0
    return interval_and_margin(t0, n, t_lo, t_hi)


@njit(**_KERNEL)
def centred(px, py, pz, fx, fy, fz, anchors, t_lo, t_hi, out):
    """Write the centred tensions into ``out`` (4); returns ``(feasible, margin)``."""
    n = np.empty(4)
    lo, hi, margin, lam = tension_interval(px, py, pz, fx, fy, fz, anchors, t_lo, t_hi, out, n)
    for i in range(4):
        out[i] += lam * n[i]
    return lo <= hi, margin


@njit(**_KERNEL)
def disturbance_margin_one(px, py, pz, fx, fy, fz, anchors, t_lo, t_hi):
    """The largest force [N], in any direction, that tensions within ``[t_lo, t_hi]`` still
    balance on top of the rope force f (negative: f itself is not held; -inf: degenerate).

    The forces the four ropes exert, ``W T`` for ``T`` in the box, form a zonotope whose 12
    facets are spanned by pairs of rope directions, normals ``+-(w_i x w_j) / |w_i x w_j|``;
    this is the distance of f to its nearest facet, ``min_k (h(n_k) - n_k . f)`` with the
    support function ``h(n) = n . W (t_lo + t_hi) / 2 + (t_hi - t_lo) / 2 sum_i |n . w_i|``.
    It is >= 0 exactly when :func:`tension_interval` is non-empty.
    """
    w = np.empty((3, 4))
    if not rope_units(px, py, pz, anchors, w):
        return -np.inf
    best = np.inf
    for a in range(4):
        for b in range(a + 1, 4):
            nx = w[1, a] * w[2, b] - w[2, a] * w[1, b]
            ny = w[2, a] * w[0, b] - w[0, a] * w[2, b]
            nz = w[0, a] * w[1, b] - w[1, a] * w[0, b]
            size = math.sqrt(nx * nx + ny * ny + nz * nz)
            if size < 1e-12:  # two ropes along one line: no facet of their own
                continue
            nx, ny, nz = nx / size, ny / size, nz / size
            spread, along = 0.0, 0.0
            for i in range(4):
                dot = nx * w[0, i] + ny * w[1, i] + nz * w[2, i]
                spread += abs(dot)
                along += dot
            offset = 0.5 * (t_lo + t_hi) * along - (nx * fx + ny * fy + nz * fz)
            spread *= 0.5 * (t_hi - t_lo)
            best = min(best, spread + offset, spread - offset)
    return best


@njit(**_KERNEL)
def point_feasibility(px, py, pz, forces, anchors, t_lo, t_hi, t0, n):
    """One point against every force of a set (M, 3): ``(feasible for all, least margin)``;
    ``t0`` and ``n`` (4) are work space."""
    ok = True
    least = np.inf
    for m in range(forces.shape[0]):
        lo, hi, marg, _ = tension_interval(px, py, pz, forces[m, 0], forces[m, 1], forces[m, 2],
                                           anchors, t_lo, t_hi, t0, n)
        ok = ok and lo <= hi
        least = min(least, marg)
    return ok, least


@njit(cache=True, error_model='numpy', parallel=True)
def _feasibility_many(points, forces, anchors, t_lo, t_hi, feasible, margin):
    for k in prange(points.shape[0]):
        t0 = np.empty(4)
        n = np.empty(4)
        feasible[k], margin[k] = point_feasibility(points[k, 0], points[k, 1], points[k, 2],
                                                   forces, anchors, t_lo, t_hi, t0, n)


@njit(**_KERNEL)
def _centred_many(points, forces, anchors, t_lo, t_hi, tensions, margin):
    for k in range(points.shape[0]):
        _, margin[k] = centred(points[k, 0], points[k, 1], points[k, 2], forces[k, 0],
                               forces[k, 1], forces[k, 2], anchors, t_lo, t_hi, tensions[k])


@njit(**_KERNEL)
def _disturbance_many(points, forces, anchors, t_lo, t_hi, out):
    for k in range(points.shape[0]):
        out[k] = disturbance_margin_one(points[k, 0], points[k, 1], points[k, 2], forces[k, 0],
                                        forces[k, 1], forces[k, 2], anchors, t_lo, t_hi)


def _bounds(rig: Rig, tension_min: float | None, tension_max: float | None
            ) -> tuple[float, float]:
    return (rig.rope.tension_min if tension_min is None else float(tension_min),
            rig.rope.tension_max if tension_max is None else float(tension_max))


def _rows(p: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Positions (..., 3) and forces broadcast to them, as contiguous rows (K, 3)."""
    p = np.asarray(p, dtype=float)
    f = np.broadcast_to(np.asarray(force, dtype=float), p.shape)
    return (np.ascontiguousarray(p.reshape(-1, 3)), np.ascontiguousarray(f.reshape(-1, 3)),
            p.shape[:-1])


def feasible_tension_interval(p: Sequence[float], rope_force: Sequence[float], rig: Rig,
                              tension_min: float | None = None,
                              tension_max: float | None = None) -> TensionInterval:
    """The rope tensions within ``[tension_min, tension_max]`` that hold the carrier at ``p``.

    Closed form, so the planner may call it every control tick (its cost: doc/performance.md,
    "Costs in the code").

    :param p: carrier position [m] (3,).
    :param rope_force: the force the ropes must exert on the carrier [N] (3,):
        ``m (p_ddot + g e_z) - external`` (:func:`required_rope_force`).
    :param tension_min: default ``rope.tension_min``; ``tension_max``: ``rope.tension_max``.
    :returns: ``(lam_low, lam_high, t0, n)``: :class:`TensionInterval`.
    """
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    t0 = np.empty(4)
    n = np.empty(4)
    lo, hi, _, _ = tension_interval(p[0], p[1], p[2], rope_force[0], rope_force[1],
                                    rope_force[2], rig.anchors, t_lo, t_hi, t0, n)
    return TensionInterval(lo, hi, t0, n)


def is_wrench_feasible(p: Sequence[float], rope_force: Sequence[float] | np.ndarray, rig: Rig,
                       tension_min: float | None = None,
                       tension_max: float | None = None) -> bool:
    """Whether tensions within the bounds hold the carrier at ``p`` under ``rope_force`` [N]
    (the force the ropes must exert: :func:`required_rope_force`), or under every force of a
    set given as rows (M, 3): for a disturbance bound ``+-d`` along an axis, pass
    ``m (p_ddot + g e_z) -+ d``, the set's two ends (:func:`wrench_feasibility` says why)."""
    if len(rope_force) and not np.isscalar(rope_force[0]):
        return all(is_wrench_feasible(p, f, rig, tension_min, tension_max) for f in rope_force)
    return feasible_tension_interval(p, rope_force, rig, tension_min, tension_max).feasible


def tension_margin(p: Sequence[float], rope_force: Sequence[float], rig: Rig,
                   tension_min: float | None = None, tension_max: float | None = None) -> float:
    """The best tension margin [N]: how far the best balancing tensions stay inside the bounds
    (negative: by how much the best compromise breaks one; ``-inf`` for a degenerate pose).
    Equal to :func:`tension_distribution`'s ``margin``."""
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    t0 = np.empty(4)
    n = np.empty(4)
    return float(tension_interval(p[0], p[1], p[2], rope_force[0], rope_force[1],
                                  rope_force[2], rig.anchors, t_lo, t_hi, t0, n)[2])


def centred_tensions(p: np.ndarray, rope_force: np.ndarray, rig: Rig,
                     tension_min: float | None = None, tension_max: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tension_distribution` for many poses at once, compiled: the centred tensions
    (..., 4) [N] and their margin (...) [N] (< 0: not held within the bounds).

    :param p: carrier positions (..., 3) [m]; ``rope_force`` (..., 3) [N] broadcast to them.
    """
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    rows, forces, shape = _rows(p, rope_force)
    tensions = np.empty((len(rows), 4))
    margin = np.empty(len(rows))
    _centred_many(rows, forces, np.ascontiguousarray(rig.anchors, dtype=float), t_lo, t_hi,
                  tensions, margin)
    return tensions.reshape(shape + (4,)), margin.reshape(shape)


def disturbance_margin(p: np.ndarray, rope_force: np.ndarray, rig: Rig,
                       tension_min: float | None = None, tension_max: float | None = None
                       ) -> np.ndarray:
    """The largest disturbance [N], in any direction, on top of ``rope_force`` that tensions
    within the bounds still balance (:func:`disturbance_margin_one`), shape (...); negative
    when ``rope_force`` itself is not held.

    :param p: carrier positions (..., 3) [m]; ``rope_force`` (..., 3) [N] broadcast to them.
    """
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    rows, forces, shape = _rows(p, rope_force)
    out = np.empty(len(rows))
    _disturbance_many(rows, forces, np.ascontiguousarray(rig.anchors, dtype=float), t_lo, t_hi,
                      out)
    return out.reshape(shape)


def wrench_feasibility(points: np.ndarray, rope_forces: np.ndarray, rig: Rig,
                       tension_min: float | None = None, tension_max: float | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Feasibility of many carrier positions under a set of rope forces, in parallel.

    A point is feasible when, for every force of the set, tensions within the bounds hold the
    carrier (each force may use its own tensions). For a segment of forces (the wind along an
    axis with any amplitude up to its peak) its two ends suffice: the forces that bounded
    tensions can exert, ``W [t_min, t_max]^4``, form a convex set (the image of a box under a
    linear map), so it holds a whole segment when it holds both ends; and the margin is a
    concave function of the force (a maximum of a concave function over an affine fibre), so
    its least value over the segment is at one end too.

    :param points: carrier positions [m] (N, 3).
    :param rope_forces: rope forces [N] (M, 3) or one (3,) (:func:`required_rope_force`).
    :returns: ``feasible`` (N,) bool and ``margin`` (N,) [N], the least margin over the set.
    """
    t_lo, t_hi = _bounds(rig, tension_min, tension_max)
    pts = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 3))
    forces = np.ascontiguousarray(np.asarray(rope_forces, dtype=float).reshape(-1, 3))
    feasible = np.empty(pts.shape[0], dtype=np.bool_)
    margin = np.empty(pts.shape[0])
    _feasibility_many(pts, forces, np.ascontiguousarray(rig.anchors, dtype=float), t_lo, t_hi,
                      feasible, margin)
    return feasible, margin
