# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What is flown, as data: the commands a user sends, and their effect on the planner.

A :class:`Command` is one message of ``carrier_goal`` (a goal, or one sample of a moving
subject: it carries its stamp), ``carrier_path`` (waypoints, with the mode), ``cmd_vel`` (a
velocity) or a stop, at a time ``t`` [s]. :func:`apply` is the one place that says what each
does to an :class:`~.online.OnlinePlanner` (the trajectory generator calls it for each message;
``ccpr_replay`` publishes recorded ones so that it does), and :func:`fly` ticks a planner
through a list of them headless: the same commands give the same reference, which is what makes
a recording replayable.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable

import numpy as np

from ccpr_ros.core.motion._common import TrajectoryError

GOAL, PATH, VELOCITY, STOP = 'goal', 'path', 'velocity', 'stop'
KINDS = (GOAL, PATH, VELOCITY, STOP)


@dataclasses.dataclass(frozen=True)
class Command:
    """One command at time ``t`` [s] (the planner's clock).

    :ivar data: goal (3,) [m], path (N, 3) [m], velocity (3,) [m/s]; None for a stop.
    :ivar stamp: the message's stamp [s] (a goal's, for the subject filter).
    :ivar mode: a path's mode (``once``, ``loop``, ``ping-pong``).
    """

    t: float
    kind: str
    data: Any = None
    stamp: float = 0.0
    mode: str = 'once'


def apply(planner: Any, command: Command, now: float | None = None) -> float:
    """Give ``command`` to ``planner`` (a goal is a subject sample: ``track``).

    :returns: the duration of the plan it made [s] (0 for a velocity).
    :raises TrajectoryError: for an unknown kind, or what the planner refuses.
    """
    now = planner.clock if now is None else now
    if command.kind == GOAL:
        return planner.track(command.data, command.stamp, now=now)
    if command.kind == PATH:
        return planner.follow_path(command.data, command.mode)
    if command.kind == VELOCITY:
        planner.set_velocity(command.data, now)
        return 0.0
    if command.kind == STOP:
        return planner.stop()
    raise TrajectoryError(f'command kind must be one of {list(KINDS)}, got {command.kind!r}')


def effect_time(stamp: int, arrival: int, delay: int, lead: int) -> int:
    """When a command takes effect under sim time [ns]: its ``stamp`` plus ``delay``, or its
    ``arrival`` plus ``delay`` if it is unstamped (0) or stamped more than ``lead`` ahead of
    the arrival, so the same stamped commands act at the same ticks whatever their delivery."""
    return (stamp if 0 < stamp <= arrival + lead else arrival) + delay


def fly(planner: Any, commands: Iterable[Command], seconds: float
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tick ``planner`` for ``seconds``, applying each command at the first tick at or after
    its time (refused ones are skipped, as the node would); returns p, v, a per tick."""
    pending = sorted(commands, key=lambda c: c.t)
    out = []
    k = 0
    for _ in range(int(round(seconds / planner.dt))):
        while k < len(pending) and pending[k].t <= planner.clock + 1e-12:
            try:
                apply(planner, pending[k])
            except TrajectoryError:
                pass
            k += 1
        state = planner.update()
        out.append((state.position, state.velocity, state.acceleration))
    return tuple(np.array([o[i] for o in out]) for i in range(3))


__all__ = ['apply', 'Command', 'effect_time', 'fly', 'GOAL', 'KINDS', 'PATH', 'STOP', 'VELOCITY']
