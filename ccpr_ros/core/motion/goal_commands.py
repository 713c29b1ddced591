# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The goal session's planned commands: goals (a stamped stream is tracked) and paths.

:class:`PlannedCommands` is the goal session's (:mod:`ccpr_ros.core.motion.goal_session`): a
goal or path is checked where it comes (the executor), then planned in a
:class:`~ccpr_ros.core.motion.session_outputs.PlanJob` off the control loop
(:class:`~ccpr_ros.core.motion.planning_job.OffLoopPlanning`). Which stamped goals of a stream
are planned is decided by their stamps (:class:`~ccpr_ros.core.motion.goal_stream.StreamIntake`).
A path's waypoints are checked as goals in its plan job, never on the loop or the executor.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ccpr_ros.core.motion import OnlinePlanner, TrajectoryError
from ccpr_ros.core.motion.goal_check import goal_rejection
from ccpr_ros.core.motion.goal_stream import STALE_GOAL, StreamIntake
from ccpr_ros.core.motion.planning_job import Refused, Superseded
from ccpr_ros.core.motion.session_outputs import (GoalCommand, GoalState, Level, Log, Output,
                                                  PlanJob, PlannedPath, rounded as _rounded)

CHECK_CHUNK = 20  # path waypoints checked between two yields of the GIL (real time)


class PlannedCommands:
    """Goals and paths, from their arrival to their plan (module docstring). ``session``: the
    session they command (its planner, lock, state and settings)."""

    def __init__(self, session: Any) -> None:  # the GoalSession (no import cycle)
        self._session = session
        self.stream = StreamIntake()  # which stamped goals of a stream are planned

    def goal(self, command: GoalCommand) -> list[Output]:
        """A goal: refused (the motion kept), kept until the carrier is located or the plant
        follows, or a :class:`PlanJob`."""
        s = self._session
        p = command.position
        reason = goal_rejection(p, command.frame_id, s.rig)
        if reason is not None:
            return s.book.reject(command, reason)
        with s.lock:
            if s.planner is None or s.plant_state == 'waiting':
                s.pending = command
                what = 'the carrier position is known' if s.planner is None else \
                    f'the plant follows commands ({s.plant_message})'
                return [Log('info', f'goal {p.tolist()} waits until {what}')]
            seq = s.planning.received()
        return [PlanJob(lambda: self.plan_goal(command, seq))]

    def plan_goal(self, command: GoalCommand, seq: int) -> list[Output]:
        """The plan job of a goal: a stale sample of a stream dropped, else planned off the
        loop (tracked if the stream moves)."""
        s = self._session
        # Stamped goals are a stream (OnlinePlanner.track): a subject that moves is tracked on
        # its predicted moving state; a single goal, a far jump, a repeated or unstamped (0)
        # stamp, or a subject that stands is an ordinary move. ``now``: the time of the
        # reference state the plan starts from, in the goals' clock (ROS time).
        p = command.position
        if not self.stream.take(command.stamp, s.last_tick):
            s.counts.stale_goals = self.stream.dropped
            return [Log('warning', f'goals of a stream stamped more than {STALE_GOAL:g} s '
                                   f'before the tick they came at are dropped (a backlog): '
                                   f'{s.counts.stale_goals} so far', throttle=1.0)]
        stamp = command.stamp * 1e-9
        superseded = ''

        def plan(planner: OnlinePlanner, now: float | None) -> float:
            nonlocal superseded
            superseded = (' (path superseded)' if planner.path is not None else
                          ' (teleop superseded)' if s.state is GoalState.TELEOP else '')
            return planner.track(p, stamp, now=stamp if now is None else now)

        def commit(duration: float) -> None:
            s.book.goal, s.book.goal_command = p, command
            s.book.accept(GoalState.ACCEPTED)

        try:
            duration, planned = s.plan_off_loop(plan, commit, seq)
        except Superseded:
            return [Log('info', f'goal {_rounded(p)} superseded by a later command before it '
                                f'was planned')]
        except Refused as exc:
            return s.book.reject(command, str(exc))
        except TrajectoryError as exc:
            return s.book.reject(command, f'no trajectory to {p.tolist()}: {exc}')
        subject = planned.subject
        out: list[Output] = []
        if subject is not None and subject.moving:  # up to 20 a second: no log line for each
            speed = np.round(subject.velocity, 3).tolist()
            out.append(s.book.status(Level.OK, f'tracking a subject at {_rounded(p)} moving at '
                                               f'{speed} m/s', duration=duration))
        else:
            slowed = (f' (slowed to {planned.scale:.2f} of the limits: the ropes and motors '
                      f'hold it)' if planned.scale < 1.0 else '')
            out += [Log('info', f'goal {_rounded(p)} accepted: {duration:.3f} s{slowed}'),
                    s.book.status(Level.OK, f'moving to {_rounded(p)}{superseded}{slowed}',
                                  duration=duration)]
        return out + [PlannedPath(s.planned_path(planned))]

    def path(self, points: np.ndarray, frames: list[str], frame: str, stamp: int
             ) -> list[Output]:
        """A path (``points`` (N, 3) [m], each pose's frame, '' for the path's ``frame``): one
        with no waypoints or more than ``trajectory.max_path_waypoints`` is refused at once;
        else a :class:`PlanJob` that checks every waypoint as a goal (off the loop: the
        planning thread in real time) and refuses the path naming the first bad one, nothing
        changed, or plans it."""
        s = self._session
        reason = None
        limit = s.rig.trajectory.max_path_waypoints
        if not len(points):
            reason = 'it has no waypoints'
        elif len(points) > limit:
            reason = (f'it has {len(points)} waypoints, more than trajectory.max_path_waypoints '
                      f'({limit})')
        elif s.planner is None:  # nothing to plan: a bad waypoint is named first, as ever
            reason = self.waypoint_rejection(points, frames, frame) \
                or 'the carrier position is unknown'
        if reason is not None:
            return s.book.refuse_path(reason)
        with s.lock:
            seq = s.planning.received()
        return [PlanJob(lambda: self.plan_path(points, frames, frame, stamp, seq))]

    def waypoint_rejection(self, points: np.ndarray, frames: list[str], frame: str
                           ) -> str | None:
        """Why the first bad waypoint would be refused as a goal, or None. In real time the
        GIL is given up every :data:`CHECK_CHUNK` waypoints, so the loop thread ticks on."""
        s = self._session
        for k, (pose_frame, p) in enumerate(zip(frames, points)):
            if s.realtime and k % CHECK_CHUNK == CHECK_CHUNK - 1:
                time.sleep(0)
            pose_frame = pose_frame or frame
            why = goal_rejection(p, pose_frame if pose_frame == frame else
                                 f'{pose_frame} (the path is in {frame})', s.rig)
            if why is not None:
                return f'waypoint {k} {_rounded(p)}: {why}'
        return None

    def plan_path(self, points: np.ndarray, frames: list[str], frame: str, stamp: int,
                  seq: int) -> list[Output]:
        """The plan job of a path: its waypoints checked, then planned off the loop."""
        s = self._session
        reason = self.waypoint_rejection(points, frames, frame)
        if reason is not None:
            return s.book.refuse_path(reason)
        was, settings = s.state, s.settings
        once = settings.path_mode == 'once'

        def commit(_: float) -> None:
            s.book.goal = points[-1] if once else None
            s.book.goal_command = GoalCommand(points[-1], frame, stamp)
            s.book.accept(GoalState.ACCEPTED if once else GoalState.PATH)

        try:
            duration, _ = s.plan_off_loop(
                lambda planner, now: planner.follow_path(points, settings.path_mode,
                                                         settings.path_blend), commit, seq)
        except Superseded:
            return [Log('info', 'carrier_path superseded by a later command before it was '
                                'planned')]
        except (Refused, TrajectoryError) as exc:
            return s.book.refuse_path(str(exc))
        what = {GoalState.TELEOP: ' (teleop superseded)', GoalState.PATH: ' (path superseded)',
                GoalState.ACCEPTED: ' (goal superseded)'}.get(was, '')
        text = (f'following a path of {len(points)} waypoints ({settings.path_mode}, '
                f'blend {settings.path_blend:g} m){what}')
        return [Log('info', text), s.book.status(Level.OK, text, duration=duration)]
