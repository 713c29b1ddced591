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
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ccpr_ros.core.config import Rig
from ccpr_ros.core.kinematics import rope_directions, rope_lengths, winch_angles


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
    """W with ``W T`` = force of the four ropes on the carrier; columns ``-u_i``, shape (..., 3, 4)."""
    return -np.swapaxes(rope_directions(p, rig.anchors), -1, -2)


def required_rope_force(acceleration: np.ndarray, external: np.ndarray, rig: Rig) -> np.ndarray:
    """Force the ropes must exert on the carrier: ``m (p_ddot + g e_z) - external`` [N]."""
    gravity = np.array([0.0, 0.0, rig.gravity])
    return rig.carrier_mass * (np.asarray(acceleration, dtype=float) + gravity) \
        - np.asarray(external, dtype=float)


@dataclasses.dataclass(frozen=True)
class TensionResult:
    """A rope tension distribution for one carrier position.

    :ivar tensions: T_1..T_4 [N], shape (4,); for an infeasible force, the best compromise.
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
    solution, ``n`` spanning the null space of W). The margin ``min_i min(T_i - t_min,
    t_max - T_i)`` is concave and piecewise linear in ``lam``; its maximum lies where two of the
    bounding lines cross, so the best ``lam`` is found exactly by checking those crossings.

    :param p: carrier position [m], shape (3,).
    :param rope_force: force the ropes must exert on the carrier [N], shape (3,); see
        :func:`required_rope_force`.
    """
    t_lo = rig.rope.tension_min if tension_min is None else tension_min
    t_hi = rig.rope.tension_max if tension_max is None else tension_max
    w = structure_matrix(np.asarray(p, dtype=float), rig)
    f = np.asarray(rope_force, dtype=float)
    t0 = np.linalg.lstsq(w, f, rcond=None)[0]
    n = np.linalg.svd(w)[2][-1]
    # Bounding lines of the margin: T_i - t_lo = t0_i - t_lo + lam n_i and t_hi - T_i.
    offsets = np.concatenate([t0 - t_lo, t_hi - t0])
    slopes = np.concatenate([n, -n])
    candidates = [0.0]
    for i in range(len(slopes)):
        for j in range(i + 1, len(slopes)):
            if abs(slopes[i] - slopes[j]) > 1e-12:
                candidates.append((offsets[j] - offsets[i]) / (slopes[i] - slopes[j]))
    lam = np.array(candidates)
    margins = np.min(offsets[:, None] + slopes[:, None] * lam[None, :], axis=0)
    best = int(np.argmax(margins))
    tensions = t0 + lam[best] * n
    margin = float(margins[best])
    return TensionResult(tensions=tensions, feasible=margin >= 0.0, margin=margin,
                         residual=float(np.linalg.norm(w @ tensions - f)))


def elastic_winch_angles(p: np.ndarray, rig: Rig, acceleration: np.ndarray | None = None
                         ) -> np.ndarray:
    """Winch angles that give the elastic ropes the statics tensions at carrier position(s) p.

    The plain IK (``theta = l / R``) makes each free length equal to the geometric length,
    i.e. every rope exactly unstretched; an elastic carrier commanded that way sags until the
    ropes have stretched (millimetres where the ropes are nearly horizontal). With
    ``T = tension_distribution(p, m (a + g e_z))`` the free lengths ``L = l / (1 + T / EA)``
    put the stretched ropes exactly at p (as :meth:`ccpr_ros.core.plants.ElasticPlant.reset` does). Used as the
    elastic model's reference together with the feedforward holding voltage, the carrier rests
    exactly at p.

    :param p: positions [m], shape ``(..., 3)``.
    :param acceleration: carrier accelerations for the tensions [m/s^2] (default 0).
    :returns: winch angles [rad], shape ``(..., 4)``.
    """
    p = np.asarray(p, dtype=float)
    acc = np.zeros_like(p) if acceleration is None else np.broadcast_to(acceleration, p.shape)
    load = required_rope_force(acc, np.zeros(3), rig).reshape(-1, 3)
    flat = p.reshape(-1, 3)
    tensions = np.array([tension_distribution(x, f, rig).tensions
                         for x, f in zip(flat, load)]).reshape(p.shape[:-1] + (4,))
    lengths = rope_lengths(p, rig.anchors)
    return lengths / (1.0 + tensions / rig.rope.axial_stiffness) / rig.winch_radius


class RopeStretch:
    """How much shorter than the carrier's distance the free length of each elastic rope must
    be to hold it at rest there, as winch angles: ``l / R - L / R`` with
    ``L = l / (1 + T / EA)`` and T the static tensions of :func:`elastic_winch_angles`.

    For the 500 Hz inverse kinematics: subtracted from ``theta = l / R`` it makes the rigid-rope
    reference hold an elastic carrier where it is meant to be (the PD alone leaves it up to 30 mm
    low where the ropes are nearly horizontal, 1.3 mm with this). The tensions change slowly with
    the position, so they are computed again only when the point has moved ``resolution`` (the
    statics cost about 0.3 ms; the inertial part of the load is left to the PD).
    """

    def __init__(self, rig: Rig, resolution: float = 0.005) -> None:
        self.rig = rig
        self.resolution = resolution
        self._at: np.ndarray | None = None
        self._angles = np.zeros(len(rig.joints))

    def angles(self, p: np.ndarray) -> np.ndarray:
        """The correction [rad] (4,) at carrier position ``p`` [m]."""
        if self._at is None or np.max(np.abs(p - self._at)) > self.resolution:
            self._at = np.array(p, dtype=float)
            rigid = winch_angles(self._at, self.rig)
            self._angles = rigid - elastic_winch_angles(self._at, self.rig)
        return self._angles
