# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Paths: waypoints flown through without stopping at each (``carrier_path``).

The profile is **blended**, not globally time-optimal: the planner flies at the next waypoint
(a time-optimal plan from its current moving state, :mod:`.online`), and once the reference is
within the blend radius of it, re-targets the one after, from the state it then has. Position,
velocity and acceleration limits hold throughout (every plan holds them, and every re-plan
starts from the current reference state), corners are cut by at most the blend radius, and the
carrier arrives at rest only at the last waypoint (``once``). ``loop`` goes on from the last
waypoint to the first, ``ping-pong`` turns back along the waypoints; both run until another
command. The blend radius is ``blend`` but at most half of the shorter of the two legs at a
waypoint, so no waypoint is skipped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccpr_ros.core.motion._common import _number, TrajectoryError

MODES = ('once', 'loop', 'ping-pong')
BLEND = 0.05  # [m] default blend radius


class PathFollower:
    """Which waypoint is next, and when to re-target (module docstring).

    :param waypoints: (N, 3) [m], N >= 1; two equal neighbours are one waypoint.
    :raises TrajectoryError: for a bad shape, a non-finite point, an unknown mode.
    """

    def __init__(self, waypoints: Any, mode: str = 'once', blend: float = BLEND) -> None:
        try:
            points = np.array(waypoints, dtype=float).reshape(-1, 3)
        except (TypeError, ValueError) as exc:
            raise TrajectoryError(f'a path must be a list of [x, y, z] points in m, got '
                                  f'{waypoints!r}') from exc
        if len(points) == 0 or not np.all(np.isfinite(points)):
            raise TrajectoryError(f'a path needs at least one finite waypoint, got '
                                  f'{points.tolist()}')
        if mode not in MODES:
            raise TrajectoryError(f'path mode must be one of {list(MODES)}, got {mode!r}')
        keep = np.ones(len(points), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9
        self.points = points[keep]
        self.mode = mode
        self.blend = _number('blend', blend, positive=False)
        self.index = 0
        self._step = 1
        self.laps = 0

    @property
    def target(self) -> np.ndarray:
        """The waypoint flown at now (3,)."""
        return self.points[self.index].copy()

    @property
    def last(self) -> bool:
        """Whether the waypoint flown at is the final one (``once`` only)."""
        return self.mode == 'once' and self.index == len(self.points) - 1

    def _next_index(self) -> int:
        n = len(self.points)
        if self.mode == 'loop':
            return (self.index + 1) % n
        if self.mode == 'ping-pong' and not 0 <= self.index + self._step < n:
            self._step = -self._step
        return self.index + self._step

    def radius(self) -> float:
        """Blend radius at the current waypoint [m]."""
        if self.last or len(self.points) < 2:
            return 0.0
        here = self.points[self.index]
        before = self.points[self.index - self._step] if self.mode != 'loop' or self.index \
            else self.points[-1]
        after = self.points[self._peek()]
        legs = [np.linalg.norm(here - before), np.linalg.norm(after - here)]
        return min(self.blend, 0.5 * min(x for x in legs if x > 0.0))

    def _peek(self) -> int:
        step = self._step
        index = self._next_index()
        self._step = step
        return index

    def advance(self, position: np.ndarray) -> np.ndarray | None:
        """The next waypoint if the reference at ``position`` is within the blend radius of
        the current one (and it is not the last), else None."""
        if self.last or np.linalg.norm(position - self.points[self.index]) > self.radius():
            return None
        nxt = self._next_index()
        if nxt <= self.index and self.mode == 'loop':
            self.laps += 1
        self.index = nxt
        return self.target


__all__ = ['BLEND', 'MODES', 'PathFollower']
