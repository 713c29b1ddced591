# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Fences: the safety envelope seen from the planner, and speed toward it limited by braking.

The planner's fences are the supervisor's envelope (:class:`~ccpr_ros.core.safety.supervisor.Envelope`:
box margins, least depth, anchor clearance, keep-out boxes) grown inwards by the planning
clearance (:func:`planning_clearance`): the narrowest band between the goal workspace and the
envelope, so every accepted goal lies inside the fences and a carrier that lags its reference
by less than the band never reaches the envelope.

Each fence is a surface with a distance ``d`` from the reference and a unit normal ``n``
pointing at it: the six faces of the box (the top one at the least depth), a sphere around
each anchor, the nearest point of each keep-out box. A velocity is limited
(:meth:`Fences.limit`) so that its component toward every fence is at most the speed from
which the carrier stops in ``d`` at the deceleration ``a`` (with a jerk limit ``j``, the
deceleration ramps up first):

    ``v_n <= sqrt(c^2 + 2 a d) - c``,  ``c = a^2 / (2 j)`` (0 without a jerk limit),

and at most ``d / dt``, so that one control step never crosses it (without a jerk limit the
exact speed of braking control steps, :meth:`Fences.braking_speed`). The limit is applied to
each fence in turn, three times round (a corner's fences interact), and then the whole velocity
is scaled down until every fence holds: the result never heads into a fence faster than it can
stop, whatever was asked for; along a fence the motion goes on.
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.safety.envelope import Envelope
from ccpr_ros.core.motion import _kernels as _k

_TINY = 1e-12
_SURFACE = 1e-9  # [m] closer to a keep-out box than this is on its surface


def planning_clearance(rig: Rig) -> float:
    """The narrowest band between the goal workspace and the safety envelope [m]: the walls
    (``workspace.margin - safety.envelope_margin``), the top (``workspace.margin -
    safety.min_depth``) and the anchors (``workspace.anchor_clearance -
    safety.anchor_clearance``)."""
    s = rig.safety
    return min(rig.workspace_margin - s.envelope_margin, rig.workspace_margin - s.min_depth,
               rig.anchor_clearance - s.anchor_clearance)


class Fences:
    """The planner's fences for one rig; every method takes positions of shape (..., 3).

    :param grow: move the fences outwards by this [m] from the planner's view (a test
        margin); 0 = ``Envelope(rig, grow=-planning_clearance(rig))``.
    """

    def __init__(self, rig: Rig, grow: float = 0.0) -> None:
        self.clearance = planning_clearance(rig) - grow
        envelope = Envelope(rig, grow=-self.clearance)
        self.envelope = envelope
        self.low = np.array(envelope.low)
        self.high = np.array(envelope.high)
        self.anchors = np.array(envelope.anchors)
        self.radius = envelope.clearance
        self.boxes = np.array(envelope.boxes, dtype=float).reshape(-1, 2, 3)
        self._packed = (np.array([*self.low, *self.high, self.radius]),
                        np.ascontiguousarray(self.anchors), np.ascontiguousarray(self.boxes))

    @property
    def count(self) -> int:
        """Number of fences: 6 faces, 4 anchors, the keep-out boxes."""
        return 6 + len(self.anchors) + len(self.boxes)

    def distances(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to every fence (..., F) [m] (negative: beyond it) and the unit normals
        pointing at them (..., F, 3)."""
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        d, n = [], []
        for axis in range(3):
            unit = np.zeros(3)
            unit[axis] = 1.0
            d.append(p[..., axis] - self.low[axis])
            n.append(np.broadcast_to(-unit, shape + (3,)))
            d.append(self.high[axis] - p[..., axis])
            n.append(np.broadcast_to(unit, shape + (3,)))
        for anchor in self.anchors:
            to = anchor - p
            length = np.linalg.norm(to, axis=-1)
            d.append(length - self.radius)
            n.append(to / np.maximum(length, _TINY)[..., None])
        for low, high in self.boxes:
            to = np.clip(p, low, high) - p
            length = np.linalg.norm(to, axis=-1)
            # On the surface the direction of `to` is rounding noise, inside it is zero: there
            # the nearest face decides, and the distance is minus the depth.
            gaps = np.concatenate([p - low, high - p], -1)  # (..., 6): to each face, inside
            face = np.abs(gaps).argmin(-1)
            d.append(np.where(length > 0.0, length, -gaps.min(-1).clip(0.0)))
            normal = np.zeros(shape + (3,))
            np.put_along_axis(normal, (face % 3)[..., None],
                              np.where(face < 3, 1.0, -1.0)[..., None], -1)
            n.append(np.where((length > _SURFACE)[..., None],
                              to / np.maximum(length, _TINY)[..., None], normal))
        return np.stack(d, -1), np.stack(n, -2)

    def penetration(self, p: np.ndarray) -> np.ndarray:
        """How far beyond the fences ``p`` is [m] (0 inside), shape (...). A point on a
        keep-out box's surface counts as inside the fences; one in it is as deep as its
        nearest face."""
        d, _ = self.distances(p)
        return np.maximum(-d.min(-1), 0.0)

    def braking_speed(self, d: np.ndarray, deceleration: float, jerk: float = 0.0,
                      dt: float = 0.0) -> np.ndarray:
        """Highest approach speed from which the carrier stops within ``d`` (module docstring).

        With a control step ``dt`` and no jerk limit, the exact speed of steps that brake by
        ``a dt`` each: from ``v = (m + r) a dt`` (``m`` whole, ``0 <= r < 1``) they cover
        ``h (m + 1) (m / 2 + r)``, ``h = a dt^2``; solved for ``v`` given ``d``. Following it
        costs exactly ``a`` per step (the continuous ``sqrt(2 a d)`` costs more near the fence).
        """
        return np.vectorize(_k.braking_speed)(d, deceleration, jerk, dt)

    @property
    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(fence, anchors, boxes)`` as the compiled kernels take them (:mod:`._kernels`)."""
        return self._packed

    def limit(self, p: np.ndarray, v: np.ndarray, deceleration: float, dt: float,
              jerk: float = 0.0) -> np.ndarray:
        """The velocity ``v`` (3,) at ``p`` (3,) with its speed toward every fence limited to
        the braking speed (module docstring); unchanged where nothing is near."""
        out = np.empty(3)
        _k.fence_limit(np.asarray(p, dtype=float), np.asarray(v, dtype=float), deceleration,
                       dt, jerk, *self._packed, out)
        return out


__all__ = ['Fences', 'planning_clearance']
