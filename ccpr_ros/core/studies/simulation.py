# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The closed loop of the paper, compiled: reference -> PD (eq. 20, + feedforward) ->
saturation -> zero-order hold -> plant, at the control rate.

One control tick: read the plant state, ``u = kp (theta_ref - theta) + kd (dtheta_ref -
theta_dot) [+ u_ff]``, clip it to the drive window, then ``control.period / plant.step`` RK4
steps with u held. The whole loop (both plant models) is one numba function
(:func:`ccpr_ros.core.model._kernels.closed_loop`); :func:`simulate_batch` runs many variants with
``prange``.

Start state: the closed loop starts in the state it would hold at rest with the tick-0 command,
so a constant reference without disturbance does not move the carrier at all (not the plant's
open-loop :meth:`~ccpr_ros.core.model.plants.Plant.reset`, whose winch angles would make the PD push):

* ``paper``: phi such that ``kp (theta_ref - phi) + kd dtheta_ref + u_ff = S R C(FK(phi)) m a_cc``
  (the PD voltage is the paper's holding voltage; fixed-point iteration, the FK carrier position
  sags below ``p0`` by the PD's steady-state error, a few micrometres).
* ``elastic``: carrier position p and winch angles theta (7 unknowns, Newton) such that the
  carrier is in force balance with the taut rope tensions ``EA (l - R theta) / (R theta)`` and
  each winch's PD voltage equals its holding voltage ``-S R T``. The four tensions are then those
  the PD stiffness and the ropes select (the redundancy of four ropes is resolved by the
  compliance), not :func:`~ccpr_ros.core.model.statics.tension_distribution`'s centred choice.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.model import kinematics
from ccpr_ros.core.rig.config import N_WINCHES, Rig
from ccpr_ros.core.model.disturbance import half_step_grid
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.plants import check_model, pack_params


@dataclasses.dataclass(frozen=True)
class SimResult:
    """Closed-loop samples at the (recorded) control ticks; leading axis V for a batch.

    :ivar t: tick times [s] (K,).
    :ivar p: carrier position [m] (K, 3) (``paper``: least-squares FK of theta).
    :ivar theta: winch angles [rad] (K, 4). :ivar dtheta: winch speeds [rad/s] (K, 4).
    :ivar u: applied (saturated) voltages held over the tick [V] (K, 4).
    :ivar u_cmd: voltages before saturation (the "reference" control signal) [V] (K, 4).
    :ivar sat: which winches were clipped (K, 4).
    :ivar force: rope forces [N] (K, 4): the paper's F_i, or the elastic tensions.
    :ivar slack: ``paper``: F_i > 0; ``elastic``: rope not longer than its free length (K, 4).
    :ivar fk_residual: RMS FK length mismatch [m] (K,) (0 for ``elastic``).
    :ivar model: plant model name.
    :ivar rest_residual: residual of the start-state solver: ``elastic`` the force/voltage
        balance [N or V] with unilateral ropes (about 1e-11; large if the rest would need a rope
        to push), ``paper`` the last fixed-point change of phi [rad].
    """

    t: np.ndarray
    p: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    sat: np.ndarray
    force: np.ndarray
    slack: np.ndarray
    fk_residual: np.ndarray
    model: str
    rest_residual: np.ndarray | float


def _steps_per_tick(rig: Rig) -> int:
    return int(round(rig.control.period / rig.plant.step))


def _ref_array(name: str, value, k: int | None) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != N_WINCHES or (k is not None and arr.shape[0] != k):
        want = f'({k}, 4)' if k is not None else '(K, 4)'
        raise ConfigError(f'{name} must have shape {want}, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{name} must be finite')
    return arr


def _check_ticks(rig: Rig, t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size < 1:
        raise ConfigError('t must hold at least one control tick')
    if t.size > 1:
        spacing = np.diff(t)
        if np.max(np.abs(spacing - rig.control.period)) > 1e-9:
            raise ConfigError(f't must be spaced by the control period {rig.control.period} s '
                              f'(1/control.rate_hz), got spacing {spacing.min():.6g} .. '
                              f'{spacing.max():.6g} s')
    return t


def force_grid(force_at, t0: float, n_ticks: int, rig: Rig) -> np.ndarray:
    """The external force on the RK4 half-step grid of ``n_ticks`` control ticks,
    shape ``(2 n_ticks nsub + 1, 3)``; an array of that shape is passed through."""
    n_steps = n_ticks * _steps_per_tick(rig)
    if isinstance(force_at, np.ndarray) and force_at.ndim == 2:
        if force_at.shape != (2 * n_steps + 1, 3):
            raise ConfigError(f'a sampled force must have shape ({2 * n_steps + 1}, 3) (the '
                              f'half-step grid of {n_ticks} ticks), got {force_at.shape}')
        return np.ascontiguousarray(force_at, dtype=float)
    return half_step_grid(force_at, t0, rig.plant.step, n_steps)


def _feedforward(rig: Rig, u_ff, k: int) -> np.ndarray:
    if u_ff is None or not rig.control.feedforward:
        return np.zeros((k, N_WINCHES))
    return _ref_array('u_ff', u_ff, k)


def _allocate(shape_prefix: tuple[int, ...]) -> dict[str, np.ndarray]:
    return {
        't': np.zeros(shape_prefix),
        'p': np.zeros(shape_prefix + (3,)),
        'theta': np.zeros(shape_prefix + (4,)),
        'dtheta': np.zeros(shape_prefix + (4,)),
        'u': np.zeros(shape_prefix + (4,)),
        'u_cmd': np.zeros(shape_prefix + (4,)),
        'sat': np.zeros(shape_prefix + (4,), dtype=bool),
        'force': np.zeros(shape_prefix + (4,)),
        'slack': np.zeros(shape_prefix + (4,), dtype=bool),
        'fk_residual': np.zeros(shape_prefix),
    }


_OUT_ORDER = ('t', 'p', 'theta', 'dtheta', 'u', 'u_cmd', 'sat', 'force', 'slack', 'fk_residual')


def simulate(rig: Rig, model: str | None, t: np.ndarray, theta_ref: np.ndarray,
             dtheta_ref: np.ndarray, u_ff: np.ndarray | None = None, force_at=None,
             p0: np.ndarray | None = None, record_every: int = 1) -> SimResult:
    """Run the closed loop over the control ticks ``t``.

    :param model: ``'paper'`` or ``'elastic'`` (None: ``rig.plant.model``).
    :param t: tick times [s] (K,), spaced by ``rig.control.period``.
    :param theta_ref: reference winch angles at the ticks [rad] (K, 4) (IK of the trajectory).
    :param dtheta_ref: reference winch speeds [rad/s] (K, 4).
    :param u_ff: feedforward voltages (K, 4), added only when ``rig.control.feedforward`` is on.
    :param force_at: external force: a Disturbance or callable of t, a (3,) constant, an array
        already on the half-step grid ``(2 K nsub + 1, 3)`` (``t[0] + j step / 2``), or None.
    :param p0: initial carrier position [m] (default: FK of ``theta_ref[0]``); the start state
        is the closed loop's rest near it (module docstring).
    :param record_every: record every n-th tick (1 = all).
    """
    name = rig.plant.model if model is None else model
    code = check_model(name)
    t = _check_ticks(rig, t)
    k = t.size
    theta_ref = _ref_array('theta_ref', theta_ref, k)
    dtheta_ref = _ref_array('dtheta_ref', dtheta_ref, k)
    uff = _feedforward(rig, u_ff, k)
    grid = force_grid(force_at, float(t[0]), k, rig)
    if p0 is None:
        p0 = kinematics.forward_kinematics(theta_ref[0], rig).position
    p0 = np.asarray(p0, dtype=float).reshape(3)
    every = max(1, int(record_every))
    n_rec = (k + every - 1) // every
    out = _allocate((n_rec,))
    rest = K.closed_loop(code, pack_params(rig), _steps_per_tick(rig), theta_ref, dtheta_ref,
                         uff, grid, p0, every, *(out[key] for key in _OUT_ORDER))
    out['t'] = t[::every].copy()
    return SimResult(model=name, rest_residual=float(rest), **out)


def simulate_batch(rigs: Sequence[Rig], model: str | None, t: np.ndarray, theta_ref,
                   dtheta_ref, u_ff=None, force_at=None, p0=None, record_every: int = 1,
                   parallel: bool = True) -> SimResult:
    """:func:`simulate` for many rig variants (a parameter sweep), compiled and in parallel.

    Every variant must share the control period and plant step. References may be shared
    ((K, 4), (3,)) or per variant ((V, K, 4), (V, 3)); likewise ``force_at`` (one force, or a
    list of V forces). ``u_ff`` is used only where the variant's ``control.feedforward`` is on.

    :param parallel: True runs variants on all cores with numba ``prange``; False runs them one
        after another in this thread (what a multiprocessing worker would call).
    :returns: a :class:`SimResult` whose arrays have a leading variant axis V.
    """
    rigs = list(rigs)
    if not rigs:
        raise ConfigError('simulate_batch needs at least one rig variant')
    base = rigs[0]
    name = base.plant.model if model is None else model
    code = check_model(name)
    nsub = _steps_per_tick(base)
    for i, rig in enumerate(rigs):
        if abs(rig.control.period - base.control.period) > 1e-12 \
                or _steps_per_tick(rig) != nsub:
            raise ConfigError(f'variant {i}: control.rate_hz and plant.step must match variant '
                              f'0 (period {base.control.period} s, {nsub} steps per tick)')
    t = _check_ticks(base, t)
    k = t.size
    v = len(rigs)

    def stack(name_: str, value, inner: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        arr = np.asarray(value, dtype=float)
        if arr.shape == inner:
            return np.ascontiguousarray(arr[None]), np.zeros(v, dtype=np.int64)
        if arr.shape == (v,) + inner:
            return np.ascontiguousarray(arr), np.arange(v, dtype=np.int64)
        raise ConfigError(f'{name_} must have shape {inner} or {(v,) + inner}, got {arr.shape}')

    th, ref_index = stack('theta_ref', theta_ref, (k, 4))
    dth, dref_index = stack('dtheta_ref', dtheta_ref, (k, 4))
    if p0 is None:
        p0 = kinematics.forward_kinematics(th[:, 0], base).position
        p0 = p0[0] if p0.shape[0] == 1 else p0
    p0s, p_index = stack('p0', p0, (3,))
    uff_src = np.zeros((k, 4)) if u_ff is None else u_ff
    uffs, u_index = stack('u_ff', uff_src, (k, 4))
    # One shared index per variant: expand the shared arrays where the others are per variant.
    per_variant = any(len(np.unique(ix)) > 1 for ix in (ref_index, dref_index, p_index, u_index))
    if per_variant:
        th = th[ref_index]
        dth = dth[dref_index]
        p0s = p0s[p_index]
        uffs = uffs[u_index].copy()
        index = np.arange(v, dtype=np.int64)
    else:
        index = np.zeros(v, dtype=np.int64)
    ff_on = np.array([rig.control.feedforward for rig in rigs])
    if u_ff is not None and not np.all(ff_on):
        if not per_variant:
            th, dth, p0s = (np.repeat(a, v, axis=0) for a in (th, dth, p0s))
            uffs = np.repeat(uffs, v, axis=0)
            index = np.arange(v, dtype=np.int64)
        uffs[~ff_on] = 0.0
    elif u_ff is None or not np.any(ff_on):
        uffs = np.zeros_like(uffs)
    if isinstance(force_at, (list, tuple)) and len(force_at) == v \
            and not np.isscalar(force_at[0]):
        grids = np.stack([force_grid(f, float(t[0]), k, base) for f in force_at])
        f_index = np.arange(v, dtype=np.int64)
    else:
        grids = force_grid(force_at, float(t[0]), k, base)[None]
        f_index = np.zeros(v, dtype=np.int64)
    pars = np.stack([pack_params(rig) for rig in rigs])
    every = max(1, int(record_every))
    n_rec = (k + every - 1) // every
    out = _allocate((v, n_rec))
    rest = np.zeros(v)
    if parallel:
        K.closed_loop_batch(code, pars, nsub, th, dth, uffs, index, grids, f_index, p0s, every,
                            *(out[key] for key in _OUT_ORDER), rest)
    else:
        for i in range(v):
            ri, fi = index[i], f_index[i]
            rest[i] = K.closed_loop(code, pars[i], nsub, th[ri], dth[ri], uffs[ri], grids[fi],
                                    p0s[ri], every, *(out[key][i] for key in _OUT_ORDER))
    out['t'][:] = t[::every]
    return SimResult(model=name, rest_residual=rest, **out)


def compile_kernels() -> None:
    """Compile (or load from numba's disk cache) every kernel of both models.

    ``make venv`` calls this once after installing, so that no test and no node compiles
    inside a timed loop on a fresh checkout (a cold compile takes tens of seconds).
    """
    from ccpr_ros.core.rig.config import load_rig
    from ccpr_ros.core.model.plants import warm_up
    rig = load_rig()
    p0 = np.array([rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2])
    t = np.arange(3) * rig.control.period
    theta = np.tile(kinematics.winch_angles(p0, rig), (3, 1))
    for model in ('paper', 'elastic'):
        warm_up(model, rig, release_compiler=False)  # more kernels compile next
        simulate(rig, model, t, theta, np.zeros_like(theta), None, None, p0)
        simulate_batch([rig, rig], model, t, theta, np.zeros_like(theta), None, None, p0)
    from ccpr_ros.core.motion._kernels import compile_all
    compile_all()  # teleoperation, fences and rope margins
    # The rope and motor check of a plan, so that trajectory_generator's first checked goal
    # does not wait for a compile (doc/performance.md, "Tracking a moving subject in real time")
    from ccpr_ros.core.motion import OnlinePlanner
    from ccpr_ros.core.motion.tension import TensionCheck
    planner = OnlinePlanner(rig.control.period, rig.trajectory, p0, check=TensionCheck(rig))
    planner.set_target(p0 + np.array([0.1, 0.0, 0.0]))
    planner.track(p0 + np.array([0.1, 0.01, 0.0]), 1.0, now=1.0)
    planner.track(p0 + np.array([0.1, 0.02, 0.0]), 1.05, now=1.05)
    from ccpr_ros.core.model import statics, workspace
    statics.wrench_feasibility(p0, np.array([0.0, 0.0, 49.0]), rig)
    workspace.map_slab(rig, p0[:1], p0[1:2], p0[2:], np.array([[0.0, 0.0, 49.0]]))
