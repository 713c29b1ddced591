# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Bumpless set-points for csp and csv: from the winches' actual state to the commanded one.

When the drives enable (and after a controlled stop is reset) the first ``winch_setpoint`` may
be up to ``can.max_setpoint_jump`` from where the winch is. Sent as it is, csp would step by
that much in one SYNC (0.2 rad is 13038 counts at 2 ms: 100 rad/s asked of the drive). Instead
:class:`SetpointRamp` starts at the winches' actual angles and speeds and follows the commanded
set-point with ruckig's time-optimal online trajectory, within the winch speed and
acceleration the hard path limits allow (a rope never runs faster than the carrier:
``|l_dot| <= |p_dot|``, so ``limits.max_speed / R`` and ``limits.max_acceleration / R``). Once it
has caught up it passes the set-points through untouched.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from ccpr_ros.core.rig.config import Rig

CAUGHT_UP = 1e-6  # [rad], [rad/s]: closer than this to the set-point, the ramp lets go


class SetpointRamp:
    """A 4-axis online ramp, one call per control period."""

    def __init__(self, rig: Rig) -> None:
        n = len(rig.joints)
        self.period = rig.control.period
        self.speed = rig.limits.max_speed / rig.winch_radius
        self._otg = Ruckig(n, self.period)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.max_velocity = [self.speed] * n
        self._inp.max_acceleration = [rig.limits.max_acceleration / rig.winch_radius] * n
        self._inp.max_jerk = [math.inf] * n
        self.active = False

    def start(self, theta: np.ndarray, theta_dot: np.ndarray) -> None:
        """Begin at the winches' actual state (rad, rad/s)."""
        self._inp.current_position = [float(v) for v in theta]
        speed = self.speed
        self._inp.current_velocity = [min(max(float(v), -speed), speed) for v in theta_dot]
        self._inp.current_acceleration = [0.0] * len(theta)
        self.active = True

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the ramp is now (what to send while no set-point has come)."""
        return np.array(self._inp.current_position), np.array(self._inp.current_velocity)

    def step(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The set-point to send this period, given the commanded one."""
        if not self.active:
            return theta, theta_dot
        inp, out = self._inp, self._out
        speed = self.speed
        inp.target_position = [float(v) for v in theta]
        inp.target_velocity = [min(max(float(v), -speed), speed) for v in theta_dot]
        result = self._otg.update(inp, out)
        if result not in (Result.Working, Result.Finished):
            self.active = False  # cannot plan (a set-point beyond the limits): pass through
            return theta, theta_dot
        position, velocity = np.array(out.new_position), np.array(out.new_velocity)
        out.pass_to_input(inp)
        if np.max(np.abs(position - theta)) < CAUGHT_UP and \
                np.max(np.abs(velocity - theta_dot)) < CAUGHT_UP:
            self.active = False
        return position, velocity
