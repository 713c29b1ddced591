# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The rig configuration: read ``config/ccpr.yaml``, validate it, and type it once.

The YAML file is the one source of truth for every physical constant. It is written as a ROS 2
parameter file (``/**: ros__parameters:``) so the nodes read it unchanged; this module reads the
same file without ROS. Parameters are addressed by flat dotted keys (``motor.voltage_limit``),
which is also how ROS names nested parameters and how ``ccpr_scenario --set`` overrides them.

:data:`PARAMETERS` describes every key (type, unit, range, whether it may change at run time);
nodes build their ``ParameterDescriptor`` objects from it and :func:`rig_from_params` validates
with it, so a key is described and checked in exactly one place.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import sys
from typing import Any, Mapping

import numpy as np
import yaml

from ccpr_ros.core.model.region import Region
from ccpr_ros.core.rig.errors import ConfigError

N_WINCHES = 4
_WILDCARD = '/**'
_ANCHOR_TOL = 1e-9  # [m] anchors must sit on the box's top corners to this accuracy
MAX_KP = 2.0e4  # [V/rad] static bound of K_lp, above where the shipped rig's sampled loop goes
#                 unstable (doc/model.md, "Control (eq. 20)"); control.stability is the live one
MAX_KD = 200.0  # [V s/rad] static bound of K_lv, likewise above the shipped rig's unstable gains


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """How one flat parameter key is typed, described and bounded."""

    key: str
    kind: str  # 'float', 'int', 'bool', 'str', 'float_list', 'int_list', 'str_list'
    description: str
    low: float | None = None  # inclusive bounds for numbers and every element of number lists
    high: float | None = None
    length: int | None = None  # required length of a list
    positive: bool = False  # strictly > 0
    choices: tuple[str, ...] | None = None
    live: bool = False  # may change while a node runs (gains); everything else is read-only


def _f(key: str, description: str, low: float | None = None, high: float | None = None,
       positive: bool = False, live: bool = False) -> ParamSpec:
    return ParamSpec(key, 'float', description, low, high, positive=positive, live=live)


def _v(key: str, description: str, length: int, low: float | None = None,
       high: float | None = None, live: bool = False) -> ParamSpec:
    return ParamSpec(key, 'float_list', description, low, high, length=length, live=live)


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('joints', 'str_list', 'winch joint names, fixes the order of per-winch arrays',
              length=N_WINCHES),
    ParamSpec('cables', 'str_list', 'cable names, rope i is wound by winch i', length=N_WINCHES),
    ParamSpec('world_frame', 'str', 'fixed frame: z up, origin at the anchor of winch 4'),
    _v('geometry.box', 'box extent in x, y and depth below the anchor plane [m]', 3, low=0.0),
    *(_v(f'geometry.anchors.winch_{i}', f'anchor of rope {i} in world [m]', 3)
      for i in range(1, N_WINCHES + 1)),
    _f('workspace.margin', 'keep-out band inside the box walls and below z = 0 [m]', low=0.0),
    _f('workspace.anchor_clearance', 'least carrier distance to any anchor [m]', low=0.0),
    _f('winch.radius', 'drum radius R [m]', positive=True),
    _f('winch.inertia', 'drum inertia J_w [kg m^2]', low=0.0),
    _f('winch.friction', 'drum viscous friction b_w [N m s/rad]', low=0.0),
    _f('gear.harmonic_drive_ratio', 'Harmonic Drive reduction', positive=True),
    _f('gear.belt_ratio', 'belt reduction', positive=True),
    _f('carrier.mass', 'carrier mass m [kg]', positive=True),
    _f('gravity', 'gravitational acceleration [m/s^2]', low=0.0),
    _f('motor.armature_resistance', 'armature resistance R_a [ohm]', positive=True),
    _f('motor.torque_constant', 'torque constant k_t [N m/A]', positive=True),
    _f('motor.back_emf_constant', 'back-EMF constant k_e [V s/rad]', low=0.0),
    _f('motor.rotor_inertia', 'rotor inertia J_m [kg m^2]', positive=True),
    _f('motor.viscous_friction', 'motor viscous friction b_m [N m s/rad]', low=0.0),
    _f('motor.voltage_limit', 'voltage limit U_max [V]', positive=True),
    _f('motor.current_limit', 'drive current limit [A], 0 = none', low=0.0),
    _f('rope.axial_stiffness', 'rope EA [N]; stiffness EA/L', positive=True),
    _f('rope.axial_damping', 'rope damping per strain rate [N s]; c = value/L', low=0.0),
    _f('rope.tension_min', 'least rope tension to stay taut [N]', low=0.0),
    _f('rope.tension_max', 'most rope tension [N]', positive=True),
    _f('limits.max_speed', 'hard limit of the path speed [m/s]; trajectory.max_speed <= it',
       positive=True),
    _f('limits.max_acceleration', 'hard limit of the path acceleration [m/s^2]; '
       'trajectory.max_acceleration <= it', positive=True),
    _f('safety.envelope_margin', 'safety envelope: the box shrunk by this [m]', low=0.0),
    _f('safety.min_depth', 'safety envelope: least depth below the anchor plane [m]', low=0.0),
    _f('safety.anchor_clearance', 'safety envelope: least distance to any anchor [m]', low=0.0),
    ParamSpec('safety.keep_out', 'float_list',
              'keep-out boxes [m], 6 numbers each: x_min, y_min, z_min, x_max, y_max, z_max'),
    _f('safety.braking_deceleration', 'deceleration of the supervisor stop [m/s^2]',
       positive=True),
    _f('safety.braking_jerk', 'jerk of the supervisor stop [m/s^3]', positive=True),
    _f('safety.max_speed', 'carrier speed limit of the supervisor [m/s]', positive=True),
    _f('safety.slack_timeout', 'a rope slack this long trips the supervisor [s]', positive=True),
    _f('safety.max_disturbance', 'most force the disturbance topic may add [N]', low=0.0),
    _f('safety.enable_ramp', 'blend time from the supervisor hold to the controller [s]',
       low=0.0),
    _f('trajectory.max_speed', 'path speed limit [m/s], at most limits.max_speed',
       positive=True, live=True),
    _f('trajectory.max_acceleration', 'path acceleration limit [m/s^2], at most '
       'limits.max_acceleration', positive=True, live=True),
    _f('trajectory.max_jerk', 'jerk limit [m/s^3], 0 = unlimited (trapezoid)', low=0.0,
       high=1.0e4, live=True),
    _f('trajectory.teleop_jerk', 'jerk limit of teleoperation (cmd_vel) [m/s^3], 0 = '
       'unlimited', low=0.0, high=1.0e4, live=True),
    _f('trajectory.elastic_jerk', 'jerk limit of rope-checked goal and path plans when '
       'plant.model is elastic [m/s^3] (an acceleration step rings the ropes), 0 = max_jerk',
       low=0.0, high=1.0e4),
    _f('trajectory.goal_tolerance', 'distance at which a goal counts as reached [m]',
       positive=True, high=0.05, live=True),
    _f('trajectory.tension_margin', 'planning floor above rope.tension_min [N]: every plan '
       'keeps the ropes this much tauter, for what a quasi-static check leaves out (the swing '
       'of an elastic carrier, tracking errors)', low=0.0),
    ParamSpec('trajectory.max_path_waypoints', 'int', 'most waypoints a carrier_path may have '
              '(each is checked like a goal before the path is taken; a longer one is refused)',
              low=2, high=100_000),
    _f('control.rate_hz', 'control rate [Hz]', positive=True),
    ParamSpec('control.command_interface', 'str', 'quantity in motor_commands.effort',
              choices=('voltage',)),
    # Static bounds: beyond them the winch loop alone is unstable at any usual rate; the exact
    # stable set for the rig and rate is checked by control.check_gain_stability.
    _v('control.kp', 'K_lp of eq. 20 per winch [V/rad]', N_WINCHES, low=0.0, high=MAX_KP,
       live=True),
    _v('control.kd', 'K_lv of eq. 20 per winch [V s/rad]', N_WINCHES, low=0.0, high=MAX_KD,
       live=True),
    ParamSpec('control.feedforward', 'bool', 'add model feedforward to the PD law', live=True),
    ParamSpec('plant.model', 'str', 'plant model', choices=('paper', 'elastic')),
    _f('plant.step', 'fixed integration step [s]', positive=True),
    ParamSpec('disturbance.wind.enabled', 'bool', 'apply the configured wind'),
    ParamSpec('disturbance.wind.amplitudes', 'float_list', 'wind sine amplitudes [N]'),
    ParamSpec('disturbance.wind.frequencies', 'float_list', 'wind sine frequencies [Hz]', low=0.0),
    ParamSpec('disturbance.wind.phases', 'float_list', 'wind sine phases [rad]'),
    _v('disturbance.wind.axis', 'wind force on the carrier: direction in world (normalised)', 3),
    ParamSpec('disturbance.csv', 'str', "time series t,fx,fy,fz [s, N]; '' = none"),
    ParamSpec('camera.frame', 'str', 'TF frame of the camera (x forward), on the pan-tilt head'),
    _v('camera.mount', 'pan-tilt head base in the carrier frame: x, y, z [m], roll, pitch, '
       'yaw [rad]', 6),
    _v('camera.pan_limits', 'pan range of the head [rad]: min, max', 2),
    _v('camera.tilt_limits', 'tilt range of the head [rad]: min, max (+ looks down)', 2),
)
SPEC_BY_KEY: dict[str, ParamSpec] = {spec.key: spec for spec in PARAMETERS}


@dataclasses.dataclass(frozen=True)
class MotorParams:
    """DC motor constants and drive limits (doc/model.md, "Actuator")."""

    armature_resistance: float
    torque_constant: float
    back_emf_constant: float
    rotor_inertia: float
    viscous_friction: float
    voltage_limit: float
    current_limit: float  # 0 = no current limit


@dataclasses.dataclass(frozen=True)
class RopeParams:
    """Elastic rope constants and the tension bounds used by statics."""

    axial_stiffness: float
    axial_damping: float
    tension_min: float
    tension_max: float


@dataclasses.dataclass(frozen=True)
class TrajectoryLimits:
    """Cartesian path limits of the carrier."""

    max_speed: float
    max_acceleration: float
    max_jerk: float  # 0 = unlimited
    goal_tolerance: float
    tension_margin: float = 0.0  # [N] planning floor above rope.tension_min (tension.py)
    teleop_jerk: float = 0.0  # [m/s^3] jerk limit of teleoperation, 0 = unlimited (teleop.py)
    elastic_jerk: float = 0.0  # [m/s^3] of checked goal plans, elastic plant (tension.py)
    max_path_waypoints: int = 1000  # most waypoints of a carrier_path (goal_session.py)


@dataclasses.dataclass(frozen=True)
class MotionLimits:
    """Hard limits of the carrier's path motion (the live trajectory limits stay within)."""

    max_speed: float
    max_acceleration: float


@dataclasses.dataclass(frozen=True)
class SafetyParams:
    """Settings of the safety supervisor (:mod:`ccpr_ros.core.safety.supervisor`).

    :ivar keep_out: keep-out boxes, shape (K, 2, 3): ``[k, 0]`` the low corner, ``[k, 1]``
        the high corner [m].
    """

    envelope_margin: float
    min_depth: float
    anchor_clearance: float
    keep_out: np.ndarray
    braking_deceleration: float
    braking_jerk: float
    max_speed: float
    slack_timeout: float
    max_disturbance: float
    enable_ramp: float


@dataclasses.dataclass(frozen=True)
class ControlParams:
    """PD law of eq. 20 and its rate."""

    rate_hz: float
    command_interface: str
    kp: np.ndarray  # (4,) [V/rad]
    kd: np.ndarray  # (4,) [V s/rad]
    feedforward: bool

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate_hz


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Which plant model and its fixed step."""

    model: str
    step: float


@dataclasses.dataclass(frozen=True)
class DisturbanceParams:
    """Configured external force on the carrier: a sum of sines along an axis, or a CSV."""

    wind_enabled: bool
    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    axis: np.ndarray  # (3,), unit length
    csv: str


@dataclasses.dataclass(frozen=True)
class CameraParams:
    """The camera on its pan-tilt head (look-at and TF)."""

    frame: str
    mount: np.ndarray  # (6,): x, y, z [m], roll, pitch, yaw [rad] of the head in the carrier
    pan_limits: np.ndarray  # (2,) [rad]
    tilt_limits: np.ndarray  # (2,) [rad]


@dataclasses.dataclass(frozen=True)
class Rig:
    """Every constant of the rig, validated. Build with :func:`rig_from_params` or
    :func:`load_rig`."""

    joints: tuple[str, ...]
    cables: tuple[str, ...]
    world_frame: str
    box: np.ndarray  # (3,) [m]
    anchors: np.ndarray  # (4, 3) [m], row i = anchor of rope i+1
    workspace_margin: float
    anchor_clearance: float
    winch_radius: float
    winch_inertia: float
    winch_friction: float
    harmonic_drive_ratio: float
    belt_ratio: float
    carrier_mass: float
    gravity: float
    motor: MotorParams
    rope: RopeParams
    limits: MotionLimits
    safety: SafetyParams
    trajectory: TrajectoryLimits
    control: ControlParams
    plant: PlantParams
    disturbance: DisturbanceParams
    camera: CameraParams
    params: Mapping[str, Any]  # the flat, validated parameters this rig was built from
    presets: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)  # name -> (3,)

    @property
    def gear_ratio(self) -> float:
        """Total reduction N between motor shaft and winch (Harmonic Drive x belt)."""
        return self.harmonic_drive_ratio * self.belt_ratio

    def replace(self, overrides: Mapping[str, Any]) -> Rig:
        """Return a new rig with some flat keys changed (validated like a fresh file).

        :raises ConfigError: for an unknown key or a bad value.
        """
        merged = dict(self.params)
        merged.update({PRESETS + name: point for name, point in self.presets.items()})
        for key, value in overrides.items():
            if key not in SPEC_BY_KEY:
                raise ConfigError(f'unknown parameter {key!r}; valid keys: {_key_list()}')
            merged[key] = value
        return rig_from_params(merged)


def _key_list() -> str:
    return ', '.join(sorted(SPEC_BY_KEY))


def default_config_dir() -> Path:
    """Folder holding ``ccpr.yaml``: the source tree (editable install) or ``share/ccpr_ros``."""
    source = Path(__file__).resolve().parents[3] / 'config'
    if (source / 'ccpr.yaml').is_file():
        return source
    for prefix in (Path(sys.prefix), *(Path(p) for p in _ament_prefixes())):
        candidate = prefix / 'share' / 'ccpr_ros' / 'config'
        if (candidate / 'ccpr.yaml').is_file():
            return candidate
    raise ConfigError(f'cannot find ccpr.yaml in {source} or any share/ccpr_ros/config')


def _ament_prefixes() -> list[str]:
    import os
    return [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def default_config_path() -> Path:
    """Path of the shipped ``ccpr.yaml``."""
    return default_config_dir() / 'ccpr.yaml'


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings to dotted keys, as ROS names nested parameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def read_parameter_file(path: str | Path) -> dict[str, Any]:
    """Read the ``/**`` section of a ROS 2 parameter file as flat dotted keys.

    :raises ConfigError: if the file cannot be read (not a regular text file, over
        :data:`ccpr_ros.core.rig.files.MAX_YAML_BYTES`, not YAML) or has no ``/**: ros__parameters``
        section.
    """
    from ccpr_ros.core.rig.files import load_yaml_file
    path = Path(path)
    document = load_yaml_file(path, 'parameter file')
    try:
        section = document[_WILDCARD]['ros__parameters']
    except (TypeError, KeyError) as exc:
        raise ConfigError(f"{path} has no '/**: ros__parameters:' section") from exc
    return flatten(section)


def _check_float(spec: ParamSpec, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigError(f'{key} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f'{key} must be finite, got {value}')
    if spec.positive and value <= 0.0:
        raise ConfigError(f'{key} must be > 0, got {value}')
    if spec.low is not None and value < spec.low:
        raise ConfigError(f'{key} must be >= {spec.low}, got {value}')
    if spec.high is not None and value > spec.high:
        raise ConfigError(f'{key} must be <= {spec.high}, got {value}')
    return value


def _check_int(spec: ParamSpec, key: str, value: Any) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f'{key} must be an integer, got {value!r}')
    if spec.low is not None and value < spec.low:
        raise ConfigError(f'{key} must be >= {spec.low:g}, got {value}')
    if spec.high is not None and value > spec.high:
        raise ConfigError(f'{key} must be <= {spec.high:g}, got {value}')
    return int(value)


def check_value(key: str, value: Any) -> Any:
    """Validate one flat parameter against :data:`PARAMETERS`; return it in its canonical type.

    Used by the rig loader and by nodes when a parameter changes at run time, so a bad value is
    refused the same way everywhere. A scalar given for a per-winch list is used for all four.

    :raises ConfigError: naming the key, the bad value and what would be valid.
    """
    spec = SPEC_BY_KEY.get(key)
    if spec is None:
        raise ConfigError(f'unknown parameter {key!r}; valid keys: {_key_list()}')
    return check_spec_value(spec, value)


def check_spec_value(spec: ParamSpec, value: Any) -> Any:
    """Validate a value against a :class:`ParamSpec` (of the rig or of a node's own table).

    :raises ConfigError: naming the key, the bad value and what would be valid.
    """
    key = spec.key
    if spec.kind == 'float':
        return _check_float(spec, key, value)
    if spec.kind == 'int':
        return _check_int(spec, key, value)
    if spec.kind == 'bool':
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f'{key} must be true or false, got {value!r}')
        return bool(value)
    if spec.kind == 'str':
        if not isinstance(value, str):
            raise ConfigError(f'{key} must be a string, got {value!r}')
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f'{key} must be one of {list(spec.choices)}, got {value!r}')
        return value
    if spec.kind == 'float_list':
        if isinstance(value, (int, float)) and not isinstance(value, bool) \
                and spec.length == N_WINCHES:
            value = [value] * N_WINCHES  # one value for every winch
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise ConfigError(f'{key} must be a list of numbers, got {value!r}')
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError(f'{key} must have {spec.length} elements, got {len(value)}')
        elem = dataclasses.replace(spec, kind='float')
        return np.array([_check_float(elem, f'{key}[{i}]', v) for i, v in enumerate(value)])
    if spec.kind == 'int_list':
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise ConfigError(f'{key} must be a list of integers, got {value!r}')
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError(f'{key} must have {spec.length} elements, got {len(value)}')
        return tuple(_check_int(spec, f'{key}[{i}]', v) for i, v in enumerate(value))
    if spec.kind == 'str_list':
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f'{key} must be a list of strings, got {value!r}')
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError(f'{key} must have {spec.length} names, got {len(value)}')
        if len(set(value)) != len(value):
            raise ConfigError(f'{key} must not repeat a name, got {list(value)}')
        return tuple(value)
    raise ConfigError(f'{key}: unsupported parameter kind {spec.kind!r}')


def _check_anchors(box: np.ndarray, anchors: np.ndarray) -> None:
    """The anchors must be the four top corners of the box (doc/design.md, "Frames")."""
    a, b, _ = box
    corners = {(0.0, 0.0), (a, 0.0), (a, b), (0.0, b)}
    for i, anchor in enumerate(anchors, start=1):
        key = f'geometry.anchors.winch_{i}'
        if abs(anchor[2]) > _ANCHOR_TOL:
            raise ConfigError(f'{key} must lie in the anchor plane z = 0, got z = {anchor[2]}')
        match = [c for c in corners
                 if abs(anchor[0] - c[0]) <= _ANCHOR_TOL and abs(anchor[1] - c[1]) <= _ANCHOR_TOL]
        if not match:
            raise ConfigError(
                f'{key} = {anchor.tolist()} is not a top corner of the box {box.tolist()}; '
                f'the four anchors must span the box: one at each of '
                f'{sorted(list(c) + [0.0] for c in corners)}')
        corners.discard(match[0])


def _check_safety(p: Mapping[str, Any], box: np.ndarray) -> np.ndarray:
    """Cross-checks of the limits and the safety envelope; returns the keep-out boxes (K, 2, 3).

    The goal workspace must lie strictly inside the safety envelope (a goal on the envelope's
    boundary would trip the supervisor with the first millimetre of tracking error), the live
    trajectory limits within the hard limits, and the supervisor's speed limit and braking above
    what the planner may command.
    """
    pairs = (('safety.envelope_margin', 'workspace.margin'),
             ('safety.min_depth', 'workspace.margin'),
             ('safety.anchor_clearance', 'workspace.anchor_clearance'))
    for inner, outer in pairs:
        if p[inner] >= p[outer]:
            raise ConfigError(f'{inner} = {p[inner]} must be less than {outer} = {p[outer]}: '
                              f'the goal workspace must lie inside the safety envelope')
    for key in ('max_speed', 'max_acceleration'):
        if p[f'trajectory.{key}'] > p[f'limits.{key}']:
            raise ConfigError(f"trajectory.{key} = {p[f'trajectory.{key}']} must be <= "
                              f"limits.{key} = {p[f'limits.{key}']}")
    if p['safety.max_speed'] <= p['limits.max_speed']:
        raise ConfigError(f"safety.max_speed = {p['safety.max_speed']} must be above "
                          f"limits.max_speed = {p['limits.max_speed']}")
    if p['safety.braking_deceleration'] < p['limits.max_acceleration']:
        raise ConfigError(f"safety.braking_deceleration = {p['safety.braking_deceleration']} "
                          f"must be >= limits.max_acceleration = {p['limits.max_acceleration']} "
                          f'(else a planned stop near the envelope looks like a breach)')
    flat = p['safety.keep_out']
    if len(flat) % 6:
        raise ConfigError(f'safety.keep_out must hold 6 numbers per box (x_min, y_min, z_min, '
                          f'x_max, y_max, z_max), got {len(flat)} numbers')
    boxes = np.asarray(flat, dtype=float).reshape(-1, 2, 3)
    for k, (low, high) in enumerate(boxes):
        if np.any(low >= high):
            raise ConfigError(f'safety.keep_out box {k} = {boxes[k].reshape(6).tolist()}: each '
                              f'minimum must be below its maximum')
    return boxes


def rig_from_params(params: Mapping[str, Any]) -> Rig:
    """Validate flat parameters and build the typed :class:`Rig`.

    :param params: every key of :data:`PARAMETERS` (extra keys are refused), and any named
        goals ``presets.NAME``.
    :raises ConfigError: naming the first missing, unknown or invalid key.
    """
    presets = {k[len(PRESETS):]: v for k, v in params.items() if k.startswith(PRESETS)}
    params = {k: v for k, v in params.items() if not k.startswith(PRESETS)}
    rig = _rig_from_params(params)
    return dataclasses.replace(rig, presets=check_presets(presets, rig)) if presets else rig


def _rig_from_params(params: Mapping[str, Any]) -> Rig:
    unknown = sorted(set(params) - set(SPEC_BY_KEY))
    if unknown:
        raise ConfigError(f'unknown parameter {unknown[0]!r}; valid keys: {_key_list()}')
    missing = [spec.key for spec in PARAMETERS if spec.key not in params]
    if missing:
        raise ConfigError(f'missing parameter {missing[0]!r}')
    p = {key: check_value(key, params[key]) for key in SPEC_BY_KEY}

    box = p['geometry.box']
    if np.any(box <= 0.0):
        raise ConfigError(f'geometry.box must be positive in every axis, got {box.tolist()}')
    anchors = np.array([p[f'geometry.anchors.winch_{i}'] for i in range(1, N_WINCHES + 1)])
    _check_anchors(box, anchors)
    if 2 * p['workspace.margin'] >= min(box[0], box[1]) or p['workspace.margin'] >= box[2]:
        raise ConfigError(f"workspace.margin = {p['workspace.margin']} leaves no workspace "
                          f'in the box {box.tolist()}')
    if p['rope.tension_min'] >= p['rope.tension_max']:
        raise ConfigError(f"rope.tension_min = {p['rope.tension_min']} must be below "
                          f"rope.tension_max = {p['rope.tension_max']}")
    if p['rope.tension_min'] + p['trajectory.tension_margin'] >= p['rope.tension_max']:
        raise ConfigError(f"trajectory.tension_margin = {p['trajectory.tension_margin']} leaves "
                          f"no tensions between rope.tension_min = {p['rope.tension_min']} + "
                          f"it and rope.tension_max = {p['rope.tension_max']}")
    keep_out = _check_safety(p, box)
    for key in ('camera.pan_limits', 'camera.tilt_limits'):
        if p[key][0] >= p[key][1]:
            raise ConfigError(f'{key} = {p[key].tolist()} must be [min, max] with min < max')
    n_sines = len(p['disturbance.wind.amplitudes'])
    for key in ('disturbance.wind.frequencies', 'disturbance.wind.phases'):
        if len(p[key]) != n_sines:
            raise ConfigError(f'{key} must have as many elements as disturbance.wind.amplitudes '
                              f'({n_sines}), got {len(p[key])}')
    axis = p['disturbance.wind.axis']
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        raise ConfigError('disturbance.wind.axis must not be the zero vector')
    period = 1.0 / p['control.rate_hz']
    steps = period / p['plant.step']
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(f"plant.step = {p['plant.step']} must divide the control period "
                          f'{period} s (1/control.rate_hz) into whole steps')
    if p['disturbance.csv'] and not Path(p['disturbance.csv']).is_file():
        raise ConfigError(f"disturbance.csv = {p['disturbance.csv']!r} is not a file")

    return Rig(
        joints=p['joints'], cables=p['cables'], world_frame=p['world_frame'],
        box=box, anchors=anchors,
        workspace_margin=p['workspace.margin'], anchor_clearance=p['workspace.anchor_clearance'],
        winch_radius=p['winch.radius'], winch_inertia=p['winch.inertia'],
        winch_friction=p['winch.friction'],
        harmonic_drive_ratio=p['gear.harmonic_drive_ratio'], belt_ratio=p['gear.belt_ratio'],
        carrier_mass=p['carrier.mass'], gravity=p['gravity'],
        motor=MotorParams(
            armature_resistance=p['motor.armature_resistance'],
            torque_constant=p['motor.torque_constant'],
            back_emf_constant=p['motor.back_emf_constant'],
            rotor_inertia=p['motor.rotor_inertia'],
            viscous_friction=p['motor.viscous_friction'],
            voltage_limit=p['motor.voltage_limit'], current_limit=p['motor.current_limit']),
        rope=RopeParams(
            axial_stiffness=p['rope.axial_stiffness'], axial_damping=p['rope.axial_damping'],
            tension_min=p['rope.tension_min'], tension_max=p['rope.tension_max']),
        limits=MotionLimits(max_speed=p['limits.max_speed'],
                            max_acceleration=p['limits.max_acceleration']),
        safety=SafetyParams(
            envelope_margin=p['safety.envelope_margin'], min_depth=p['safety.min_depth'],
            anchor_clearance=p['safety.anchor_clearance'], keep_out=keep_out,
            braking_deceleration=p['safety.braking_deceleration'],
            braking_jerk=p['safety.braking_jerk'],
            max_speed=p['safety.max_speed'], slack_timeout=p['safety.slack_timeout'],
            max_disturbance=p['safety.max_disturbance'], enable_ramp=p['safety.enable_ramp']),
        trajectory=TrajectoryLimits(
            max_speed=p['trajectory.max_speed'],
            max_acceleration=p['trajectory.max_acceleration'],
            max_jerk=p['trajectory.max_jerk'], goal_tolerance=p['trajectory.goal_tolerance'],
            tension_margin=p['trajectory.tension_margin'],
            teleop_jerk=p['trajectory.teleop_jerk'],
            elastic_jerk=p['trajectory.elastic_jerk'],
            max_path_waypoints=p['trajectory.max_path_waypoints']),
        control=ControlParams(
            rate_hz=p['control.rate_hz'], command_interface=p['control.command_interface'],
            kp=p['control.kp'], kd=p['control.kd'], feedforward=p['control.feedforward']),
        plant=PlantParams(model=p['plant.model'], step=p['plant.step']),
        disturbance=DisturbanceParams(
            wind_enabled=p['disturbance.wind.enabled'],
            amplitudes=p['disturbance.wind.amplitudes'],
            frequencies=p['disturbance.wind.frequencies'],
            phases=p['disturbance.wind.phases'], axis=axis / norm, csv=p['disturbance.csv']),
        camera=CameraParams(frame=p['camera.frame'], mount=p['camera.mount'],
                            pan_limits=p['camera.pan_limits'],
                            tilt_limits=p['camera.tilt_limits']),
        params=p,
    )


def load_rig(path: str | Path | None = None,
             overrides: Mapping[str, Any] | None = None) -> Rig:
    """Read a parameter file (default: the shipped ``ccpr.yaml``), apply overrides, validate.

    :raises ConfigError: naming the bad key.
    """
    params = read_parameter_file(path if path is not None else default_config_path())
    known = {k: v for k, v in params.items() if k in SPEC_BY_KEY or k.startswith(PRESETS)}
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise ConfigError(f'unknown parameter {unknown[0]!r} in {path}; '
                          f'valid keys: {_key_list()}')
    known.update(overrides or {})
    return rig_from_params(known)


PRESETS = 'presets.'  # `presets: {NAME: [x, y, z]}` in the /** section: named carrier goals


def check_presets(presets: Mapping[str, Any], rig: Rig) -> dict[str, np.ndarray]:
    """Validate named goals (``presets.NAME: [x, y, z]`` [m]): 3 finite numbers inside the
    goal workspace each.

    :raises ConfigError: naming the preset, the bad value and what would be valid.
    """
    checked = {}
    for name, value in presets.items():
        spec = ParamSpec(PRESETS + name, 'float_list', 'named goal', length=3)
        point = check_spec_value(spec, value)
        reason = Region.goal_workspace(rig).violation(point.tolist())
        if reason is not None:
            raise ConfigError(f'{PRESETS}{name} = {point.tolist()} is outside the goal '
                              f'workspace: {reason}')
        checked[name] = point
    return checked


def parse_value(key: str, text: str) -> Any:
    """Parse a ``--set key=value`` string with YAML rules, then validate it.

    :raises ConfigError: for an unknown key or a bad value.
    """
    if key not in SPEC_BY_KEY:
        raise ConfigError(f'unknown parameter {key!r}; valid keys: {_key_list()}')
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{key}: cannot parse {text!r}: {exc}') from exc
    if SPEC_BY_KEY[key].kind == 'str' and value is None:
        value = ''
    return check_value(key, value)
