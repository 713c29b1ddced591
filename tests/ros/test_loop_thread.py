# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""nodes.common.LoopThread: ticks on an absolute grid, a dead loop says why, stop joins."""

from __future__ import annotations

import time

from rclpy.node import Node

from ccpr_ros.nodes.common import LoopThread


def test_ticks_follow_the_deadline_grid_without_drift(ros):
    node = ros.add(Node('loop_grid', context=ros.context))
    period, ticks = 0.004, []
    loop = LoopThread(node, 'grid', period, lambda: ticks.append(time.monotonic()))
    loop.start()
    time.sleep(1.0)
    due = int((time.monotonic() - loop.start_time) / period)  # deadlines passed so far
    loop.stop()
    assert not loop.error
    # every deadline ticks (a timer that re-armed after each late tick would lose some)
    assert due - 5 <= len(ticks) <= due + 1, (len(ticks), due)
    # the n-th tick is never early, and a late one does not push the later ones back
    lateness = [t - (loop.start_time + (n + 1) * period) for n, t in enumerate(ticks)]
    assert min(lateness) >= 0.0
    assert sorted(lateness)[len(lateness) // 2] < period / 2, 'the median tick must be on time'
    count = len(ticks)
    time.sleep(0.05)
    assert len(ticks) == count, 'no tick after stop()'


def test_a_loop_that_raises_stops_and_keeps_the_reason(ros):
    node = ros.add(Node('loop_dies', context=ros.context))
    calls = []

    def tick() -> None:
        calls.append(1)
        if len(calls) == 3:
            raise ValueError('plant diverged')

    loop = LoopThread(node, 'dying', 0.002, tick)
    loop.start()
    time.sleep(0.1)
    assert loop.error == 'ValueError: plant diverged'
    assert len(calls) == 3
    loop.stop()


def test_a_custom_deadline_sets_when_the_next_tick_comes(ros):
    node = ros.add(Node('loop_custom', context=ros.context))
    ticks = []
    # every second deadline skipped: a caller that catches up periods itself (sim_plant)
    loop = LoopThread(node, 'custom', 0.005, lambda: ticks.append(time.monotonic()),
                      deadline=lambda n: loop.start_time + 2 * (n + 1) * 0.005)
    loop.start()
    time.sleep(0.5)
    due = int((time.monotonic() - loop.start_time) / 0.010)
    loop.stop()
    assert due - 3 <= len(ticks) <= due + 1, (len(ticks), due)
