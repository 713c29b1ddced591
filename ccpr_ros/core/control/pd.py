# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The paper's local PD law per winch (eq. 20), optional model feedforward, and saturation.

``u_i = K_lp,i (theta_i_ref - theta_i) + K_lv,i (theta_dot_i_ref - theta_dot_i)`` (eq. 20), on
the measured drum angle and speed, then clipped to the drive's voltage (and current) window.
The paper has no feedforward; ``control.feedforward: true`` adds
``u_ff = G theta_dd_ref + L theta_d_ref + S M_static`` (eq. 3 at the reference), where the load
torque is that of the rope forces the reference motion needs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ccpr_ros.core.model import kinematics, statics
from ccpr_ros.core.model.actuator import ActuatorModel
from ccpr_ros.core.rig.config import N_WINCHES, Rig
from ccpr_ros.core.rig.errors import ConfigError

FEEDFORWARD_MODELS = ('paper', 'elastic')


def check_gains(name: str, gains) -> np.ndarray:
    """Validate one gain vector: 4 finite, non-negative numbers (a scalar is broadcast).

    :raises ConfigError: naming the gain, the bad value and what is valid.
    """
    if np.isscalar(gains) and not isinstance(gains, (str, bytes)):
        gains = [gains] * N_WINCHES
    try:
        arr = np.array(gains, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f'{name} must be {N_WINCHES} non-negative numbers, got {gains!r}') \
            from None
    if arr.shape != (N_WINCHES,):
        raise ConfigError(f'{name} must have {N_WINCHES} elements (one per winch), got '
                          f'shape {arr.shape}: {gains!r}')
    for i, value in enumerate(arr):
        if not math.isfinite(value) or value < 0.0:
            raise ConfigError(f'{name}[{i}] must be a finite number >= 0, got {value}')
    return arr


@dataclasses.dataclass(frozen=True)
class PdController:
    """Eq. 20 for the four winches, with saturation.

    :ivar kp: K_lp [V/rad], shape (4,).
    :ivar kd: K_lv [V s/rad], shape (4,).
    :ivar actuator: limits used for saturation.
    :ivar use_feedforward: whether :meth:`command` adds the feedforward it is given
        (``control.feedforward``; False = the paper).
    """

    kp: np.ndarray
    kd: np.ndarray
    actuator: ActuatorModel
    use_feedforward: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kp', check_gains('kp', self.kp))
        object.__setattr__(self, 'kd', check_gains('kd', self.kd))

    @classmethod
    def from_rig(cls, rig: Rig) -> PdController:
        """Gains, limits and the feedforward switch from the rig."""
        return cls(kp=rig.control.kp, kd=rig.control.kd, actuator=ActuatorModel.from_rig(rig),
                   use_feedforward=rig.control.feedforward)

    def with_gains(self, kp=None, kd=None) -> PdController:
        """A copy with new gains (``None`` keeps the old ones), validated.

        :raises ConfigError: for a gain that is negative, not finite or not 4 long.
        """
        return dataclasses.replace(self, kp=self.kp if kp is None else kp,
                                   kd=self.kd if kd is None else kd)

    def with_feedforward(self, enabled: bool) -> PdController:
        """A copy with the feedforward switched on or off."""
        return dataclasses.replace(self, use_feedforward=bool(enabled))

    def pd(self, theta_ref, dtheta_ref, theta, dtheta) -> np.ndarray:
        """The bare PD voltage of eq. 20 (no feedforward, no saturation) [V]."""
        return self.kp * (np.asarray(theta_ref, dtype=float) - np.asarray(theta, dtype=float)) \
            + self.kd * (np.asarray(dtheta_ref, dtype=float) - np.asarray(dtheta, dtype=float))

    def command(self, theta_ref, dtheta_ref, theta, dtheta, feedforward=None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Voltages for the drives: eq. 20 (+ feedforward when enabled), then saturation.

        :param feedforward: u_ff [V] (4,), e.g. from :func:`feedforward_voltage`; added only
            when ``use_feedforward`` is True, so a caller may always pass it and the parameter
            decides.
        :returns: ``(u, saturated)``: the applied voltages (4,) and which winches were clipped.
        """
        u = self.pd(theta_ref, dtheta_ref, theta, dtheta)
        if feedforward is not None and self.use_feedforward:
            u = u + np.asarray(feedforward, dtype=float)
        return self.actuator.saturate(u, dtheta)


def static_load_torque(rig: Rig, p_ref: np.ndarray, a_ref: np.ndarray, model: str
                       ) -> np.ndarray:
    """Load torque M (eq. 4, +theta pays out) of the rope forces the reference motion needs.

    * ``paper``: ``M = R C m (p_dd_ref + g e_z)`` (eqs. 4, 6, 18, 19 without disturbance).
    * ``elastic``: ``M = -R T`` with T from :func:`statics.tension_distribution` for the force
      ``m (p_dd_ref + g e_z)``.

    Shapes ``(..., 3)`` in, ``(..., 4)`` out [N m].
    """
    if model not in FEEDFORWARD_MODELS:
        raise ConfigError(f'feedforward model must be one of {list(FEEDFORWARD_MODELS)}, got '
                          f'{model!r}')
    p_ref = np.asarray(p_ref, dtype=float)
    a_ref = np.broadcast_to(np.asarray(a_ref, dtype=float), p_ref.shape)
    load = statics.required_rope_force(a_ref, np.zeros(3), rig)
    if model == 'paper':
        return rig.winch_radius * statics.paper_rope_forces(p_ref, load, rig)
    flat_p = p_ref.reshape(-1, 3)
    flat_f = load.reshape(-1, 3)
    tensions = np.array([statics.tension_distribution(p, f, rig).tensions
                         for p, f in zip(flat_p, flat_f)])
    return -rig.winch_radius * tensions.reshape(p_ref.shape[:-1] + (N_WINCHES,))


def feedforward_voltage(rig: Rig, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray,
                        model: str = 'paper') -> np.ndarray:
    """Model feedforward ``u_ff = G theta_dd_ref + L theta_d_ref + S M_static`` [V].

    Eq. 3 evaluated on the reference: ``theta_d_ref = J v_ref`` (eq. 1),
    ``theta_dd_ref = J a_ref + J_dot v_ref``, and the load torque of
    :func:`static_load_torque` for the plant ``model``. Shapes ``(..., 3)`` -> ``(..., 4)``.
    """
    act = ActuatorModel.from_rig(rig)
    p_ref = np.asarray(p_ref, dtype=float)
    v_ref = np.broadcast_to(np.asarray(v_ref, dtype=float), p_ref.shape)
    a_ref = np.broadcast_to(np.asarray(a_ref, dtype=float), p_ref.shape)
    dtheta = kinematics.winch_rates(p_ref, v_ref, rig)
    ddtheta = kinematics.winch_accelerations(p_ref, v_ref, a_ref, rig)
    return act.voltage(ddtheta, dtheta, static_load_torque(rig, p_ref, a_ref, model))
