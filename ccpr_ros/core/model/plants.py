# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Plant models of the carrier and its four winches, chosen by name (:func:`make_plant`).

``paper``: the model as published. The states are the motor angles phi and rates (eq. 3 with
generalized coordinates theta_1..theta_4). The carrier position is recovered at every derivative
evaluation by least-squares forward kinematics from the rope lengths ``l_i = R theta_i``
(warm-started Gauss-Newton), ``p_dot = J+ phi_dot``; the rope forces are the projections
``F_nabla = C F`` with ``F = m (p_dd + a_cc) + P_p`` (eqs. 5, 6, 18), ``a_cc = [0, 0, g]``.
Substituting ``p_dd = J+ (phi_dd - J_dot p_dot)`` into eq. 19 gives the 4x4 system
(doc/model.md, "The paper model")::

    (G + m S R C J+) phi_dd = u - L phi_dot - S R C [m (a_cc - J+ J_dot p_dot) - f]

The disturbance ``f`` given to every plant is a force ON the carrier, in both models. F of eq. 5
is the force the ropes must supply, so a force f on the carrier enters as ``P_p = -f``: the
paper's published wind (added to F with a plus sign) is the force ``-P_p`` on the carrier, which
is how ``config/ccpr.yaml`` configures it (``disturbance.wind.axis: [-1, 0, 0]``). The
``rope_force`` of this model is F_i, the negative of a tension; ``slack`` flags ``F_i > 0`` (the
projection would need the rope to push). Nothing keeps the four angles consistent with one
carrier position: ``fk_residual`` reports the RMS length mismatch.

``elastic``: physically consistent (the paper's future work, "CPR-C"). States theta, theta_dot,
p, p_dot. Rope i has free length ``L_i = R theta_i`` and stretched length ``l_i = |p - A_i|``;
its tension is a unilateral spring-damper
``T_i = max(0, (EA / L_i)(l_i - L_i) + (c_A / L_i)(l_dot_i - R theta_dot_i))``, exactly 0 while
``l_i <= L_i`` (slack: no force, no damping push). Winch ``G theta_dd = u - L theta_dot + S R T``
(actuator.py sign convention); carrier ``m p_dd = -sum T_i u_i - m g e_z + P_w`` (the wind is a
force ON the carrier).

Integration: classical RK4 with the fixed step ``plant.step`` in numba kernels
(:mod:`ccpr_ros.core.model._kernels`). The step must keep ``|lambda|max h`` far inside RK4's
stability limit of 2.8 for the stiffest pole of the closed loop linearised at rest (PD of eq. 20
included): in the elastic model the carrier on the rope springs, stiffest where the ropes are
nearly horizontal; in the paper model, which has no rope spring, the PD loop. The poles and
their ``|lambda|max h`` at the default step: doc/model.md, "Integration".
``tests/core/model/test_plants.py`` halves the step along the paper's move (changes below
1e-7 m).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from ccpr_ros.core.model import _kernels as K
from ccpr_ros.core.model import kinematics, statics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.disturbance import half_step_grid
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.rig.memory import release_library_pages

PLANT_MODELS = ('paper', 'elastic')
MODEL_CODE = {'paper': K.PAPER, 'elastic': K.ELASTIC}


def pack_params(rig: Rig) -> np.ndarray:
    """The rig as the flat parameter vector of the compiled kernels (layout ``_kernels.I_*``)."""
    act = ActuatorModel.from_rig(rig)
    par = np.zeros(K.N_PAR)
    par[K.I_ANCHORS:K.I_ANCHORS + 12] = np.asarray(rig.anchors, dtype=float).reshape(12)
    par[K.I_R] = rig.winch_radius
    par[K.I_MASS] = rig.carrier_mass
    par[K.I_GRAV] = rig.gravity
    par[K.I_GV:K.I_GV + 4] = act.G
    par[K.I_LV:K.I_LV + 4] = act.L
    par[K.I_SV:K.I_SV + 4] = act.S
    par[K.I_EA] = rig.rope.axial_stiffness
    par[K.I_CA] = rig.rope.axial_damping
    par[K.I_UMAX] = act.voltage_limit
    par[K.I_RA] = act.resistance
    par[K.I_IMAX] = act.current_limit
    par[K.I_KEN] = act.emf
    par[K.I_KP:K.I_KP + 4] = rig.control.kp
    par[K.I_KD:K.I_KD + 4] = rig.control.kd
    par[K.I_H] = rig.plant.step
    return par


def check_model(name: str) -> int:
    """Kernel code of a plant model name.

    :raises ConfigError: for an unknown name, listing the valid ones.
    """
    if name not in MODEL_CODE:
        raise ConfigError(f'unknown plant model {name!r}; valid models: {list(PLANT_MODELS)}')
    return MODEL_CODE[name]


@dataclasses.dataclass(frozen=True)
class PlantState:
    """What a plant reports at one instant.

    :ivar t: plant time [s].
    :ivar theta: winch angles [rad] (4,).
    :ivar theta_dot: winch speeds [rad/s] (4,).
    :ivar position: carrier position [m] (3,) (``paper``: least-squares FK of theta).
    :ivar velocity: carrier velocity [m/s] (3,) (``paper``: ``J+ theta_dot``).
    :ivar rope_force: ``paper``: F_i of eq. 18 (negative of a tension); ``elastic``: tension
        [N] (4,), with the last applied voltage and the force at ``t``.
    :ivar slack: ``paper``: F_i > 0; ``elastic``: rope no longer than its free length (4,).
    :ivar winch_torque: electromagnetic torque at the drum for the last voltage [N m] (4,).
    :ivar fk_residual: ``paper``: RMS rope-length mismatch of the FK [m]; ``elastic``: 0.
    """

    t: float
    theta: np.ndarray
    theta_dot: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    rope_force: np.ndarray
    slack: np.ndarray
    winch_torque: np.ndarray
    fk_residual: float


class Plant:
    """One plant model with fixed-step RK4 (build with :func:`make_plant`).

    The voltage given to :meth:`step` is clipped to the drive's window first (a drive cannot
    exceed its supply); that is a no-op for voltages already saturated by the controller.

    :ivar hold_voltage: the voltages that hold the carrier at rest after :meth:`reset` [V].
    """

    name = ''

    def __init__(self, rig: Rig, locked_winches: bool = False) -> None:
        self.rig = rig
        self.actuator = ActuatorModel.from_rig(rig)
        self.par = pack_params(rig)
        self.model = MODEL_CODE[self.name]
        self.locked = bool(locked_winches)
        self.h = rig.plant.step
        n = K.N_STATE[self.model]
        self._y = np.zeros(n)
        self._guess = np.array([rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2])
        self._work = np.empty((5, n))
        self._ws = np.zeros(K.N_WORK)  # paper FK cache; zeroed whenever _guess is moved
        self._force = np.zeros(4)
        self._slack = np.zeros(4, dtype=bool)
        self._info = np.zeros(4)
        self._u = np.zeros(4)
        self._sat = np.zeros(4, dtype=bool)
        self._f = np.zeros(3)
        self._t = 0.0
        self.hold_voltage = np.zeros(4)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Plant time [s]."""
        return self._t

    @property
    def voltage(self) -> np.ndarray:
        """The voltages held now, after the drive's clipping [V] (4,)."""
        return self._u.copy()

    @property
    def y(self) -> np.ndarray:
        """A copy of the raw state vector (see :mod:`ccpr_ros.core.model._kernels`)."""
        return self._y.copy()

    @property
    def state(self) -> PlantState:
        """The current state and outputs (rope forces with the last voltage and force)."""
        dy = np.empty_like(self._y)
        guess = self._guess.copy()
        K.rates(self.model, self._y, self._u, self._f, self.par, self.locked, guess, dy,
                self._force, self._slack, self._info, np.zeros(K.N_WORK))
        theta = self._y[:4].copy()
        dtheta = self._y[4:8].copy()
        if self.model == K.PAPER:
            position, velocity, fkres = guess, self._info[:3].copy(), float(self._info[3])
        else:
            position, velocity, fkres = self._y[8:11].copy(), self._y[11:14].copy(), 0.0
        return PlantState(t=self._t, theta=theta, theta_dot=dtheta, position=position,
                          velocity=velocity, rope_force=self._force.copy(),
                          slack=self._slack.copy(),
                          winch_torque=self.actuator.winch_torque(self._u, dtheta),
                          fk_residual=fkres)

    def set_state(self, theta=None, theta_dot=None, position=None, velocity=None,
                  t: float | None = None) -> None:
        """Overwrite parts of the state (tests, initial conditions). ``paper`` takes only the
        winch states; its position follows from FK."""
        self._ws[:] = 0.0  # the FK cache no longer matches
        if theta is not None:
            self._y[:4] = np.asarray(theta, dtype=float)
        if theta_dot is not None:
            self._y[4:8] = np.asarray(theta_dot, dtype=float)
        if position is not None or velocity is not None:
            if self.model == K.PAPER:
                raise ConfigError('the paper plant has no carrier state: set theta instead')
            if position is not None:
                self._y[8:11] = np.asarray(position, dtype=float)
                self._guess[:] = self._y[8:11]
            if velocity is not None:
                self._y[11:14] = np.asarray(velocity, dtype=float)
        if t is not None:
            self._t = float(t)

    # ------------------------------------------------------------------ motion
    def reset(self, position, hold_voltage: bool = True, check: bool = True) -> np.ndarray:
        """Put the carrier at rest at ``position`` in static equilibrium, winches held.

        :param hold_voltage: if True, the held voltage becomes :attr:`hold_voltage`, so
            :meth:`step` with ``u=None`` keeps the carrier in place; else it is zero.
        :param check: refuse a position outside the goal workspace (:class:`WorkspaceError`).
        :returns: the holding voltages [V] (4,).
        """
        raise NotImplementedError

    def restore(self, position) -> None:
        """After a fault: the carrier at rest at ``position`` (its last valid one, which may lie
        outside the goal workspace), holding; the plant time goes on."""
        t = self._t
        self.reset(position, hold_voltage=True, check=False)
        self._t = t

    def step(self, u=None, duration: float | None = None,
             force: np.ndarray | Callable | None = None) -> PlantState:
        """Integrate ``duration`` (default one plant step) with ``u`` held (ZOH).

        :param u: voltages [V] (4,); ``None`` keeps the last ones.
        :param duration: a whole number of ``plant.step`` [s].
        :param force: external force: a (3,) array held, a callable t -> (3,) sampled at the
            RK4 stages, a :class:`~ccpr_ros.core.model.disturbance.Disturbance`, or None (zero).
        :raises ConfigError: if ``duration`` is not a whole number of steps.
        """
        n = 1 if duration is None else round(duration / self.h)
        if duration is not None and (n < 0 or abs(n * self.h - duration) > 1e-9 * self.h
                                     + 1e-12):
            raise ConfigError(f'duration {duration} s must be a whole number of plant steps '
                              f'({self.h} s)')
        if u is not None:
            u_in = np.ascontiguousarray(u, dtype=float).reshape(4)
            K.saturate(u_in, self._y[4:8], self.par, self._u, self._sat)
        grid = half_step_grid(force, self._t, self.h, n)
        if n > 0:
            K.integrate(self.model, self._y, self._u, grid, 0, n, self.par, self.locked,
                        self._guess, self._work, self._force, self._slack, self._info,
                        self._ws)
        self._t += n * self.h
        self._f = grid[-1].copy()
        return self.state


class PaperPlant(Plant):
    """The paper's model (eq. 19), see the module docstring."""

    name = 'paper'

    def reset(self, position, hold_voltage: bool = True, check: bool = True) -> np.ndarray:
        """``phi = IK(position)``, ``phi_dot = 0``; holding voltage ``S R F`` with
        ``F = C m a_cc`` (eq. 19 at rest)."""
        p = np.asarray(position, dtype=float).reshape(3)
        if check:
            kinematics.check_workspace(p, self.rig)
        self._y[:4] = kinematics.winch_angles(p, self.rig)
        self._y[4:8] = 0.0
        self._guess[:] = p
        self._ws[:] = 0.0
        self._t = 0.0
        self._f = np.zeros(3)
        rope = statics.paper_rope_forces(p, np.array([0.0, 0.0, self.rig.carrier_mass
                                                      * self.rig.gravity]), self.rig)
        self.hold_voltage = self.actuator.S * self.rig.winch_radius * rope
        self._u = self.hold_voltage.copy() if hold_voltage else np.zeros(4)
        return self.hold_voltage.copy()


class ElasticPlant(Plant):
    """The elastic-rope model, see the module docstring."""

    name = 'elastic'

    def reset(self, position, hold_voltage: bool = True, check: bool = True) -> np.ndarray:
        """Tensions ``T = tension_distribution(position, m g e_z)``; free lengths
        ``L_i = l_i / (1 + T_i / EA)`` so the stretched ropes meet at ``position``;
        holding voltage ``-S R T``."""
        p = np.asarray(position, dtype=float).reshape(3)
        if check:
            kinematics.check_workspace(p, self.rig)
        load = statics.required_rope_force(np.zeros(3), np.zeros(3), self.rig)
        tensions = statics.tension_distribution(p, load, self.rig).tensions
        lengths = kinematics.rope_lengths(p, self.rig.anchors)
        free = lengths / (1.0 + tensions / self.rig.rope.axial_stiffness)
        self._y[:4] = free / self.rig.winch_radius
        self._y[4:8] = 0.0
        self._y[8:11] = p
        self._y[11:14] = 0.0
        self._guess[:] = p
        self._t = 0.0
        self._f = np.zeros(3)
        self.hold_voltage = -self.actuator.S * self.rig.winch_radius * tensions
        self._u = self.hold_voltage.copy() if hold_voltage else np.zeros(4)
        return self.hold_voltage.copy()


_PLANTS = {'paper': PaperPlant, 'elastic': ElasticPlant}


def make_plant(name: str, rig: Rig, locked_winches: bool = False) -> Plant:
    """A plant by model name (``'paper'`` or ``'elastic'``).

    :param locked_winches: hold every winch still (theta_dot = 0), e.g. for energy tests.
    :raises ConfigError: for an unknown name, listing the valid ones.
    """
    check_model(name)
    return _PLANTS[name](rig, locked_winches=locked_winches)


def warm_up(name: str, rig: Rig, release_compiler: bool = True) -> None:
    """Load a model's compiled kernels before a real-time loop starts.

    The first step of a process loads the machine code from numba's disk cache (or compiles it
    on a fresh checkout); done inside a control loop that stalls it long enough to trip
    heartbeat and command watchdogs (how long: doc/performance.md, "Costs in the code"). This
    steps a throwaway plant once.

    :param release_compiler: then give back the LLVM pages that loading touched
        (:func:`ccpr_ros.core.rig.memory.release_library_pages`), for a process that only steps
        loaded kernels from now on; False where more kernels compile next.
    """
    plant = make_plant(name, rig)
    centre = np.array([rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2])
    plant.step(plant.reset(centre), rig.plant.step)
    plant.state  # noqa: B018 (the output kernels load too)
    if release_compiler:
        release_library_pages('libllvmlite')


# ---------------------------------------------------------------------- readable reference physics

def elastic_derivative_numpy(y: np.ndarray, u: np.ndarray, force: np.ndarray, rig: Rig,
                             locked: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The elastic model's derivative in plain numpy (the reference the kernels are tested
    against, and the right-hand side of the ``solve_ivp`` baseline).

    :returns: ``(y_dot, tensions)``.
    """
    act = ActuatorModel.from_rig(rig)
    r = rig.winch_radius
    theta, dtheta, p, v = y[:4], y[4:8], y[8:11], y[11:14]
    d = kinematics.rope_vectors(p, rig.anchors)
    length = np.linalg.norm(d, axis=-1)
    unit = d / length[:, None]
    free = r * theta
    taut = length > free
    stretch_rate = unit @ v - r * dtheta
    spring = rig.rope.axial_stiffness * (length - free) + rig.rope.axial_damping * stretch_rate
    tension = np.where(taut, np.maximum(spring / free, 0.0), 0.0)
    theta_dd = act.acceleration(u, dtheta, -r * tension)  # M = -T R (eq. 4, +theta pays out)
    acc = (-unit.T @ tension + force) / rig.carrier_mass - np.array([0.0, 0.0, rig.gravity])
    if locked:
        dtheta, theta_dd = np.zeros(4), np.zeros(4)
    return np.concatenate([dtheta, theta_dd, v, acc]), tension


def paper_derivative_numpy(y: np.ndarray, u: np.ndarray, force: np.ndarray, rig: Rig,
                           guess: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The paper model's derivative in plain numpy, the 4x4 system written out (eq. 19).

    :param force: external force on the carrier [N], shape (3,) (the paper's ``P_p = -force``).

    :returns: ``(y_dot, rope_forces F_nabla, position, fk_residual)``.
    """
    act = ActuatorModel.from_rig(rig)
    r, m = rig.winch_radius, rig.carrier_mass
    phi, dphi = y[:4], y[4:8]
    fk = kinematics.forward_kinematics(phi, rig, guess=guess)
    p = fk.position
    jac = kinematics.jacobian(p, rig)  # eqs. 1-2
    c = statics.projection_matrix(p, rig)  # eq. 18, C = R J
    jplus = np.linalg.pinv(jac)
    v = jplus @ dphi
    q = kinematics.jacobian_dot(p, v, rig) @ v
    a_cc = np.array([0.0, 0.0, rig.gravity])
    lhs = np.diag(act.G) + m * (act.S * r)[:, None] * (c @ jplus)
    rhs = u - act.L * dphi - act.S * r * (c @ (m * (a_cc - jplus @ q) - force))
    phi_dd = np.linalg.solve(lhs, rhs)
    p_dd = jplus @ (phi_dd - q)
    rope = c @ (m * (p_dd + a_cc) - force)  # eqs. 5, 6, 18 with P_p = -force
    return np.concatenate([dphi, phi_dd]), rope, p, float(fk.residual)
