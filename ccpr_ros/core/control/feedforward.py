# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Model feedforward from a *winch* reference, for a controller that sees only ``winch_setpoint``.

:func:`ccpr_ros.core.control.pd.feedforward_voltage` needs the Cartesian reference (p, v, a). The PD
node receives winch angles, rates and accelerations, so the Cartesian reference is recovered
first: p by forward kinematics of theta_ref, v from ``theta_dot = J v`` (eq. 1) and a from
``theta_ddot = J a + J_dot v``, both by least squares (J is 4x3, full column rank inside the
workspace).
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.control.pd import feedforward_voltage


def cartesian_reference(theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray,
                        rig: Rig, guess: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Carrier reference ``(p, v, a)`` [m, m/s, m/s^2] of a winch reference, each shape (3,).

    :param guess: start of the forward-kinematics solve (the previous p), default box centre.
    """
    p = kinematics.forward_kinematics(theta, rig, guess=guess).position
    jac = kinematics.jacobian(p, rig)
    v = np.linalg.lstsq(jac, np.asarray(theta_dot, dtype=float), rcond=None)[0]
    rest = np.asarray(theta_ddot, dtype=float) - kinematics.jacobian_dot(p, v, rig) @ v
    a = np.linalg.lstsq(jac, rest, rcond=None)[0]
    return p, v, a


def winch_feedforward(theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray,
                      rig: Rig, guess: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Feedforward voltage [V] (4,) of a winch reference for the configured plant model.

    :returns: ``(u_ff, p)``: the voltages and the carrier position used (the next ``guess``).
    """
    p, v, a = cartesian_reference(theta, theta_dot, theta_ddot, rig, guess)
    return feedforward_voltage(rig, p, v, a, rig.plant.model), p
