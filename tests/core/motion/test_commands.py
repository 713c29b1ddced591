# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Record and replay, headless (core/motion/commands.py): the same commands give the same
reference; commands replayed up to a control step late (as a replay over DDS may deliver them)
give a reference within 1 mm of the recorded one."""

from __future__ import annotations

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.motion import OnlinePlanner
from ccpr_ros.core.motion.commands import Command, effect_time, fly, GOAL, PATH, STOP, VELOCITY
from ccpr_ros.core.motion.fences import Fences

RIG = load_rig()
DT = RIG.control.period


def session(seed: int) -> list[Command]:
    """A flight: goals, a tracked subject, a path, a stick burst, a stop."""
    rng = np.random.default_rng(seed)
    out = [Command(0.1, GOAL, rng.uniform([1.0, 0.4, -0.8], [2.0, 0.8, -0.4]))]
    t0 = 3.0
    for k in range(60):  # a subject at 20 Hz
        t = t0 + 0.05 * k
        out.append(Command(t, GOAL, np.array([1.5 + 0.2 * np.cos(t), 0.6 + 0.2 * np.sin(t),
                                              -0.6]), stamp=t))
    out.append(Command(6.5, PATH, rng.uniform([1.0, 0.4, -0.8], [2.0, 0.8, -0.4], (4, 3))))
    direction = rng.normal(size=3)
    for k in range(40):  # a stick at 20 Hz
        out.append(Command(11.0 + 0.05 * k, VELOCITY, 0.2 * direction / np.linalg.norm(
            direction)))
    out.append(Command(13.5, GOAL, np.array([1.5, 0.6, -0.6])))
    out.append(Command(14.5, STOP))
    return out


def planner():
    return OnlinePlanner(DT, RIG.trajectory, [1.5, 0.6, -0.6], fences=Fences(RIG))


@pytest.mark.parametrize('seed', [0, 1])
def test_the_same_commands_give_the_same_reference(seed):
    a = fly(planner(), session(seed), 16.0)
    b = fly(planner(), session(seed), 16.0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert np.linalg.norm(a[1], axis=1).max() > 0.1  # it flew


@pytest.mark.parametrize('seed', [0, 1])
def test_commands_a_control_step_late_stay_within_a_millimetre(seed):
    """Every command delivered up to one control step late (random): the reference differs
    from the recorded one by about v_max * dt = 0.83 mm at most (0.90 mm measured: a path's
    re-targeting also comes a step later)."""
    rng = np.random.default_rng(seed + 10)
    recorded = session(seed)
    late = [Command(c.t + rng.uniform(0.0, DT), c.kind, c.data, c.stamp, c.mode)
            for c in recorded]
    p, _, _ = fly(planner(), recorded, 16.0)
    q, _, _ = fly(planner(), late, 16.0)
    gap = np.linalg.norm(p - q, axis=1).max()
    assert RIG.trajectory.max_speed * DT / 2 < gap <= 1e-3


def test_a_command_takes_effect_at_its_stamp_plus_the_delay_or_its_arrival():
    """Stamped up to the lead ahead of its arrival, or behind it: stamp + delay; unstamped or
    stamped further ahead: arrival + delay (ns)."""
    delay, lead, arrival = 50_000_000, 1_000_000_000, 10_000_000_000
    assert effect_time(arrival - 31_000_000, arrival, delay, lead) == arrival + 19_000_000
    assert effect_time(arrival + lead, arrival, delay, lead) == arrival + lead + delay
    assert effect_time(0, arrival, delay, lead) == arrival + delay
    assert effect_time(arrival + lead + 1, arrival, delay, lead) == arrival + delay
