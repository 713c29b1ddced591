# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What every planner module shares: input checks, the error type, tolerances, ruckig."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from ruckig import Ruckig

from ccpr_ros.core.rig.config import TrajectoryLimits
from ccpr_ros.core.rig.errors import CcprError

_DOF = 3
_TINY = 1e-12  # [m, m/s, m/s^2] a state component below this counts as zero (rounding noise)
# Shares of the remaining velocity and acceleration budget given to the along-track axis when
# the plan also has to turn the carrier; the fastest of the 2 x 2 combinations wins (a finer
# grid buys little speed for many more ruckig calls; the figures: doc/motion.md,
# "Where the planner's constants come from").
_ALONG_SHARES = (0.85, 0.5)
# Relative slack before a state counts as beyond the limits (rounding of |v| at cruise).
_OVERLOAD_TOL = 1e-9
# A waiting goal (jerk limit only) is tried again every this many update() steps.
_RETRY_STEPS = 5
# With unlimited jerk and a speed above this fraction of v_max, also try braking straight to
# these fractions of v_max before turning (see _ruckig_plan); below it only to rest.
_BRAKE_FIRST_ABOVE = 0.6
_BRAKE_TO = (0.5, 0.25, 0.0)

_AXES = np.eye(_DOF)
_LOCAL = threading.local()


def _ruckig() -> Ruckig:
    """One ruckig calculator per thread (it keeps scratch memory, and building one costs more
    than a plan's share of a control tick: doc/performance.md, "Costs in the code")."""
    otg = getattr(_LOCAL, 'otg', None)
    if otg is None:
        otg = _LOCAL.otg = Ruckig(_DOF)
    return otg


class TrajectoryError(CcprError, ValueError):
    """A trajectory input (point, limit, time step) is invalid, or no plan could be made."""


def _vector3(name: str, value: Any) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f'{name} must be 3 numbers [x, y, z] in m, got {value!r}') from exc
    if array.shape != (_DOF,):
        raise TrajectoryError(
            f'{name} must be 3 numbers [x, y, z] in m, got shape {array.shape}: {value!r}')
    if not np.all(np.isfinite(array)):
        raise TrajectoryError(f'{name} must be finite, got {array.tolist()}')
    return array


def _number(name: str, value: Any, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TrajectoryError(f'{name} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise TrajectoryError(f'{name} must be finite, got {value}')
    if positive and value <= 0.0:
        raise TrajectoryError(f'{name} must be > 0, got {value}')
    if not positive and value < 0.0:
        raise TrajectoryError(f'{name} must be >= 0, got {value}')
    return value


def check_limits(limits: TrajectoryLimits) -> TrajectoryLimits:
    """Validate path limits: speed and acceleration > 0, jerk >= 0 (0 = unlimited).

    :raises TrajectoryError: naming the bad field and its value.
    """
    if not isinstance(limits, TrajectoryLimits):
        raise TrajectoryError(f'limits must be a TrajectoryLimits, got {limits!r}')
    _number('trajectory.max_speed', limits.max_speed)
    _number('trajectory.max_acceleration', limits.max_acceleration)
    _number('trajectory.max_jerk', limits.max_jerk, positive=False)
    _number('trajectory.goal_tolerance', limits.goal_tolerance)
    return limits


def _norm(vector: np.ndarray) -> float:
    # math on three floats: np.linalg.norm's call overhead is many times the arithmetic, and a
    # re-plan takes dozens of norms (doc/performance.md, "Costs in the code").
    x, y, z = vector
    return math.sqrt(x * x + y * y + z * z)
