# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""nodes.common.LoopThread: ticks on an absolute grid, skips what a late tick missed (no burst),
a dead loop says why, stop joins."""

from __future__ import annotations

import time

from rclpy.node import Node

from ccpr_ros.nodes.common import LoopThread


def _grid_slots(loop: LoopThread, ticks: list[float], period: float) -> list[int]:
    """The grid interval each tick fell in."""
    return [int((t - loop.start_time) / period) for t in ticks]


def test_ticks_follow_the_deadline_grid(ros):
    node = ros.add(Node('loop_grid', context=ros.context))
    period, ticks = 0.004, []
    loop = LoopThread(node, 'grid', period, lambda: ticks.append(time.monotonic()))
    loop.start()
    time.sleep(1.0)
    due = int((time.monotonic() - loop.start_time) / period)  # deadlines passed so far
    loop.stop()
    assert not loop.error
    slots = _grid_slots(loop, ticks, period)
    assert min(slots) >= 1, 'no tick before its deadline'
    assert all(b > a for a, b in zip(slots, slots[1:])), 'one tick per deadline at most'
    # a loaded host skips some deadlines (a tick later than a period); it never adds any
    assert 0.5 * due <= len(ticks) <= due + 1, (len(ticks), due)
    lateness = [t - (loop.start_time + n * period) for n, t in zip(slots, ticks)]
    assert sorted(lateness)[len(lateness) // 2] < period / 2, 'the median tick must be on time'
    count = len(ticks)
    time.sleep(0.05)
    assert len(ticks) == count, 'no tick after stop()'


def test_deadlines_a_slow_tick_missed_are_skipped_not_made_up(ros):
    node = ros.add(Node('loop_stall', context=ros.context))
    period, ticks = 0.005, []

    def tick() -> None:
        ticks.append(time.monotonic())
        if len(ticks) == 20:
            time.sleep(10 * period)  # a stall of ten periods

    loop = LoopThread(node, 'stall', period, tick)
    loop.start()
    time.sleep(0.5)
    due = int((time.monotonic() - loop.start_time) / period)
    loop.stop()
    slots = _grid_slots(loop, ticks, period)
    assert all(b > a for a, b in zip(slots, slots[1:])), 'no burst of ticks after the stall'
    assert slots[20] - slots[19] >= 10, 'the tick after the stall comes at the next deadline'
    assert 0.5 * due <= len(ticks) <= due - 9, 'the ten missed deadlines are not made up'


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
    # every second grid point only: a caller that steps the periods itself (sim_plant)
    loop = LoopThread(node, 'custom', 0.005, lambda: ticks.append(time.monotonic()),
                      deadline=lambda: loop.start_time + 2 * (len(ticks) + 1) * 0.005)
    loop.start()
    time.sleep(0.5)
    due = int((time.monotonic() - loop.start_time) / 0.010)
    loop.stop()
    assert due - 3 <= len(ticks) <= due + 1, (len(ticks), due)
