# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Reference continuity: a set-point may move from the last good one only as fast as the limits
allow, or restart at the measured state.

Every stage of the reference chain (inverse_kinematics for ``carrier_setpoint``, pd_controller
for ``winch_setpoint``) refuses a set-point that jumps further than ``safety.max_speed`` allows
in the time since the last good one, and holds the last good one. The time is the difference of
the stamps, at least one control period and at most :data:`WINDOW` (a stamp far ahead does not
widen the step). A set-point that restarts at the measured state (the trajectory generator's
hold and restart at the carrier) is accepted too, within :data:`RESTART_ALLOWANCE` of it.

:data:`MARGIN`: the step may exceed the speed limit times the time by half, and by
:data:`FLOOR`, so that rounding, a stamp's jitter and a lost sample never refuse a legitimate
reference; a set-point 0.7 m away is still refused at once (the shipped 0.75 m/s allow 2.1 mm
per 2 ms period, 0.11 m at the widest window).
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.rig.config import Rig

MARGIN = 0.5  # the allowed step is (1 + MARGIN) x speed limit x time ...
FLOOR = 1e-3  # [m] ... + FLOOR
WINDOW = 0.1  # [s] the longest time between two set-points that widens the allowed step
RESTART_ALLOWANCE = 0.02  # [m] how far a restart may be from the measured state


class StepLimit:
    """The continuity rule of one reference (module docstring).

    :param max_speed: [m/s] of the reference (``safety.max_speed``; a rope never moves faster
        than the carrier).
    :param period: [s] the control period, the shortest time a step is allowed.
    :param allowance: [m] how far from the measured state a set-point may restart, besides the
        step (``RESTART_ALLOWANCE``, plus the ropes' stretch where the reference is shortened
        by it).
    """

    def __init__(self, max_speed: float, period: float,
                 allowance: float = RESTART_ALLOWANCE) -> None:
        if not (max_speed > 0.0 and period > 0.0 and allowance >= 0.0):
            raise ValueError(f'StepLimit needs max_speed > 0, period > 0 and allowance >= 0, '
                             f'got {max_speed}, {period}, {allowance}')
        self.max_speed, self.period, self.allowance = max_speed, period, allowance

    @classmethod
    def from_rig(cls, rig: Rig, allowance: float = RESTART_ALLOWANCE) -> 'StepLimit':
        return cls(rig.safety.max_speed, rig.control.period, allowance)

    def allowed(self, dt: float) -> float:
        """[m] the largest step after ``dt`` [s]."""
        dt = min(max(dt, self.period), WINDOW)
        return (1.0 + MARGIN) * self.max_speed * dt + FLOOR

    def rejection(self, step: float, dt: float, from_measured: float | None = None,
                  measured_dt: float = 0.0) -> str | None:
        """Why a set-point ``step`` [m] from the last good one, ``dt`` [s] after it, is refused,
        or ``None``. ``from_measured`` [m]: its distance from the measured state (None: no
        state yet), ``measured_dt`` [s] after that state."""
        allowed = self.allowed(dt)
        if step <= allowed:
            return None
        if from_measured is not None \
                and from_measured <= self.allowed(measured_dt) + self.allowance:
            return None
        text = (f'it jumps {step * 1e3:.1f} mm from the last good one in {dt * 1e3:.1f} ms '
                f'(at most {allowed * 1e3:.1f} mm: {1 + MARGIN:g} x {self.max_speed:g} m/s '
                f'(safety.max_speed) x the time + {FLOOR * 1e3:g} mm)')
        if from_measured is not None:
            text += f' and lies {from_measured * 1e3:.1f} mm from the measured state'
        return text


def rope_step(theta: np.ndarray, last: np.ndarray, radius: float) -> float:
    """[m] the largest rope-length change between two sets of winch angles [rad]."""
    return float(np.max(np.abs(np.asarray(theta) - last))) * radius


def carrier_step(p: np.ndarray, last: np.ndarray) -> float:
    """[m] the distance between two carrier positions."""
    d = np.asarray(p) - last
    return float(np.sqrt(d @ d))


__all__ = ['FLOOR', 'MARGIN', 'RESTART_ALLOWANCE', 'StepLimit', 'WINDOW', 'carrier_step',
           'rope_step']
