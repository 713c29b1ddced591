# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Planning off the control loop: a command is planned on a fork of the planner, without the
lock the loop waits on, and the fork is scheduled to take over at the tick it was planned for.

:class:`OffLoopPlanning` is the goal session's (:mod:`ccpr_ros.core.motion.goal_session`): it
numbers the commands as they come (a goal or path still being planned when a cmd_vel or stop
is taken is superseded), learns how long plans take (the lead of the next), and plans a path's
next leg ahead between commands.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

import numpy as np

from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion.session_outputs import SessionCounts

PLAN_TRIES = 3  # plans off the loop before one under the lock (OffLoopPlanning.plan)


class Refused(Exception):
    """A command refused before it is planned (the reason is the message)."""


class Superseded(Exception):
    """A goal or path that a later cmd_vel or stop superseded before it was planned."""


class OffLoopPlanning:
    """Commands planned on forks of the planner, off the loop's lock (module docstring).

    :param lock: the session's lock, which the control loop takes every tick.
    :param period: the control period [s].
    :param realtime: a loop thread ticks (else sim time: no lead, ticks and plans take turns).
    :param perf_counter: the clock that times a plan [s].
    :param counts: the session's counts (plans the loop overtook, legs planned ahead).
    """

    def __init__(self, lock: threading.RLock, period: float, realtime: bool,
                 perf_counter: Callable[[], float], counts: SessionCounts) -> None:
        self.lock, self._period, self._realtime = lock, period, realtime
        self._perf_counter, self._counts = perf_counter, counts
        self._plan_seconds = 0.005  # [s] how long a plan took lately (the lead of the next)
        self._seq = 0  # commands received (goals, paths, cmd_vel, stop), in order
        self._direct_seq = 0  # the last cmd_vel or stop taken (at once, on the executor)
        self._legs_tried = None  # the leg last planned ahead (or tried)

    def received(self) -> int:
        """Number a goal or path as it comes (hold the lock)."""
        self._seq += 1
        return self._seq

    def supersede(self) -> None:
        """A cmd_vel or stop is taken at once (hold the lock): every goal or path received
        before it and still being planned is superseded."""
        self._seq += 1
        self._direct_seq = self._seq

    def plan(self, planner: OnlinePlanner, tick: Callable[[], int | None],
             refusal: Callable[[], str | None], command, commit, seq: int
             ) -> tuple[Any, OnlinePlanner]:
        """Plan ``command(planner, now)`` without holding the lock the control loop waits on.

        Under the lock: a :meth:`~OnlinePlanner.fork` of the planner. Without it: the fork is
        stepped to where the loop will be once the plan is made (``lead`` ticks, from the
        planning times seen so far; none under sim time, where ticks and goals take turns on
        the executor) and takes the command there (the rope check and its time-scaling are most
        of it). Under the lock again: the fork is scheduled to take over at that tick
        (:meth:`~OnlinePlanner.schedule`, exact: the same steps from the same state) and
        ``commit(result)`` records the goal. If the loop got there first, or the planner was
        reset meanwhile (an abort, a restart from the carrier), it is done again with a longer
        lead; the last try plans under the lock. ``now`` is the fork's tick in ROS time.
        ``tick()``: the session's last tick [ns]; ``refusal()``: why commands are not taken now
        (the plant does not follow), or None.

        :raises Refused: the plant does not follow commands (nothing changed).
        :raises Superseded: a later cmd_vel or stop was taken (nothing changed).
        :raises TrajectoryError: the command refused (nothing changed).
        """
        period = self._period
        lead = int(np.ceil(2.0 * self._plan_seconds / period)) + 2 if self._realtime else 0
        for attempt in range(PLAN_TRIES):
            last = attempt == PLAN_TRIES - 1
            if last:
                self.lock.acquire()
            try:
                with self.lock:
                    if self._direct_seq > seq:
                        raise Superseded()
                    reason = refusal()
                    if reason is not None:
                        raise Refused(reason)
                    plan = planner.fork()
                    at_tick = tick()
                    ahead = plan.clock - planner.clock  # a fork of a scheduled one
                t0 = self._perf_counter()
                steps = 0 if last else lead
                for _ in range(steps):
                    plan.update()
                at = plan.clock
                now = None if at_tick is None else at_tick * 1e-9 + ahead + steps * period
                result = command(plan, now)
                took = self._perf_counter() - t0
                self._plan_seconds = max(0.9 * self._plan_seconds + 0.1 * took, took)
                with self.lock:
                    if self._direct_seq > seq:
                        raise Superseded()
                    if planner.schedule(plan, at):
                        commit(result)
                        return result, plan
                    self._counts.late_plans += 1
            finally:
                if last:
                    self.lock.release()
            lead = 2 * lead + int(np.ceil(took / period))
        raise TrajectoryError('the planner was reset while the goal was planned (an abort or a '
                              'restart from the carrier): send it again')

    def leg_ahead(self, planner: OnlinePlanner | None) -> None:
        """Plan a path's next leg ahead, off the loop (the planning thread, between commands).

        If a path is flown and no fork is scheduled, a fork steps on to where the reference
        enters the next waypoint's blend radius and plans the leg there
        (:meth:`~OnlinePlanner.plan_next_leg`); it is scheduled to take over at that step. If
        the loop gets there first (a leg shorter than its planning) it plans the leg itself, as
        under sim time, where no planning thread runs.
        """
        with self.lock:
            if planner is None or planner.path is None or planner.scheduled:
                return
            plan = planner.fork()
            key = (planner.generation, id(plan._segment), plan.path.index)
            if key == self._legs_tried:
                return  # this leg is done with (the last one, or the loop planned it)
        self._legs_tried = key
        at = plan.plan_next_leg()
        if at is None:
            return
        with self.lock:
            if planner.schedule(plan, at):
                self._counts.legs_ahead += 1
