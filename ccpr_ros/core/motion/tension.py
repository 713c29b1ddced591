# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Only motions the ropes and motors can hold: the tension check of a plan, and time-scaling.

**Ropes.** Four ropes pulling with tensions ``T`` in ``[t_min, t_max]`` exert on the carrier the
forces ``W T`` (``W`` the structure matrix, columns the unit vectors from carrier to anchor).
The force they must exert is ``f = m (p_dd + g e_z) - d``
(:func:`~ccpr_ros.core.model.statics.required_rope_force`), with ``d`` the disturbance. The closed
forms are those of :mod:`ccpr_ros.core.model.statics` (one implementation for the planner, the
inverse kinematics and the workspace map): the tensions that balance ``f`` are a line cut by
the bounds to an interval (:func:`~ccpr_ros.core.model.statics.centred_tensions`: the centred ones
and their margin), and the distance of ``f`` to the nearest facet of the zonotope ``W [t_lo,
t_hi]^4`` is the largest disturbance, in any direction, the ropes still balance
(:func:`~ccpr_ros.core.model.statics.disturbance_margin`).

What a plan must satisfy at every sample (:class:`TensionCheck`):

* with the configured wind (``disturbance.wind.*``, when enabled: its peak ``sum |A_k|`` either
  way along its axis, a convex set whose two ends decide) every rope keeps
  ``t_min + trajectory.tension_margin``: the planning floor. The check is quasi-static (the
  tensions of the reference's own acceleration); on elastic ropes the carrier also swings about
  its reference and the PD lags it, and those dynamic dips come out of the floor;
* a further disturbance of up to ``safety.max_disturbance`` in any direction (what the
  ``disturbance`` topic may add) slackens no rope: the margin with ``t_min = 0`` is at least
  that bound;
* the motors can deliver it (eq. 3): ``u = G theta_dd + L theta_d - S R T`` within
  ``(1 - controller margin) U_max``, with ``theta_d = J p_d``, ``theta_dd = J p_dd + J_d p_d``
  and ``T`` the centred tension distribution of ``f``; the margin (:data:`CONTROLLER_MARGIN`)
  is the PD's room to correct errors.

**Time-scaling** (:func:`time_scaled`). A plan ``x(t)`` within the limits from the state
``(p, v, a)``, flown ``1/s`` times slower, ``x(s t)``, is a plan within ``v_max s``,
``a_max s^2``, ``j_max s^3`` (:func:`scaled_limits`) from ``(p, s v, s^2 a)``: the same path,
inertial forces ``s^2`` times smaller, motor speeds ``s`` times. From rest that is all. From a
moving state (a goal that supersedes one under way, a path's next leg, a chase that became an
ordinary move) the state is not ``(p, s v, s^2 a)``, and planning the scaled limits from it
would brake the current velocity at ``a_max s^2``: a braking distance ``1/s^2`` times longer
(at ``s = 0.1`` and 0.3 m/s, 2.7 m instead of 27 mm: far past a path's corner, where the ropes
may not hold the carrier; doc/motion.md, "Only motions the ropes can hold"). So a scaled plan is
two phases
(:func:`~ccpr_ros.core.motion.ruckig_planner._plan_scaled`):

1. *absorb the current motion at the full limits*: the velocity changed along itself to
   ``s v`` and the acceleration taken to zero (unlimited jerk: a straight brake at ``a_max``,
   at most ``|v|^2 / (2 a_max)`` = 27 mm long at the shipped limits; with a jerk limit,
   ruckig's velocity interface within ``v_max, a_max, j_max``);
2. *the scaled move* from there: the plan within the scaled limits, which is the full-limit
   plan from ``(p_1, v)`` slowed ``1/s`` times, so its path is the one the full limits would
   fly from there, however small ``s``.

The check covers both phases (a first phase the ropes or motors cannot take fails at every
``s``: the goal is refused and the current motion, checked when it was planned, goes on). The
largest ``s`` of a bisection (to 1/32)
whose plan passes is flown; if even ``s = MIN_SCALE`` fails, or the goal itself cannot be held
at rest, the planner says so instead of flying it (a path leg refused while moving: the
current leg ends at rest on its waypoint and the next leg is tried from rest there).

**Elastic ropes: no acceleration steps.** The paper's trapezoid steps the acceleration four
times per move. With the elastic plant (``plant.model: elastic``) and the PD of eq. 20 without
feedforward, a step of the rope acceleration ``Delta l_dd`` must first build the motor's
``G Delta l_dd / R`` volts out of a winch error ``G Delta l_dd / (R k_p)``, a rope-length error
of ``G Delta l_dd / k_p``: ``EA / L`` times that is 7 N per m/s^2 at L = 1.5 m, before the
ringing it starts, enough to take a rope past the planning floor (what the goal-sequence
benchmark saw: doc/motion.md, "Only motions the ropes can hold"). So a check for the elastic plant
also limits the jerk of the goal plans it passes (:attr:`TensionCheck.jerk` =
``trajectory.elastic_jerk``, 20 m/s^3 as shipped; :func:`checked_limits`): the steps become
ramps of 83 ms. The paper model's ropes are rigid, its tensions the quasi-static ones: its
plans keep ``trajectory.max_jerk`` (the paper's trapezoid). Tracking chases keep
``max_jerk`` too (a jerk limit makes the carrier overshoot a braking subject, :mod:`.tracking`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from ccpr_ros.core.model import kinematics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import Rig, TrajectoryLimits
from ccpr_ros.core.model.statics import centred_tensions, disturbance_margin, required_rope_force
from ccpr_ros.core.motion import _kernels as _k
from ccpr_ros.core.motion.ruckig_planner import _scaled as scaled_limits
from ccpr_ros.core.motion.segments import sample_many

#: Share of U_max the plan may use; the PD law keeps the rest to correct tracking errors.
CONTROLLER_MARGIN = 0.2
#: Slowest time-scaling tried: a plan that needs more than 1/MIN_SCALE times longer is refused.
MIN_SCALE = 0.1
#: Sample spacing of a plan check [s]: the rope forces change on the time scale of the
#: acceleration phases (0.25 s at the shipped limits).
CHECK_STEP = 0.02
_BISECTIONS = 5  # scale found to 1/32 of the range


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """What a plan check found. ``ok`` when every sample passed; else the first failure."""

    ok: bool
    reason: str = ''
    index: int = -1  # first failing sample
    tension_margin: float = math.inf  # [N] least margin above the floor, with the wind
    disturbance_margin: float = math.inf  # [N] least margin with t_min = 0
    voltage_use: float = 0.0  # most |u| / U_max


class TensionCheck:
    """The per-sample checks of the module docstring for one rig.

    :param disturbance: the bound [N] of a disturbance in any direction (default
        ``safety.max_disturbance``).
    :param wind: the peak wind force vector [N] (default: the configured wind's
        ``sum |A_k|`` along its axis when enabled, else none).
    :param floor: the planning floor above ``rope.tension_min`` [N] (default
        ``trajectory.tension_margin``).
    :param model: the plant the plans drive (default ``plant.model``): for ``elastic`` ropes
        the plans it checks are jerk-limited (:attr:`jerk`, module docstring).
    """

    def __init__(self, rig: Rig, disturbance: float | None = None,
                 wind: np.ndarray | None = None,
                 controller_margin: float = CONTROLLER_MARGIN,
                 floor: float | None = None, model: str | None = None) -> None:
        self.rig = rig
        self.model = rig.plant.model if model is None else model
        #: [m/s^3] jerk limit of the goal plans this check passes (0: the planner's own)
        self.jerk = rig.trajectory.elastic_jerk if self.model == 'elastic' else 0.0
        self.disturbance = rig.safety.max_disturbance if disturbance is None else disturbance
        self.floor = rig.trajectory.tension_margin if floor is None else float(floor)
        self.tension_low = rig.rope.tension_min + self.floor  # [N] what every plan keeps
        if wind is None:
            d = rig.disturbance
            peak = float(np.abs(d.amplitudes).sum()) if d.wind_enabled else 0.0
            wind = peak * d.axis
        self.wind = np.asarray(wind, dtype=float)
        self.actuator = ActuatorModel.from_rig(rig)
        self.voltage = (1.0 - controller_margin) * rig.motor.voltage_limit

    def check(self, p: Any, v: Any, a: Any) -> CheckResult:
        """Check samples (K, 3) of a plan (position, velocity, acceleration)."""
        p, v, a = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (p, v, a))
        rig = self.rig
        f = required_rope_force(a, np.zeros(3), rig)
        forces = (f + self.wind, f - self.wind) if self.wind.any() else (f,)
        margin = np.min([centred_tensions(p, x, rig, tension_min=self.tension_low)[1]
                         for x in forces], axis=0)
        slack = np.min([disturbance_margin(p, x, rig, tension_min=0.0) for x in forces], axis=0)
        theta, theta_d, theta_dd = kinematics.winch_reference(p, v, a, rig)
        tensions, _ = centred_tensions(p, f, rig)
        u = self.actuator.voltage(theta_dd, theta_d, -rig.winch_radius * tensions)
        use = np.abs(u).max(-1) / rig.motor.voltage_limit
        stats = dict(tension_margin=float(margin.min()), disturbance_margin=float(slack.min()),
                     voltage_use=float(use.max()))
        bad_t = margin < 0.0
        bad_d = slack < self.disturbance
        bad_u = np.abs(u).max(-1) > self.voltage
        bad = bad_t | bad_d | bad_u
        if not bad.any():
            return CheckResult(True, **stats)
        k = int(np.argmax(bad))
        where = f'at {np.round(p[k], 3).tolist()} m'
        if bad_t[k]:
            wind = f' with the wind of {np.linalg.norm(self.wind):.0f} N' if self.wind.any() \
                else ''
            reason = (f'no rope tensions in [rope.tension_min + trajectory.tension_margin, '
                      f'rope.tension_max] = [{self.tension_low:g}, {rig.rope.tension_max:g}] N '
                      f'hold the carrier {where}{wind} (short by {-margin[k]:.1f} N)')
        elif bad_d[k]:
            reason = (f'a disturbance of safety.max_disturbance = {self.disturbance:g} N would '
                      f'slacken a rope {where} (the ropes hold {max(slack[k], 0.0):.1f} N)')
        else:
            reason = (f'a motor would need {np.abs(u[k]).max():.1f} V {where}, more than '
                      f'{self.voltage:.1f} V ({1 - self.voltage / rig.motor.voltage_limit:.0%} '
                      f'of motor.voltage_limit kept for the controller)')
        return CheckResult(False, reason, k, **stats)

    def check_plan(self, plan: Any, t0: float = 0.0) -> CheckResult:
        """Check a plan segment (``duration``, ``sample``) from ``t0`` to its end, every
        :data:`CHECK_STEP` and at the end."""
        times = np.append(np.arange(t0, plan.duration, CHECK_STEP), max(plan.duration, t0))
        return self.check(*sample_many(plan, times))

    def hold_rejection(self, position: Any) -> str | None:
        """Why the carrier cannot be held at rest at ``position``, or None."""
        zero = np.zeros(3)
        result = self.check(position, zero, zero)
        return None if result.ok else result.reason


class HoldGuard:
    """The checks of :class:`TensionCheck` for a reference made step by step (teleoperation),
    compiled for every control step (:mod:`._kernels`, on the kernels of
    :mod:`ccpr_ros.core.model.statics`):

    * rope speeds: eq. 3 solved for them. With the acceleration limit (``G a_max / R``) and the
      centred tensions at rest plus the most the acceleration adds (``m a_max``) taking their
      share of ``(1 - margin) U_max``, what is left over ``L_v / R`` bounds each rope's speed
      ``|u_i . v|`` (:meth:`speed_ratio`);
    * :meth:`holds`: the tension margins of :class:`TensionCheck` at a pose and acceleration.
    """

    def __init__(self, check: TensionCheck, max_acceleration: float) -> None:
        self.check = check
        rig = check.rig
        act = check.actuator
        self.anchors = np.ascontiguousarray(rig.anchors, dtype=float)
        self.packed = np.array([
            rig.carrier_mass, rig.gravity, rig.rope.tension_min, rig.rope.tension_max,
            check.disturbance, *check.wind, check.voltage,
            float(act.G[0]) * max_acceleration / rig.winch_radius,  # inertial volts
            float(act.S[0]) * rig.winch_radius,  # volts per N of tension
            rig.carrier_mass * max_acceleration,  # most tension the acceleration adds [N]
            float(act.L[0]) / rig.winch_radius,  # volts per m/s of rope speed
            check.tension_low])  # the planning floor [N]

    def speed_ratio(self, p: Any, v: Any) -> float:
        """Factor (<= 1) that keeps every rope of ``v`` at ``p`` within its motor's speed."""
        return _k.rope_speed_ratio(np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                                   self.anchors, self.packed)

    def holds(self, p: Any, a: Any) -> bool:
        """Whether the ropes hold the carrier at ``p`` with acceleration ``a``."""
        return bool(_k.holds(np.asarray(p, dtype=float), np.asarray(a, dtype=float),
                             self.anchors, self.packed))


def time_scaled(plan_at: Callable[[float], Any], check: TensionCheck) -> tuple[Any, float,
                                                                            CheckResult]:
    """The fastest plan ``plan_at(scale)`` whose samples pass ``check`` (module docstring).

    ``plan_at(1)`` is the plan at the full limits; ``plan_at(s)`` the one ``1 / s`` times
    slower after the current motion has been absorbed at the full limits
    (:func:`~.ruckig_planner._plan_scaled`).

    :returns: ``(plan, scale, result)``; ``plan`` is None (and ``result`` the failure at
        :data:`MIN_SCALE`) when even the slowest plan fails.
    """
    plan = plan_at(1.0)
    result = check.check_plan(plan)
    if result.ok:
        return plan, 1.0, result
    slow = plan_at(MIN_SCALE)
    slow_result = check.check_plan(slow)
    if not slow_result.ok:
        return None, MIN_SCALE, slow_result
    good, good_plan, good_result, bad = MIN_SCALE, slow, slow_result, 1.0
    for _ in range(_BISECTIONS):
        mid = 0.5 * (good + bad)
        candidate = plan_at(mid)
        candidate_result = check.check_plan(candidate)
        if candidate_result.ok:
            good, good_plan, good_result = mid, candidate, candidate_result
        else:
            bad = mid
    return good_plan, good, good_result


def checked_limits(limits: TrajectoryLimits, check: TensionCheck) -> TrajectoryLimits:
    """The limits of a goal plan under ``check``: ``limits`` with the check's jerk limit
    (the lower of the two where both limit jerk)."""
    if check.jerk <= 0.0 or 0.0 < limits.max_jerk <= check.jerk:
        return limits
    return dataclasses.replace(limits, max_jerk=check.jerk)


__all__ = ['CheckResult', 'checked_limits', 'HoldGuard', 'CONTROLLER_MARGIN', 'MIN_SCALE',
           'scaled_limits', 'TensionCheck', 'time_scaled']
