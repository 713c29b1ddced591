# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Where the carrier may be: one region type for the goal workspace and the safety envelope.

A region is an axis-aligned box, less a ball of radius ``clearance`` around every anchor and
less the keep-out boxes. Two are built from the configuration:

* the **goal workspace** (:meth:`Region.goal_workspace`): the box shrunk by
  ``workspace.margin`` (also below the anchor plane), ``workspace.anchor_clearance`` from every
  anchor, the ``safety.keep_out`` boxes grown by ``workspace.margin - safety.envelope_margin``.
  Goals, presets and start positions must lie in it;
* the **safety envelope** (:meth:`Region.envelope`): the box shrunk by
  ``safety.envelope_margin``, at least ``safety.min_depth`` below the anchor plane,
  ``safety.anchor_clearance`` from every anchor, outside the ``safety.keep_out`` boxes. The
  supervisor trips when the carrier leaves it.

The configuration checks that the goal workspace lies inside the envelope, so a carrier
tracking a plan never reaches the envelope's walls. :meth:`Region.violation` and
:meth:`Region.path_violation` run every control tick in the supervisor: plain floats, no numpy.
This module depends on nothing else of the project, so the configuration can check presets with
it.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

Point = Sequence[float]


class Region:
    """A box less anchor balls and keep-out boxes, with the words that name its limits.

    :param low: the box's lower corner (x, y, z) [m].
    :param high: the box's upper corner [m].
    :param anchors: the anchor points, one per rope [m].
    :param clearance: least distance to any anchor [m].
    :param boxes: keep-out boxes, each ``((x, y, z)_low, (x, y, z)_high)`` [m].
    :param names: the rope names, for the anchor message.
    :param label: what the region is called in a message (``'envelope'``).
    :param clearance_key: the configuration key of ``clearance``, for the anchor message.
    """

    def __init__(self, low: Point, high: Point, anchors: Sequence[Point], clearance: float,
                 boxes: Sequence[tuple[Point, Point]], names: Sequence[str], label: str,
                 clearance_key: str) -> None:
        self.low = tuple(float(c) for c in low)
        self.high = tuple(float(c) for c in high)
        self.anchors = tuple(tuple(float(c) for c in a) for a in anchors)
        self.clearance = float(clearance)
        self.boxes = tuple((tuple(float(c) for c in lo), tuple(float(c) for c in hi))
                           for lo, hi in boxes)
        self.names = tuple(names)
        self.label = label
        self.clearance_key = clearance_key

    @classmethod
    def envelope(cls, rig: Any, grow: float = 0.0) -> 'Region':
        """The safety envelope of ``rig`` (module docstring).

        :param grow: widen the allowed region by this [m] (negative: narrow it, e.g. for the
            planner's view): the walls, the top and the anchor clearance move out by ``grow``
            and the keep-out boxes shrink by it.
        """
        s = rig.safety
        m = s.envelope_margin - grow
        box = [float(c) for c in rig.box]
        # widening the allowed region shrinks the keep-out boxes (and narrowing grows them)
        boxes = [([c + grow for c in lo], [c - grow for c in hi]) for lo, hi in s.keep_out]
        return cls((m, m, -box[2] + m), (box[0] - m, box[1] - m, -(s.min_depth - grow)),
                   rig.anchors, s.anchor_clearance - grow, boxes, rig.cables, 'envelope',
                   'safety.anchor_clearance')

    @classmethod
    def goal_workspace(cls, rig: Any) -> 'Region':
        """The goal workspace of ``rig`` (module docstring)."""
        m = rig.workspace_margin
        box = [float(c) for c in rig.box]
        grow = rig.workspace_margin - rig.safety.envelope_margin
        boxes = [([c - grow for c in lo], [c + grow for c in hi]) for lo, hi in
                 np.array(rig.safety.keep_out, dtype=float).reshape(-1, 2, 3).tolist()]
        return cls((m, m, -box[2] + m), (box[0] - m, box[1] - m, -m), rig.anchors,
                   rig.anchor_clearance, boxes, rig.cables, 'goal workspace',
                   'workspace.anchor_clearance')

    def violation(self, p: Point) -> str | None:
        """Which limit the point ``p`` (3 floats) breaks, in words, or ``None``."""
        x, y, z = p
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return f'position ({x}, {y}, {z}) is not finite'
        for value, lo, hi, name in ((x, self.low[0], self.high[0], 'x'),
                                    (y, self.low[1], self.high[1], 'y'),
                                    (z, self.low[2], self.high[2], 'z')):
            if value < lo or value > hi:
                return (f'{name} = {value:.4f} m is outside the {self.label} '
                        f'[{lo:.4f}, {hi:.4f}] m')
        for i, (ax, ay, az) in enumerate(self.anchors):
            d = math.sqrt((x - ax) ** 2 + (y - ay) ** 2 + (z - az) ** 2)
            if d < self.clearance:
                return (f'{d:.4f} m from the anchor of {self.names[i]} ({self.clearance_key} '
                        f'{self.clearance:.4f} m)')
        for k, (lo, hi) in enumerate(self.boxes):
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
                return f'inside keep-out box {k} {list(lo) + list(hi)}'
        return None

    def path_violation(self, p: Point, q: Point) -> str | None:
        """Which limit the straight path from ``p`` to ``q`` breaks, or ``None``.

        The box is convex, so its end points decide; a keep-out box is hit if the segment
        crosses it (slab test); an anchor's clearance ball if the segment's nearest point is
        inside it.
        """
        reason = self.violation(q)
        if reason is not None:
            return reason
        d = (q[0] - p[0], q[1] - p[1], q[2] - p[2])
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        if dd == 0.0:
            return None
        for i, a in enumerate(self.anchors):
            s = ((a[0] - p[0]) * d[0] + (a[1] - p[1]) * d[1] + (a[2] - p[2]) * d[2]) / dd
            s = min(max(s, 0.0), 1.0)
            c = [p[j] + s * d[j] - a[j] for j in range(3)]
            if math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) < self.clearance:
                return (f'it would pass within {self.clearance_key} of the anchor of '
                        f'{self.names[i]}')
        for k, (lo, hi) in enumerate(self.boxes):
            enter, leave = 0.0, 1.0
            for j in range(3):
                if d[j] == 0.0:
                    if not lo[j] <= p[j] <= hi[j]:
                        break
                    continue
                a, b = (lo[j] - p[j]) / d[j], (hi[j] - p[j]) / d[j]
                enter, leave = max(enter, min(a, b)), min(leave, max(a, b))
                if enter > leave:
                    break
            else:
                return f'it would cross keep-out box {k} {list(lo) + list(hi)}'
        return None

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Vectorised membership of points of shape ``(..., 3)``: bool of shape ``(...)``."""
        p = np.asarray(points, dtype=float)
        inside = np.all((p >= self.low) & (p <= self.high) & np.isfinite(p), axis=-1)
        for anchor in self.anchors:
            inside &= np.linalg.norm(p - anchor, axis=-1) >= self.clearance
        for lo, hi in self.boxes:
            inside &= ~np.all((p >= lo) & (p <= hi), axis=-1)
        return inside
