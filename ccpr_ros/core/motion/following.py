# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Never ahead of the rig: the goal session's watch over the plant's state.

:class:`RigFollowing` is the goal session's (:mod:`ccpr_ros.core.motion.goal_session`): the plan's
time waits for the plant's newest state (real time), a long gap is a stall (counted) and the
plan resumes, from the carrier if the two came apart; a reference left far behind by a stopped
carrier (:class:`LeftBehindCheck`) restarts at the carrier towards the same goal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccpr_ros.core.motion import TrajectoryError
from ccpr_ros.core.motion.session_outputs import (GoalState, Level, Log, Output,
                                                  rounded as _rounded)

REPLAN_HOLDOFF = 0.2  # [s] between two restarts from the measured position
FRESH = 0.1  # [s] a carrier_position older than this is not used to restart the plan
SPEED_WINDOW = 0.05  # [s] over which the carrier's speed is measured (longer than a rope ring)
STILL = 0.25  # a carrier slower than this fraction of max_speed has been left behind
STATE_LEAD = 5  # periods: how far the plan's time may run ahead of the plant's newest state


class LeftBehindCheck:
    """Whether a carrier that has (nearly) stopped was left behind by the reference.

    A carrier that moves is driven: a controller catching up (after a restart, or a gust)
    closes the gap itself, and a plan restarted at rest under a moving carrier would only be
    overtaken. So the carrier's speed is measured over a window of :data:`SPEED_WINDOW` to
    twice that, and only one slower than :data:`STILL` of ``max_speed`` with the reference more
    than the limit away counts; at most once per :data:`REPLAN_HOLDOFF`.
    """

    def __init__(self) -> None:
        self._last_restart: int | None = None  # [ns]
        self._speed_from: tuple[int, np.ndarray] | None = None  # [ns], [m]

    def holding_off(self, now: int) -> bool:
        """Whether a restart came less than :data:`REPLAN_HOLDOFF` before ``now`` [ns]."""
        return self._last_restart is not None \
            and (now - self._last_restart) * 1e-9 < REPLAN_HOLDOFF

    def forget_speed(self) -> None:
        """Measure the speed afresh (the positions before a gap say nothing of it)."""
        self._speed_from = None

    def check(self, now: int, measured: np.ndarray, reference: np.ndarray, limit: float,
              max_speed: float) -> float | None:
        """The reference's distance from the carrier [m] if the plan must restart from it
        (then counted as a restart at ``now`` [ns]), else None."""
        before = self._speed_from
        age = (now - before[0]) * 1e-9 if before is not None else np.inf
        if age > 2 * SPEED_WINDOW:
            self._speed_from = (now, measured)
        if not SPEED_WINDOW <= age <= 2 * SPEED_WINDOW:
            return None  # no speed over a window long enough yet
        if np.linalg.norm(measured - before[1]) / age > STILL * max_speed:
            return None
        error = float(np.linalg.norm(reference - measured))
        if error <= limit:
            return None
        self._last_restart = now
        return error


class RigFollowing:
    """The plant's state against the plan (module docstring): the last carrier_position's
    time, the stall under way, the left-behind check. ``session``: the session it watches for
    (its planner, goal and settings; the methods hold its lock)."""

    def __init__(self, session: Any) -> None:  # the GoalSession (no import cycle)
        self._session = session
        self.measured_time: int | None = None  # [ns] at the last carrier_position
        self.stalled_since: int | None = None  # [ns] when the stall began
        self.left_behind = LeftBehindCheck()

    def state_late(self, now: int) -> bool:
        """Whether the plant's newest state is more than a few periods old (real time): then
        the plan waits for it, so the reference never runs more than that ahead of the rig;
        older than ``state_timeout`` it is a stall (counted, and the resume checks the gap)."""
        s = self._session
        if self.measured_time is None:
            return False
        age = (now - self.measured_time) * 1e-9
        if age > s.settings.state_timeout:
            self.stall_began(self.measured_time)
        return age > STATE_LEAD * s.rig.control.period

    def stall_began(self, since: int) -> None:
        """A stall began at ``since`` [ns] (counted once, until the plan resumes)."""
        s = self._session
        if self.stalled_since is None:
            self.stalled_since = since
            s.counts.stalls += 1

    def resume(self, now: int) -> list[Output]:
        """The state is back after a stall: go on, from the carrier if they came apart."""
        s = self._session
        stalled = (now - self.stalled_since) * 1e-9
        self.stalled_since = None
        self.left_behind.forget_speed()
        measured = s.carrier()
        if measured is None:
            return []
        gap = float(np.linalg.norm(s.planner.state.position - measured))
        if gap <= max(s.settings.replan_error, s.rig.trajectory.goal_tolerance):
            return [Log('info', f'stalled {stalled:.3f} s: the plan resumes '
                                f'({gap * 1e3:.1f} mm from the carrier)')]
        goal = s.book.goal if s.state is GoalState.ACCEPTED else None
        s.planner.reset(measured)
        out = self.retarget(goal) if goal is not None else []
        if out:
            return out
        return [Log('warning', f'stalled {stalled:.3f} s with the reference {gap:.3f} m from '
                               f'the carrier: the plan restarts from {_rounded(measured)}'
                               + (f' to {_rounded(goal)}' if goal is not None else ', holding'))]

    def retarget(self, goal: np.ndarray) -> list[Output]:
        """Plan the goal again from a restarted reference (hold the lock; the loop thread, so
        under the lock: rare); one the rope check refuses from there ends as 'aborted' (the
        outputs saying so; none if it is planned)."""
        s = self._session
        try:
            s.planner.set_target(goal)
        except TrajectoryError as exc:
            s.book.goal, s.state = None, GoalState.ABORTED
            return [Log('error', f'goal {_rounded(goal)} aborted: {exc}'),
                    s.book.status(Level.ERROR, f'aborted: restarted from the carrier, the goal '
                                               f'cannot be planned from there: {exc}')]
        return []

    def restart_if_left_behind(self, now: int) -> list[Output]:
        """Restart the plan from the measured carrier when the loop has let it fall far behind.

        While a controller is dead the reference would run on to the goal; the restarted
        controller would then chase it, saturated, faster than the trajectory limits allow.
        Restarting the reference where the carrier is, towards the same goal, keeps every
        resumed motion within the limits.
        """
        s = self._session
        limit = s.settings.replan_error
        if limit == 0.0 or self.measured_time is None \
                or (now - self.measured_time) * 1e-9 > FRESH:
            return []
        if self.left_behind.holding_off(now):
            return []
        measured = s.carrier()
        if measured is None:
            return []
        error = self.left_behind.check(now, measured, s.planner.state.position, limit,
                                        s.rig.trajectory.max_speed)
        if error is None:
            return []
        s.counts.replans += 1
        s.planner.reset(measured)
        goal = s.book.goal if s.state in (GoalState.ACCEPTED, GoalState.REACHED) else None
        out: list[Output] = []
        if goal is not None:
            out = self.retarget(goal)
            if not out:
                s.state = GoalState.ACCEPTED  # 'reached' is announced again on arrival
        return out + [Log('warning', f'reference {error:.3f} m from the carrier (replan_error '
                                     f'{limit} m): restarting the plan from {_rounded(measured)}'
                                     + (f' to {_rounded(goal)}' if goal is not None
                                        else ', holding'), throttle=1.0)]
