# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What the goal session takes and answers (:mod:`ccpr_ros.core.motion.goal_session`): plain
values, no ROS. The session's state (:class:`GoalState`, the wire strings of ``goal_status``),
the commands, the outputs the node publishes in order (:data:`Output`) and the counts the goals
diagnostics report."""

from __future__ import annotations

import dataclasses
import enum
import re
from typing import Any, Callable, Protocol, Union

import numpy as np

NUMBER = re.compile(r'[-+]?\d[\d.e+-]*')  # left out of a throttled log line's cause


class GoalState(enum.Enum):
    """The session's state: ``values['state']`` of ``~/goal_status`` (the value is the wire
    string). ``rejected`` is only ever reported (a refused command keeps the state it found)."""

    WAITING = 'waiting'  # the carrier position is not known yet
    HOLDING = 'holding'  # located, no command yet
    ACCEPTED = 'accepted'  # a goal (or a path flown once) is under way
    REACHED = 'reached'
    FAILED = 'failed'
    REJECTED = 'rejected'
    ABORTED = 'aborted'  # the plant stopped following, or a restart could not plan the goal
    STOPPING = 'stopping'
    STOPPED = 'stopped'
    TELEOP = 'teleop'  # cmd_vel drives the carrier
    PATH = 'path'  # a path flown in a loop or ping-pong


class Level(enum.Enum):
    """A status's severity (the node maps it to DiagnosticStatus levels)."""

    OK = 0
    WARN = 1
    ERROR = 2


class SessionSettings(Protocol):
    """The node settings the session reads (``ros.node_settings.TrajectoryNodeSettings``)."""

    path_step: float
    replan_error: float
    state_timeout: float
    arrival_timeout: float
    cmd_vel_timeout: float
    path_mode: str
    path_blend: float
    rope_check: bool
    command_delay: float


@dataclasses.dataclass(frozen=True)
class GoalCommand:
    """A goal (a ``carrier_goal`` message): its position [m], frame and stamp [ns]."""

    position: np.ndarray
    frame_id: str
    stamp: int


@dataclasses.dataclass(frozen=True)
class Status:
    """A ``~/goal_status`` to publish: ``goal`` is the command it names (None: none yet)."""

    level: Level
    message: str
    state: GoalState
    goal: GoalCommand | None = None
    duration: float = 0.0

    def values(self) -> dict[str, Any]:
        """The status's key/values: ``state``, ``duration``, and the goal's ``x``, ``y``,
        ``z``, ``frame_id`` and ``stamp`` (``sec.nanosec``)."""
        values: dict[str, Any] = {'state': self.state.value, 'duration': self.duration}
        if self.goal is not None:
            x, y, z = (float(c) for c in self.goal.position)
            sec, nanosec = divmod(int(self.goal.stamp), 1_000_000_000)
            values.update({'x': x, 'y': y, 'z': z, 'frame_id': self.goal.frame_id,
                           'stamp': f'{sec}.{nanosec:09d}'})
        return values


@dataclasses.dataclass(frozen=True)
class Log:
    """A log line. ``cause``: throttled to a line a second per cause (counting the rest);
    ``throttle``: a warning, at most one such line per that many seconds."""

    level: str  # 'info' | 'warning' | 'error'
    text: str
    cause: str | None = None
    throttle: float | None = None


@dataclasses.dataclass(frozen=True)
class Reference:
    """The reference to publish at the tick ``stamp`` [ns]."""

    stamp: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclasses.dataclass(frozen=True)
class PlannedPath:
    """Positions along the rest of the plan, every ``path_step`` [m]."""

    positions: np.ndarray


@dataclasses.dataclass(frozen=True)
class CarrierLocated:
    """The carrier was located: what only finds the start (joint_states) is not needed."""

    position: np.ndarray
    source: str


@dataclasses.dataclass(frozen=True)
class PlanJob:
    """A command to plan: ``run()`` off the control loop in real time (a planning thread), at
    once under sim time; it returns the outputs of the plan."""

    run: Callable[[], list]


Output = Union[Status, Log, Reference, PlannedPath, CarrierLocated, PlanJob]


@dataclasses.dataclass
class SessionCounts:
    """What the goals diagnostics count."""

    accepted: int = 0
    rejected: int = 0
    replans: int = 0  # restarts from the carrier
    stalls: int = 0
    late_plans: int = 0  # plans the loop overtook (made again with a longer lead)
    legs_ahead: int = 0  # path legs planned ahead by the planning thread
    late_commands: int = 0  # sim time: commands that came after the tick they name
    cmd_vels: int = 0  # cmd_vel messages received
    stale_goals: int = 0  # goals of a stream dropped as stale (goal_stream.py)


def rounded(p: np.ndarray) -> list:
    """``p`` rounded to 0.1 mm, as the log lines and statuses print it."""
    return np.round(p, 4).tolist()
