# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Only motions the ropes and motors can hold: the tension check of a plan, and time-scaling.

**Ropes.** Four ropes pulling with tensions ``T`` in ``[t_min, t_max]`` exert on the carrier the
forces ``W T`` (``W`` the structure matrix, columns the unit vectors from carrier to anchor).
That set is a zonotope: a convex polytope whose facets are spanned by pairs of rope directions,
so for 4 ropes and 3 DOF there are 12 facets, normals ``+-(w_i x w_j) / |w_i x w_j|``. The ropes
can exert a force ``f`` iff it lies inside, and the distance from ``f`` to the nearest facet,

    ``margin(p, f) = min_k (h(n_k) - n_k . f)``,  ``h(n) = n . W (t_min + t_max) / 2
    + (t_max - t_min) / 2 sum_i |n . w_i|`` (the support function),

is the largest disturbance force, in any direction, that they can still balance (negative
outside: then no distribution exists). :func:`wrench_margin` evaluates it for many poses at
once (closed form, compiled: about 1 us per pose); it agrees with
:func:`ccpr_ros.core.statics.tension_distribution` and with a linear program
(``tests/core/test_tension.py``). The force the ropes must exert is
``f = m (p_dd + g e_z) - d`` (:func:`~ccpr_ros.core.statics.required_rope_force`), with ``d``
the disturbance.

What a plan must satisfy at every sample (:class:`TensionCheck`):

* with the configured wind (``disturbance.wind.*``, when enabled: its peak ``sum |A_k|`` either
  way along its axis, a convex set whose two ends decide) every rope keeps ``t_min``:
  ``margin >= 0``;
* a further disturbance of up to ``safety.max_disturbance`` in any direction (what the
  ``disturbance`` topic may add) slackens no rope: the margin with ``t_min = 0`` is at least
  that bound;
* the motors can deliver it (eq. 3): ``u = G theta_dd + L theta_d - S R T`` within
  ``(1 - controller margin) U_max``, with ``theta_d = J p_d``, ``theta_dd = J p_dd + J_d p_d``
  and ``T`` the centred tension distribution of ``f``; the margin (:data:`CONTROLLER_MARGIN`)
  is the PD's room to correct errors.

**Time-scaling** (:func:`scaled_limits`): a plan that fails is planned again with the limits
``v_max s``, ``a_max s^2``, ``j_max s^3`` (the same path family, ``1/s`` times slower; inertial
forces fall with ``s^2``, motor speeds with ``s``), for the largest ``s`` of a bisection that
passes. If even ``s = MIN_SCALE`` fails, or the goal itself cannot be held at rest, the planner
says so instead of flying it.

**The wheel swap.** ``statics.feasible_tension_interval`` / ``is_wrench_feasible`` (the
wrench-feasibility functions of :mod:`ccpr_ros.core.statics`, in progress) have the meaning of
``wrench_margin(p, f, rig) >= 0``; :func:`wrench_margin` is the one place to swap.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from ccpr_ros.core import kinematics
from ccpr_ros.core.actuator import ActuatorModel
from ccpr_ros.core.config import Rig, TrajectoryLimits
from ccpr_ros.core.statics import required_rope_force
from ccpr_ros.core.trajectory import _kernels as _k

#: Share of U_max the plan may use; the PD law keeps the rest to correct tracking errors.
CONTROLLER_MARGIN = 0.2
#: Slowest time-scaling tried: a plan that needs more than 1/MIN_SCALE times longer is refused.
MIN_SCALE = 0.1
#: Sample spacing of a plan check [s]: the rope forces change on the time scale of the
#: acceleration phases (0.25 s at the shipped limits).
CHECK_STEP = 0.02
_BISECTIONS = 5  # scale found to 1/32 of the range


def _rows(p: Any, force: Any) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    p = np.asarray(p, dtype=float)
    f = np.broadcast_to(np.asarray(force, dtype=float), p.shape)
    shape = p.shape[:-1]
    return (np.ascontiguousarray(p.reshape(-1, 3)), np.ascontiguousarray(f.reshape(-1, 3)),
            shape)


def wrench_margin(p: Any, force: Any, rig: Rig, tension_min: float | None = None,
                  tension_max: float | None = None) -> np.ndarray:
    """Largest disturbance [N] the ropes still balance on top of ``force`` at ``p`` (module
    docstring); negative when no tensions in the bounds exert ``force``.

    :param p: carrier positions (..., 3) [m].
    :param force: force the ropes must exert on the carrier (..., 3) [N].
    :returns: shape (...) [N].
    """
    lo = rig.rope.tension_min if tension_min is None else tension_min
    hi = rig.rope.tension_max if tension_max is None else tension_max
    rows, forces, shape = _rows(p, force)
    out = np.empty(len(rows))
    _k.wrench_margin_batch(rows, forces, np.ascontiguousarray(rig.anchors, dtype=float),
                           float(lo), float(hi), out)
    return out.reshape(shape)


def centred_tensions(p: Any, force: Any, rig: Rig) -> np.ndarray:
    """The tensions (..., 4) that exert ``force`` and lie farthest inside the bounds (the same
    choice as :func:`~ccpr_ros.core.statics.tension_distribution`, for many poses at once).

    ``T = T_0 + lam n`` (``T_0`` the least-norm solution, ``n`` the null space of W); the margin
    ``min_i min(T_i - t_min, t_max - T_i)`` is concave in ``lam`` and peaks where two of its
    eight lines cross, so the 28 crossings are tried.
    """
    rows, forces, shape = _rows(p, force)
    out = np.empty((len(rows), 4))
    _k.centred_tensions_batch(rows, forces, np.ascontiguousarray(rig.anchors, dtype=float),
                              rig.rope.tension_min, rig.rope.tension_max, out)
    return out.reshape(shape + (4,))


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """What a plan check found. ``ok`` when every sample passed; else the first failure."""

    ok: bool
    reason: str = ''
    index: int = -1  # first failing sample
    tension_margin: float = math.inf  # [N] least margin with the wind (t_min bound)
    disturbance_margin: float = math.inf  # [N] least margin with t_min = 0
    voltage_use: float = 0.0  # most |u| / U_max


class TensionCheck:
    """The per-sample checks of the module docstring for one rig.

    :param disturbance: the bound [N] of a disturbance in any direction (default
        ``safety.max_disturbance``).
    :param wind: the peak wind force vector [N] (default: the configured wind's
        ``sum |A_k|`` along its axis when enabled, else none).
    """

    def __init__(self, rig: Rig, disturbance: float | None = None,
                 wind: np.ndarray | None = None,
                 controller_margin: float = CONTROLLER_MARGIN) -> None:
        self.rig = rig
        self.disturbance = rig.safety.max_disturbance if disturbance is None else disturbance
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
        margin = np.min([wrench_margin(p, x, rig) for x in forces], axis=0)
        slack = np.min([wrench_margin(p, x, rig, tension_min=0.0) for x in forces], axis=0)
        theta, theta_d, theta_dd = kinematics.winch_reference(p, v, a, rig)
        tensions = centred_tensions(p, f, rig)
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
            reason = (f'no rope tensions in [rope.tension_min, rope.tension_max] = '
                      f'[{rig.rope.tension_min:g}, {rig.rope.tension_max:g}] N hold the carrier '
                      f'{where}{wind} (short by {-margin[k]:.1f} N)')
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
        samples = [plan.sample(t) for t in times]
        return self.check(*(np.array([s[k] for s in samples]) for k in range(3)))

    def hold_rejection(self, position: Any) -> str | None:
        """Why the carrier cannot be held at rest at ``position``, or None."""
        zero = np.zeros(3)
        result = self.check(position, zero, zero)
        return None if result.ok else result.reason


class HoldGuard:
    """The checks of :class:`TensionCheck` for a reference made step by step (teleoperation),
    compiled for every control step (:mod:`._kernels`):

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
            float(act.L[0]) / rig.winch_radius])  # volts per m/s of rope speed

    def speed_ratio(self, p: Any, v: Any) -> float:
        """Factor (<= 1) that keeps every rope of ``v`` at ``p`` within its motor's speed."""
        return _k.rope_speed_ratio(np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                                   self.anchors, self.packed)

    def holds(self, p: Any, a: Any) -> bool:
        """Whether the ropes hold the carrier at ``p`` with acceleration ``a``."""
        return bool(_k.holds(np.asarray(p, dtype=float), np.asarray(a, dtype=float),
                             self.anchors, self.packed))


def scaled_limits(limits: TrajectoryLimits, scale: float) -> TrajectoryLimits:
    """The limits of the same plans ``1 / scale`` times slower: ``v s``, ``a s^2``, ``j s^3``."""
    return dataclasses.replace(limits, max_speed=limits.max_speed * scale,
                               max_acceleration=limits.max_acceleration * scale ** 2,
                               max_jerk=limits.max_jerk * scale ** 3)


def time_scaled(plan_with: Callable[[TrajectoryLimits], Any], limits: TrajectoryLimits,
                check: TensionCheck) -> tuple[Any, float, CheckResult]:
    """The fastest plan (of ``plan_with(limits)``) whose samples pass ``check``.

    :returns: ``(plan, scale, result)``; ``plan`` is None (and ``result`` the failure at
        :data:`MIN_SCALE`) when even the slowest plan fails.
    """
    plan = plan_with(limits)
    result = check.check_plan(plan)
    if result.ok:
        return plan, 1.0, result
    slow = plan_with(scaled_limits(limits, MIN_SCALE))
    slow_result = check.check_plan(slow)
    if not slow_result.ok:
        return None, MIN_SCALE, slow_result
    good, good_plan, good_result, bad = MIN_SCALE, slow, slow_result, 1.0
    for _ in range(_BISECTIONS):
        mid = 0.5 * (good + bad)
        candidate = plan_with(scaled_limits(limits, mid))
        candidate_result = check.check_plan(candidate)
        if candidate_result.ok:
            good, good_plan, good_result = mid, candidate, candidate_result
        else:
            bad = mid
    return good_plan, good, good_result


def pretensioned_winch_angles(p: Any, v: Any, a: Any, rig: Rig
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Winch angles and rates that give elastic ropes the centred tensions at the reference.

    A rope of free length ``L0`` stretched to ``l`` pulls ``EA (l - L0) / L0``; for the
    centred tensions ``T`` of ``m (p_dd + g e_z)`` at the reference that is
    ``L0 = l / (1 + T / EA)``, so ``theta = L0 / R``. Without it the plant's own compliance
    picks the distribution and, near the walls, leaves a rope below ``t_min`` at rest (where
    the centred choice has margin). The rate is ``theta_d`` of the rigid reference scaled the
    same way (the tension rate's share, ``l T_d / EA``, is below 1e-3 of it).

    :returns: ``(theta, theta_d)`` (..., 4) [rad, rad/s].
    """
    theta, theta_d, _ = kinematics.winch_reference(p, v, a, rig)
    tensions = centred_tensions(p, required_rope_force(a, np.zeros(3), rig), rig)
    stretch = 1.0 + tensions / rig.rope.axial_stiffness
    return theta / stretch, theta_d / stretch


__all__ = ['centred_tensions', 'CheckResult', 'HoldGuard', 'CONTROLLER_MARGIN', 'MIN_SCALE',
           'pretensioned_winch_angles', 'scaled_limits', 'TensionCheck', 'time_scaled',
           'wrench_margin']
