# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Planning off the control loop: a fork of the planner, stepped ahead and commanded, takes over
at the step it was planned for without a jump (OnlinePlanner.fork, schedule, plan_next_leg)."""

import numpy as np

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.motion import OnlinePlanner
from ccpr_ros.core.motion.fences import Fences
from ccpr_ros.core.motion.tension import TensionCheck

RIG = load_rig()
DT = RIG.control.period
CHECK = TensionCheck(RIG)


def _planner(start):
    return OnlinePlanner(DT, RIG.trajectory, start, fences=Fences(RIG), check=CHECK)


def _run(planner, steps):
    return np.array([planner.update().position for _ in range(steps)])


def test_a_goal_planned_on_a_fork_takes_over_exactly_where_the_loop_would_have_planned_it():
    """A goal under way; a second goal planned on a fork 7 steps ahead and scheduled: the
    reference is bit for bit the one of a planner that took the second goal at that step."""
    start, first, second = [1.0, 0.6, -0.6], [1.6, 0.6, -0.6], [1.4, 0.8, -0.5]
    loop, direct = _planner(start), _planner(start)
    for planner in (loop, direct):
        planner.set_target(first)
        _run(planner, 200)
    fork = loop.fork()
    _run(fork, 7)
    fork.set_target(second)
    _run(loop, 3)  # the loop goes on meanwhile
    assert loop.schedule(fork, fork.clock)
    np.testing.assert_array_equal(loop.target, second)  # (announced before the swap)
    _run(direct, 7)
    direct.set_target(second)
    a, b = _run(loop, 4 + 2000), _run(direct, 2000)  # the loop: 4 steps to the swap
    np.testing.assert_array_equal(a[4:], b)
    np.testing.assert_array_equal(loop.target, second)
    assert loop.done and np.array_equal(loop.state.position, second)
    assert loop.scheduled == 0


def test_a_stale_or_late_fork_is_refused_and_nothing_changes():
    start = [1.0, 0.6, -0.6]
    loop = _planner(start)
    loop.set_target([1.6, 0.6, -0.6])
    fork = loop.fork()
    _run(fork, 5)
    fork.set_target([1.2, 0.8, -0.6])
    _run(loop, 6)  # the loop got there first
    assert not loop.schedule(fork, fork.clock)
    fork = loop.fork()
    _run(fork, 5)
    fork.set_target([1.2, 0.8, -0.6])
    loop.stop()  # a command after the fork: it is stale
    assert not loop.schedule(fork, fork.clock)
    assert loop.stopping and loop.target is None and loop.scheduled == 0


def test_a_path_leg_planned_ahead_on_a_fork_is_the_leg_the_loop_would_plan():
    """plan_next_leg steps a fork to the blend point of the next waypoint and plans the leg
    there; scheduled, the loop takes it over without planning it and flies the same reference
    as a planner that plans every leg in its own steps."""
    start = [1.0, 0.6, -0.6]
    waypoints = [[1.3, 0.6, -0.6], [1.3, 0.8, -0.6], [1.6, 0.8, -0.5]]
    loop, inline = _planner(start), _planner(start)
    for planner in (loop, inline):
        planner.follow_path(waypoints)
    reference, legs = [], 0
    while not loop.done:
        if loop.path is not None and not loop.scheduled:
            fork = loop.fork()
            at = fork.plan_next_leg()
            if at is not None:
                assert loop.schedule(fork, at)
                legs += 1
        reference.append(loop.update().position)
    expected = _run(inline, len(reference))
    assert legs == 2 and inline.done
    np.testing.assert_array_equal(np.array(reference), expected)
    np.testing.assert_allclose(reference[-1], waypoints[-1], atol=1e-12)
