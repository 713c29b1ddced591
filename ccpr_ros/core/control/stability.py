# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Which PD gains keep the sampled closed loop stable: the range live gains must stay in.

The PD law of eq. 20 runs at ``control.rate_hz`` with the voltage held between samples (ZOH).
Whether a gain pair is stable depends on the rate, the actuator (eq. 3) and the ropes, so it is
not a fixed interval: it is asked of the model. :func:`spectral_radius` linearises the
*discrete* closed loop of the ``elastic`` plant (the physically consistent model: motors,
winches, elastic ropes, the carrier) about the carrier at rest at a point, by central finite
differences of one control period of the compiled plant with the PD command held, and returns
the largest eigenvalue modulus: below 1 the loop is stable there. :func:`gain_problem` checks
the centre and the eight corners of the goal workspace, where the ropes are shortest, longest
and most horizontal.

The carrier's lightly damped swing on its ropes dominates the spectral radius; the shipped
gains' radii and where the loop goes unstable are in doc/model.md, "Control (eq. 20)". The nine
points are cheap enough to check on every live parameter change (doc/performance.md, "Costs in
the code").
"""

from __future__ import annotations

import numpy as np

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.kinematics import workspace_violation
from ccpr_ros.core.model.plants import make_plant

#: the largest spectral radius accepted: a margin for what the linearisation leaves out
STABLE_RADIUS = 1.0 - 1e-6
_STEPS = (1e-6, 1e-5, 1e-7, 1e-6)  # perturbation of theta [rad], theta_dot, p [m], p_dot


def spectral_radius(rig: Rig, kp: np.ndarray, kd: np.ndarray, position: np.ndarray) -> float:
    """Largest |eigenvalue| of the sampled closed loop linearised at rest at ``position``."""
    plant = make_plant('elastic', rig)
    hold = plant.reset(position, hold_voltage=True)
    y0 = plant.y
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    # The reference that makes the PD voltage at rest equal to the holding voltage.
    with np.errstate(divide='ignore', invalid='ignore'):
        theta_ref = np.where(kp > 0.0, y0[:4] + hold / np.where(kp > 0.0, kp, 1.0), y0[:4])
    u_offset = np.where(kp > 0.0, 0.0, hold)
    nsteps = int(round(rig.control.period / rig.plant.step))
    scale = np.repeat(_STEPS, (4, 4, 3, 3))
    # The compiled RK4 of the plant directly: Plant.step also builds its outputs, which would
    # cost many times the integration here (doc/performance.md, "Costs in the code").
    par, grid = plant.par, np.zeros((2 * nsteps + 1, 3))
    u_in, u, sat = np.empty(4), np.empty(4), np.zeros(4, dtype=bool)
    work, force, slack = np.empty((5, 14)), np.empty(4), np.zeros(4, dtype=bool)
    info, ws = np.empty(4), np.zeros(K.N_WORK)

    def one_period(y: np.ndarray) -> np.ndarray:
        y = y.copy()
        u_in[:] = kp * (theta_ref - y[:4]) - kd * y[4:8] + u_offset
        K.saturate(u_in, y[4:8], par, u, sat)
        K.integrate(K.ELASTIC, y, u, grid, 0, nsteps, par, False, y[8:11].copy(), work,
                    force, slack, info, ws)
        return y

    jac = np.empty((14, 14))
    for j in range(14):
        dy = np.zeros(14)
        dy[j] = scale[j]
        jac[:, j] = (one_period(y0 + dy) - one_period(y0 - dy)) / (2.0 * scale[j])
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def check_points(rig: Rig) -> np.ndarray:
    """The goal workspace's centre and its eight corners [m], shape (9, 3); a corner the
    anchor clearance cuts off is moved towards the centre until it is inside."""
    m = rig.workspace_margin
    low = np.array([m, m, -rig.box[2] + m])
    high = np.array([rig.box[0] - m, rig.box[1] - m, -m])
    centre = (low + high) / 2.0
    points = [centre]
    for corner in ([x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                   for z in (low[2], high[2])):
        inside, outside = 0.0, 1.0
        if workspace_violation(np.array(corner), rig) is None:
            inside = 1.0
        for _ in range(30):  # bisection along centre -> corner
            if outside - inside < 1e-4:
                break
            mid = (inside + outside) / 2.0
            if workspace_violation(centre + mid * (np.array(corner) - centre), rig) is None:
                inside = mid
            else:
                outside = mid
        points.append(centre + inside * (np.array(corner) - centre))
    return np.array(points)


def gain_problem(rig: Rig, kp=None, kd=None) -> str | None:
    """Why the gains (default: the rig's) are not stable at ``control.rate_hz``, or ``None``."""
    kp = rig.control.kp if kp is None else np.asarray(kp, dtype=float)
    kd = rig.control.kd if kd is None else np.asarray(kd, dtype=float)
    for point in check_points(rig):
        radius = spectral_radius(rig, kp, kd, point)
        if not np.isfinite(radius) or radius > STABLE_RADIUS:
            return (f'control.kp = {np.round(kp, 6).tolist()} V/rad with control.kd = '
                    f'{np.round(kd, 6).tolist()} V s/rad is unstable at {rig.control.rate_hz:g} '
                    f'Hz: the sampled closed loop has a spectral radius of {radius:.4g} (> 1) at '
                    f'{np.round(point, 3).tolist()} m; lower the gains (the shipped 600 and 10 '
                    f'are stable)')
    return None
