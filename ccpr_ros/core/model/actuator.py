# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""DC motor + Harmonic Drive + belt + winch, reduced to the winch angle (paper eq. 3).

The paper's actuator model is ``u = G_v theta_dd + L_v theta_d + S_v M`` (eq. 3) with the load
torque ``M = F R`` (eq. 4), but it never defines the three coefficients. They follow from a
permanent-magnet DC motor with negligible armature inductance driving the drum through the total
reduction ``N`` (doc/model.md, "Actuator"), with theta the drum angle after the gear:

* armature: ``u = R_a i + k_e N theta_d``
* shaft, referred to the drum: ``N k_t i = (J_m N^2 + J_w) theta_dd + (b_m N^2 + b_w) theta_d
  + M``

so that, dividing by ``N k_t / R_a``,

* ``G_v = R_a (J_m N + J_w / N) / k_t``
* ``L_v = R_a (b_m N + b_w / N) / k_t + k_e N``
* ``S_v = R_a / (k_t N)``.

Sign convention: +theta pays rope out, and a rope tension T pulls rope out, so the load torque
of eq. 4 is ``M = -T R`` and ``G_v theta_dd = u - L_v theta_d + S_v R T``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ccpr_ros.core.rig.config import N_WINCHES, Rig


@dataclasses.dataclass(frozen=True)
class ActuatorModel:
    """Per-winch coefficients of eq. 3 and the drive limits.

    :ivar G: G_v [V s^2/rad], shape (4,).
    :ivar L: L_v [V s/rad], shape (4,).
    :ivar S: S_v [V/(N m)], shape (4,).
    :ivar emf: back-EMF constant at the drum ``k_e N`` [V s/rad].
    :ivar torque_gain: drum torque per volt of armature drop, ``k_t N / R_a`` [N m/V] (= 1/S_v).
    :ivar resistance: armature resistance R_a [ohm].
    :ivar voltage_limit: U_max [V].
    :ivar current_limit: I_max [A]; 0 = no current limit.
    """

    G: np.ndarray
    L: np.ndarray
    S: np.ndarray
    emf: float
    torque_gain: float
    resistance: float
    voltage_limit: float
    current_limit: float

    @classmethod
    def from_rig(cls, rig: Rig) -> ActuatorModel:
        """Coefficients from the rig's motor, gear and winch constants (eq. 3 reduced)."""
        mot = rig.motor
        n = rig.gear_ratio
        ones = np.ones(N_WINCHES)
        g = mot.armature_resistance * (mot.rotor_inertia * n + rig.winch_inertia / n) \
            / mot.torque_constant
        lv = mot.armature_resistance * (mot.viscous_friction * n + rig.winch_friction / n) \
            / mot.torque_constant + mot.back_emf_constant * n
        s = mot.armature_resistance / (mot.torque_constant * n)
        return cls(G=g * ones, L=lv * ones, S=s * ones, emf=mot.back_emf_constant * n,
                   torque_gain=mot.torque_constant * n / mot.armature_resistance,
                   resistance=mot.armature_resistance, voltage_limit=mot.voltage_limit,
                   current_limit=mot.current_limit)

    def voltage(self, theta_ddot: np.ndarray, theta_dot: np.ndarray,
                load_torque: np.ndarray) -> np.ndarray:
        """Eq. 3: ``u = G theta_dd + L theta_d + S M`` [V], shapes ``(..., 4)``.

        :param load_torque: M of eq. 4 [N m]; a rope tension T gives ``M = -T R``.
        """
        return self.G * np.asarray(theta_ddot, dtype=float) \
            + self.L * np.asarray(theta_dot, dtype=float) \
            + self.S * np.asarray(load_torque, dtype=float)

    def acceleration(self, u: np.ndarray, theta_dot: np.ndarray,
                     load_torque: np.ndarray) -> np.ndarray:
        """Eq. 3 solved for the drum acceleration [rad/s^2]."""
        return (np.asarray(u, dtype=float) - self.L * np.asarray(theta_dot, dtype=float)
                - self.S * np.asarray(load_torque, dtype=float)) / self.G

    def voltage_window(self, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest voltage the drive can apply [V], shapes ``(..., 4)``.

        ``[-U_max, U_max]``, intersected with the current-limit window
        ``k_e N theta_d +- R_a I_max`` when a current limit is set.
        """
        theta_dot = np.asarray(theta_dot, dtype=float)
        lo = np.full(np.shape(theta_dot), -self.voltage_limit)
        hi = np.full(np.shape(theta_dot), self.voltage_limit)
        if self.current_limit > 0.0:
            emf = self.emf * theta_dot
            lo = np.maximum(lo, emf - self.resistance * self.current_limit)
            hi = np.minimum(hi, emf + self.resistance * self.current_limit)
        return lo, hi

    def saturate(self, u: np.ndarray, theta_dot: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Clip voltages to the drive's window.

        When back-EMF at overspeed puts the current window outside ``+-U_max``, the supply limit
        wins (the voltage limit is applied last), as in the compiled loop.

        :param theta_dot: drum speeds [rad/s] (needed only with a current limit; default 0).
        :returns: ``(u_sat, saturated)``; ``saturated`` is True exactly where u was changed.
        """
        u = np.asarray(u, dtype=float)
        u_sat = u
        if self.current_limit > 0.0:
            lo, hi = self.voltage_window(np.zeros_like(u) if theta_dot is None else theta_dot)
            u_sat = np.maximum(np.minimum(u, hi), lo)
        # minimum/maximum rather than np.clip: cheaper on 4 values, at 500 Hz (doc/performance.md)
        u_sat = np.minimum(np.maximum(u_sat, -self.voltage_limit), self.voltage_limit)
        return u_sat, u_sat != u

    def current(self, u: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        """Armature current ``i = (u - k_e N theta_d) / R_a`` [A]."""
        return (np.asarray(u, dtype=float) - self.emf * np.asarray(theta_dot, dtype=float)) \
            / self.resistance

    def winch_torque(self, u: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        """Electromagnetic torque at the drum ``N k_t i`` for voltage u [N m].

        This is what a torque-mode drive must produce to act like voltage ``u`` (motor inertia
        and friction are the plant's; they stay on the drum side of this torque).
        """
        return self.torque_gain * (np.asarray(u, dtype=float)
                                   - self.emf * np.asarray(theta_dot, dtype=float))

    def voltage_for_torque(self, torque: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`winch_torque`: ``u = S_v tau + k_e N theta_d`` [V]."""
        return np.asarray(torque, dtype=float) / self.torque_gain \
            + self.emf * np.asarray(theta_dot, dtype=float)

    def no_load_speed(self, u: np.ndarray) -> np.ndarray:
        """Steady drum speed under constant voltage and no load, ``u / L_v`` [rad/s]."""
        return np.asarray(u, dtype=float) / self.L

    def stall_torque(self, u: np.ndarray) -> np.ndarray:
        """Drum torque at standstill, ``N k_t u / R_a`` [N m]."""
        return self.torque_gain * np.asarray(u, dtype=float)

    def stall_current(self, u: np.ndarray) -> np.ndarray:
        """Armature current at standstill, ``u / R_a`` [A]."""
        return np.asarray(u, dtype=float) / self.resistance
