# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The carrier and its ropes from what the winch drives measure: angles, speeds, drum torques.

What :mod:`ccpr_ros.core.model.readout` is for a simulated plant, this is for the real drives
(their feedback after homing, ``theta = l / R``): the carrier position by forward kinematics of
the winch angles, its velocity ``J+ theta_dot`` (eq. 1), and the rope tensions from the drum's
equation of motion (eq. 3 with eq. 4), low-passed before the supervisor checks them.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import Rig

# [s] low-pass of the tension estimate before the supervisor checks it: its acceleration term
# is a second difference of encoder positions, sampled with SYNC jitter, so single-cycle
# spikes are noise; a real overload lasts longer than this. Evidence in
# doc/safety.md, "Drive layer: evidence"
TENSION_FILTER = 0.02


class WinchSample(Protocol):
    """What the readout needs of the drives' feedback (``CanMaster``'s ``Feedback``)."""

    theta: np.ndarray  # [rad] absolute winch angles (after homing)
    theta_dot: np.ndarray  # [rad/s]
    theta_ddot: np.ndarray  # [rad/s^2]
    torque: np.ndarray  # [N m] drum torque, NaN where not measured
    homed: bool


def cable_estimate(feedback: WinchSample, rig: Rig, actuator: ActuatorModel | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths [m], rates [m/s], tensions [N])`` of the ropes from the winch feedback.

    Lengths and rates are ``R theta`` and ``R theta_dot`` (theta = l / R after homing). The
    tension follows from the drum's equation of motion (eq. 3 with eq. 4, ``M = -T R``): the
    drum torque ``tau`` drives the reflected inertia ``J = G_v / S_v`` and friction
    ``b = (L_v - k_e N) / S_v`` against the rope, ``T = (J theta_dd + b theta_d - tau) / R``
    (during a move the inertia term is several times the tension); NaN where no torque is
    measured (csp, csv).
    """
    r = rig.winch_radius
    act = actuator if actuator is not None else ActuatorModel.from_rig(rig)
    load = (act.G * feedback.theta_ddot + (act.L - act.emf) * feedback.theta_dot) / act.S
    return r * feedback.theta, r * feedback.theta_dot, (load - feedback.torque) / r


class CarrierReadout:
    """Carrier position, velocity and filtered rope tensions from one stream of feedback.

    The forward kinematics is warm-started from the last solution and computed once per sample
    (its cost: doc/performance.md, "Costs in the code"), however often it is asked for.

    :param guess: where the carrier is believed to be at first (the homing position) [m].
    :param period: control period [s] (for the tension filter).
    """

    def __init__(self, rig: Rig, guess: np.ndarray, actuator: ActuatorModel,
                 period: float) -> None:
        self.rig = rig
        self.actuator = actuator
        self.guess = np.array(guess, dtype=float)
        self.velocity = np.zeros(3)  # [m/s] J+ theta_dot of the last sample solved
        self._cache: tuple[WinchSample, tuple[np.ndarray, float]] | None = None
        self._tensions: np.ndarray | None = None  # filtered tension estimate [N]
        self._gain = 1.0 - np.exp(-period / TENSION_FILTER)

    def restart(self, guess: np.ndarray | None = None) -> None:
        """Forget the samples so far (a new boot); ``guess``: start again from there."""
        self._cache = self._tensions = None
        if guess is not None:
            self.guess = np.array(guess, dtype=float)

    def carrier_position(self, feedback: WinchSample | None
                         ) -> tuple[np.ndarray, float] | None:
        """Carrier position [m] by forward kinematics of the winch angles, and the RMS
        rope-length mismatch [m]; ``None`` without feedback or before homing."""
        if feedback is None or not feedback.homed:
            return None
        if self._cache is not None and self._cache[0] is feedback:
            return self._cache[1]
        rig = self.rig
        fk = kinematics.forward_kinematics(feedback.theta, rig, guess=self.guess, tol=1e-9,
                                           max_iterations=10)
        if np.all(np.isfinite(fk.position)):
            self.guess = fk.position
            # carrier velocity: the least-squares solution of theta_dot = J v (eq. 1)
            jac = kinematics.jacobian(fk.position, rig)
            self.velocity = np.linalg.lstsq(jac, feedback.theta_dot, rcond=None)[0]
        result = (fk.position, float(fk.residual))
        self._cache = (feedback, result)
        return result

    def tensions(self, feedback: WinchSample, smooth: bool) -> np.ndarray:
        """Rope tensions [N] estimated from the drum torque, low-passed over
        :data:`TENSION_FILTER` while ``smooth`` (the drives enabled), else the raw estimate."""
        estimate = cable_estimate(feedback, self.rig, self.actuator)[2]
        if self._tensions is None or not smooth:
            self._tensions = estimate
        else:
            self._tensions += self._gain * (estimate - self._tensions)
        return self._tensions


__all__ = ['cable_estimate', 'CarrierReadout', 'TENSION_FILTER', 'WinchSample']
