# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Carrier reference trajectories: the paper's straight-line trapezoid and online re-planning.

The paper (section III) moves the carrier on a straight line from p_start = [1.8, 0.3, -0.3] m
to p_end = [1.2, 0.9, -0.9] m with a trapezoidal speed profile of at most 0.417 m/s; it gives
neither the acceleration nor the total time (doc/model.md, "Assumptions"). Here 0.417 m/s is
read as the *path* speed, and the acceleration comes from ``trajectory.max_acceleration``; with
the shipped 1.668 m/s^2 the move accelerates for 0.25 s and lasts 1.0392/0.417 + 0.25 = 2.742 s.

:class:`TrapezoidalMove` is that move in closed form. :class:`OnlinePlanner` follows a stream of
goals (a moving object): every goal is planned from the current reference state, so position
and velocity stay continuous. From rest it uses the paper's straight trapezoid exactly; from a
moving state it asks ``ruckig`` for a time-optimal trajectory.

How path limits become ruckig's per-axis limits: ruckig bounds each axis separately (a box),
while the rig's limits bound the Euclidean norms |v| <= v_max, |a| <= a_max, |j| <= j_max. A box
with half-widths ``v_max * w_i`` and ``sum(w_i^2) = 1`` lies inside the ball, so a trajectory
inside the box keeps |v| <= v_max (the same for a and j). Norms do not depend on the frame, so
the plan is made in a frame turned to the motion: axis 1 points at the goal, axis 2 along the
part of the current velocity across that line (axis 3 along the rest of the current
acceleration when jerk is limited). Each axis first gets the share it needs to contain its
current state, so ruckig starts inside its limits and needs no braking phase; the rest of the
budget is split between the along-track and the cross-track axes, a few splits are planned and
the fastest is kept. When the velocity already points at the goal the cross-track axes have
nothing to do, axis 1 gets the whole budget and the plan is the exact straight trapezoid, with
limits reached. Otherwise the plan curves onto the goal within the limits, a little slower than
a true norm-limited optimum (the box is a subset of the ball).

At high speed the current velocity takes most of the budget and leaves the along-track axis
little room for a goal to the side. The planner then also tries slowing down along the velocity
first (to half, a quarter or zero of v_max: with unlimited jerk a straight brake at a_max, with
a jerk limit a jerk-limited speed change by ruckig) and planning the turn from there, and keeps
the fastest candidate. Slowing down only lowers the speed, so every candidate holds the limits.
With unlimited jerk, stopping and going straight is always a candidate, so a re-plan is never
slower than that. This is also how a speed limit lowered below the current speed is met.

With a jerk limit (``max_jerk > 0``; the paper's setting is 0) the boxes are sized for the
velocity that the current acceleration still adds before jerk removes it (``a^2 / 2j``). If no
candidate box can contain the state, the goal waits (:attr:`OnlinePlanner.waiting`): the
current plan, which holds the limits, goes on and the goal is tried again every few steps, at
the latest from rest (how rarely a goal waits: doc/motion.md, "Where the planner's constants
come from").

Modules: :mod:`.trapezoid` (the closed-form straight move), :mod:`.segments` (the pieces a plan
is made of), :mod:`.ruckig_planner` (plans from a moving state), :mod:`.online` (the re-planner
the trajectory generator ticks), :mod:`.tracking` (a moving subject: its velocity from stamped
goals, and the plan to its predicted moving state), :mod:`.teleop` and :mod:`.fences` (velocity
commands, braking distance to the planner's envelope), :mod:`.paths` (waypoints flown through),
:mod:`.tension` (only motions the ropes and motors can hold, time-scaling).
"""

from ccpr_ros.core.motion._common import check_limits, TrajectoryError
from ccpr_ros.core.motion.online import OnlinePlanner
from ccpr_ros.core.motion.segments import ReferenceState
from ccpr_ros.core.motion.trapezoid import TrapezoidalMove

__all__: list[str] = ['OnlinePlanner', 'ReferenceState', 'TrajectoryError', 'TrapezoidalMove',
                      'check_limits']
