# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Reference continuity: the step limit of every stage of the reference chain."""

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.safety.continuity import (
    carrier_step, FLOOR, MARGIN, rope_step, StepLimit, WINDOW)


def test_the_allowed_step_is_the_speed_limit_times_the_time_with_the_margin():
    rig = load_rig()
    limit = StepLimit.from_rig(rig)
    v, dt = rig.safety.max_speed, rig.control.period
    assert limit.allowed(dt) == pytest.approx((1 + MARGIN) * v * dt + FLOOR)
    assert limit.allowed(0.0) == limit.allowed(dt)  # at least one period
    assert limit.allowed(100.0) == limit.allowed(WINDOW)  # a stamp far ahead does not widen it
    # a reference at the speed limit passes, one 0.7 m away is refused
    assert limit.rejection(v * dt, dt) is None
    reason = limit.rejection(0.7, dt)
    assert reason is not None and '700.0 mm' in reason and 'safety.max_speed' in reason


def test_a_restart_at_the_measured_state_is_accepted():
    limit = StepLimit(0.75, 0.002)
    assert limit.rejection(0.3, 0.002, from_measured=0.01) is None
    reason = limit.rejection(0.3, 0.002, from_measured=0.8)
    assert reason is not None and '800.0 mm from the measured state' in reason


def test_steps_and_bad_limits():
    assert carrier_step(np.array([1.0, 2.0, 2.0]), np.zeros(3)) == pytest.approx(3.0)
    assert rope_step(np.array([0.1, -0.3]), np.zeros(2), 0.05) == pytest.approx(0.015)
    with pytest.raises(ValueError, match='max_speed > 0'):
        StepLimit(0.0, 0.002)
