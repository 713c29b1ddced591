# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The command path of the drives: the controller's latest command, the supervisor's say on it,
and the device-unit target each drive gets in its RPDO.

In cst the command is the PD voltages (``motor_commands``); the supervisor passes them or
replaces them with its stop, and the motor model turns them into a drum torque. In csp and csv
it is the winch set-point (``winch_setpoint``), ramped in bumplessly from where the winches are
(:class:`.ramp.SetpointRamp`) whenever the supervisor starts letting commands through again,
or the supervisor's braking reference while it stops. While the drives are not all enabled,
every drive gets a hold value: its own position in csp, zero speed or torque otherwise.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ccpr_ros.core.drives.cia402 import Mode
from ccpr_ros.core.drives.ramp import SetpointRamp
from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.drives.units import DeviceUnits
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.safety.supervisor import SafetySupervisor


class CommandPath:
    """The latest command of the mode's stream and the targets made from it.

    :param clock: the master's clock [s] (a command without a time is stamped with it).
    """

    def __init__(self, rig: Rig, settings: CanSettings, units: DeviceUnits,
                 actuator: ActuatorModel, supervisor: SafetySupervisor,
                 clock: Callable[[], float]) -> None:
        self.mode: Mode = settings.mode
        self.n = len(settings.node_ids)
        self.csv_position_gain = settings.csv_position_gain
        self.units = units
        self.actuator = actuator
        self.supervisor = supervisor
        self.clock = clock
        self.ramp = SetpointRamp(rig)
        self.voltage: np.ndarray | None = None  # cst: voltages [V]
        self.setpoint: tuple[np.ndarray, np.ndarray] | None = None  # csp/csv: theta, theta_dot
        self.time: float | None = None  # when the latest command of the mode's stream came
        self.following = False  # the supervisor let commands through in the last cycle

    def set_voltage(self, u: np.ndarray, now: float | None) -> None:
        """Latest valid PD voltages [V] (cst)."""
        self.voltage = np.asarray(u, dtype=float).reshape(self.n)
        if self.mode is Mode.CST:  # in csp and csv the watchdog guards winch_setpoint
            self.time = self.clock() if now is None else now
            self.supervisor.command_applied(self.time)

    def set_setpoint(self, theta: np.ndarray, theta_dot: np.ndarray, now: float | None) -> None:
        """Latest valid winch set-point [rad], [rad/s] (csp, csv)."""
        self.setpoint = (np.asarray(theta, dtype=float).reshape(self.n),
                         np.asarray(theta_dot, dtype=float).reshape(self.n))
        if self.mode is not Mode.CST:
            self.time = self.clock() if now is None else now
            self.supervisor.command_applied(self.time)

    def age(self, now: float | None) -> float:
        """Seconds since the last command of the mode's stream (inf if none came yet)."""
        if self.time is None:
            return float('inf')
        return (self.clock() if now is None else now) - self.time

    def setpoint_jump(self, theta: np.ndarray) -> tuple[int, float] | None:
        """csp/csv: ``(drive index, gap [rad])`` of the set-point farthest from the winches."""
        if self.mode is Mode.CST or self.setpoint is None:
            return None
        gap = np.abs(self.setpoint[0] - theta)
        i = int(np.argmax(gap))
        return i, float(gap[i])

    def hold(self, theta_raw: np.ndarray) -> np.ndarray:
        """Device-unit targets while the drives are not all enabled: where each winch is (csp),
        else zero speed or torque."""
        if self.mode is Mode.CSP:
            return self.units.position_to_dev(theta_raw)
        return np.zeros(self.n, dtype=np.int64)

    def targets(self, now: float, enable_time: float | None, feedback, theta_raw: np.ndarray,
                offsets: np.ndarray) -> np.ndarray:
        """Device-unit targets with every drive enabled: the supervisor's output (a command
        counts only if it came after the drives were enabled)."""
        sup = self.supervisor
        theta, theta_dot = feedback.theta, feedback.theta_dot
        fresh = self.time is not None and enable_time is not None and self.time >= enable_time
        if self.mode is Mode.CST:
            u = sup.output(now, self.voltage if fresh else None, theta, theta_dot)
            u, _ = self.actuator.saturate(u, theta_dot)
            return self.units.torque_to_dev(self.actuator.winch_torque(u, theta_dot))
        following = sup.applies_commands
        if following and not self.following:
            self.ramp.start(theta, theta_dot)  # bumpless: from where the winches are
        self.following = following
        if following:
            if fresh and self.setpoint is not None:
                ref, dref = self.ramp.step(*self.setpoint)
            else:
                ref, dref = self.ramp.hold()
        else:
            ref, dref, _ = sup.stop_reference(now)
        if self.mode is Mode.CSP:
            return self.units.position_to_dev(ref - offsets)
        error = ref - offsets - theta_raw
        return self.units.velocity_to_dev(dref + self.csv_position_gain * error)


__all__ = ['CommandPath']
