# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Device units <-> SI winch quantities: the one place where counts and per-mille live.

The encoder and the torque objects sit on the motor shaft; the winch angle is after the
Harmonic Drive and belt (``N = gear.harmonic_drive_ratio * gear.belt_ratio`` from ccpr.yaml):
``theta = polarity * 2 pi counts / (counts_per_rev N)``, and a drum torque ``tau`` needs the
motor torque ``tau / N`` (gear losses are not modelled, as in the paper's eq. 3), sent in per
mille of the rated torque.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ccpr_ros.core.drives.settings import CanSettings
from ccpr_ros.core.rig.config import Rig

_INT16 = (-32768, 32767)
_INT32 = (-2 ** 31, 2 ** 31 - 1)


@dataclasses.dataclass(frozen=True)
class DeviceUnits:
    """Scale factors of one rig's drives; every method works on arrays of shape ``(4,)``."""

    counts_per_rev: int
    velocity_units_per_rps: float
    rated_torque: float  # [N m] at the motor
    gear_ratio: float
    polarity: np.ndarray  # (4,) of +-1

    @classmethod
    def from_settings(cls, settings: CanSettings, rig: Rig) -> DeviceUnits:
        """Units from can_bus.yaml and the gear ratio of ccpr.yaml."""
        return cls(settings.counts_per_rev, settings.velocity_units_per_rps,
                   settings.rated_torque, rig.gear_ratio,
                   np.array(settings.polarity, dtype=float))

    @property
    def rad_per_count(self) -> float:
        """Winch angle of one encoder count [rad]."""
        return 2.0 * math.pi / (self.counts_per_rev * self.gear_ratio)

    def position_from_dev(self, counts: np.ndarray) -> np.ndarray:
        """Winch angle [rad] of position counts (0x6064)."""
        return self.polarity * np.asarray(counts, dtype=float) * self.rad_per_count

    def position_to_dev(self, theta: np.ndarray) -> np.ndarray:
        """Position counts (0x607A) of winch angles [rad], rounded and clipped to int32."""
        counts = np.rint(self.polarity * np.asarray(theta, dtype=float) / self.rad_per_count)
        return np.clip(counts, *_INT32).astype(np.int64)

    def velocity_from_dev(self, value: np.ndarray) -> np.ndarray:
        """Winch speed [rad/s] of device velocity units (0x606C)."""
        rps = np.asarray(value, dtype=float) / self.velocity_units_per_rps
        return self.polarity * rps * 2.0 * math.pi / self.gear_ratio

    def velocity_to_dev(self, theta_dot: np.ndarray) -> np.ndarray:
        """Device velocity units (0x60FF) of winch speeds [rad/s], rounded, clipped to int32."""
        rps = self.polarity * np.asarray(theta_dot, dtype=float) * self.gear_ratio / (2 * math.pi)
        return np.clip(np.rint(rps * self.velocity_units_per_rps), *_INT32).astype(np.int64)

    def torque_from_dev(self, permille: np.ndarray) -> np.ndarray:
        """Drum torque [N m] of per-mille motor torque (0x6077)."""
        motor = np.asarray(permille, dtype=float) * 1e-3 * self.rated_torque
        return self.polarity * motor * self.gear_ratio

    def torque_to_dev(self, tau: np.ndarray) -> np.ndarray:
        """Per-mille motor torque (0x6071) of drum torques [N m], rounded, clipped to int16."""
        motor = self.polarity * np.asarray(tau, dtype=float) / self.gear_ratio
        return np.clip(np.rint(motor / self.rated_torque * 1e3), *_INT16).astype(np.int64)

    @property
    def torque_resolution(self) -> float:
        """Drum torque of one per-mille step [N m]."""
        return 1e-3 * self.rated_torque * self.gear_ratio
