# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The goal session's bookkeeping: the state ``goal_status`` reports, the goal it names,
arrival ('reached' / 'failed'), refusals and the counts of the goals diagnostics.

:class:`GoalBook` is the goal session's (:mod:`ccpr_ros.core.motion.goal_session`); it decides
nothing about motion, it records what the session decided and words it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccpr_ros.core.motion.session_outputs import (GoalCommand, GoalState, Level, Log, NUMBER,
                                                  Output, rounded, SessionCounts, Status)


class GoalBook:
    """What the session reports: its state, the goal under way and the statuses naming it."""

    def __init__(self) -> None:
        self.state = GoalState.WAITING
        self.counts = SessionCounts()
        self.last_rejection = ''
        self.last_goal_rejected = False
        self.goal: np.ndarray | None = None  # the goal under way [m]
        self.goal_command: GoalCommand | None = None  # what the statuses name
        self.plan_end: int | None = None  # [ns] when the current plan came to rest
        self.path_error: str | None = None  # the last path_error reported

    def status(self, level: Level, message: str, state: GoalState | None = None,
               duration: float = 0.0) -> Status:
        """A status in the current state (or ``state``) naming the goal under way."""
        return Status(level, message, state or self.state, self.goal_command, duration)

    def accept(self, state: GoalState) -> None:
        """A goal or path was planned and takes over."""
        self.plan_end = None
        self.counts.accepted += 1
        self.last_goal_rejected = False
        self.state = state

    def reject(self, command: GoalCommand, reason: str) -> list[Output]:
        """A goal refused (the motion kept)."""
        self.counts.rejected += 1
        self.last_rejection = reason
        self.last_goal_rejected = True
        # at most a line a second per kind of reason (the numbers left out), however many come
        return [Log('error', f'goal rejected, keeping the current motion: {reason}',
                    cause=NUMBER.sub('#', reason)),
                Status(Level.ERROR, f'rejected: {reason}', GoalState.REJECTED, command)]

    def refuse_path(self, reason: str) -> list[Output]:
        """A carrier_path refused (the motion kept)."""
        self.counts.rejected += 1
        self.last_rejection = f'carrier_path: {reason}'
        self.last_goal_rejected = True
        return [Log('error', f'carrier_path refused, keeping the current motion: {reason}',
                    cause='carrier_path ' + NUMBER.sub('#', reason)),
                self.status(Level.ERROR, f'rejected carrier_path: {reason}',
                            state=GoalState.REJECTED)]

    def refuse_cmd_vel(self, reason: str) -> list[Output]:
        """A cmd_vel refused (nothing changed)."""
        self.counts.rejected += 1
        self.last_rejection = f'cmd_vel: {reason}'
        return [Log('error', f'cmd_vel refused, nothing changed: {reason}',
                    cause='cmd_vel ' + NUMBER.sub('#', reason))]

    def arrival(self, now: int, measured: np.ndarray | None, fresh: bool, tolerance: float,
                timeout: float) -> list[Output]:
        """The plan has ended at ``now`` [ns]: 'reached' once the ``measured`` carrier (None:
        unknown; ``fresh``: measured lately) is within ``tolerance`` [m] of the goal; 'failed'
        if it is not there ``timeout`` [s] after the plan ended."""
        goal = self.goal
        if self.plan_end is None:
            self.plan_end = now
        distance = float(np.linalg.norm(measured - goal)) if measured is not None else 0.0
        if measured is None or not fresh or distance <= tolerance:
            self.state = GoalState.REACHED
            return [Log('info', f'goal {rounded(goal)} reached'),
                    self.status(Level.OK, f'reached {rounded(goal)}')]
        if (now - self.plan_end) * 1e-9 > timeout:
            self.state = GoalState.FAILED
            text = (f'failed: the plan ended {timeout:g} s ago but the carrier is '
                    f'{distance * 1e3:.1f} mm from the goal (trajectory.goal_tolerance '
                    f'{tolerance * 1e3:g} mm)')
            return [Log('error', f'goal {rounded(goal)} {text}'),
                    self.status(Level.ERROR, text)]
        return []

    def report(self, plant_state: str | None) -> tuple[Level, str, dict[str, Any]]:
        """The goals' level (WARN after a rejected goal or path), message and counts."""
        level = Level.WARN if self.last_goal_rejected else Level.OK
        counts = self.counts
        message = (f'last rejection: {self.last_rejection}' if counts.rejected
                   else 'no rejections')
        return level, message, {
            'accepted': counts.accepted, 'rejected': counts.rejected,
            'restarts from the carrier': counts.replans, 'stalls': counts.stalls,
            'plans overtaken by the loop': counts.late_plans,
            'path legs planned ahead': counts.legs_ahead,
            'commands late (sim time)': counts.late_commands,
            'stale goals dropped': counts.stale_goals,
            'plant': plant_state or 'unknown'}
