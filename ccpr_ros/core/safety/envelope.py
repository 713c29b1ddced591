# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The safety envelope: where the carrier may be, checked every control tick in plain floats."""

from __future__ import annotations

import math

from ccpr_ros.core.rig.config import Rig


class Envelope:
    """Where the carrier may be: the box shrunk by ``safety.envelope_margin``, at least
    ``safety.min_depth`` below the anchors' plane and ``safety.anchor_clearance`` from every
    anchor, and outside every ``safety.keep_out`` box.

    The goal workspace (``workspace.*``) lies strictly inside it (checked by the config), so a
    carrier tracking a plan never reaches it. Plain floats: this runs every control tick.

    :param grow: widen the allowed region by this [m] (negative: narrow it, e.g. for the
        planner's view): the walls, the top and the anchor clearance move out by ``grow`` and
        the keep-out boxes shrink by it.
    """

    def __init__(self, rig: Rig, grow: float = 0.0) -> None:
        s = rig.safety
        m = s.envelope_margin - grow
        self.low = (m, m, -float(rig.box[2]) + m)
        self.high = (float(rig.box[0]) - m, float(rig.box[1]) - m, -(s.min_depth - grow))
        self.anchors = tuple(tuple(float(c) for c in a) for a in rig.anchors)
        self.clearance = s.anchor_clearance - grow
        # widening the allowed region shrinks the keep-out boxes (and narrowing grows them)
        self.boxes = tuple((tuple(float(c) + grow for c in lo), tuple(float(c) - grow for c in hi))
                           for lo, hi in s.keep_out)
        self.names = rig.cables

    def violation(self, p) -> str | None:
        """Which limit the point ``p`` (3 floats) breaks, in words, or ``None``."""
        x, y, z = p
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return f'position ({x}, {y}, {z}) is not finite'
        for value, lo, hi, name in ((x, self.low[0], self.high[0], 'x'),
                                    (y, self.low[1], self.high[1], 'y'),
                                    (z, self.low[2], self.high[2], 'z')):
            if value < lo or value > hi:
                return f'{name} = {value:.4f} m is outside the envelope [{lo:.4f}, {hi:.4f}] m'
        for i, (ax, ay, az) in enumerate(self.anchors):
            d = math.sqrt((x - ax) ** 2 + (y - ay) ** 2 + (z - az) ** 2)
            if d < self.clearance:
                return (f'{d:.4f} m from the anchor of {self.names[i]} (safety.anchor_clearance '
                        f'{self.clearance:.4f} m)')
        for k, (lo, hi) in enumerate(self.boxes):
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
                return f'inside keep-out box {k} {list(lo) + list(hi)}'
        return None

    def path_violation(self, p, q) -> str | None:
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
                return (f'it would pass within safety.anchor_clearance of the anchor of '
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
