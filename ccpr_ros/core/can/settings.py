# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CAN bus settings (``config/can_bus.yaml``): typed once, validated with clear errors.

The file is a ROS 2 parameter file, so the node declares :data:`CAN_PARAMETERS` as read-only
parameters and a ``--params-file`` overrides them; without ROS :func:`load_can_settings` reads it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ccpr_ros.core.can.cia402 import Mode, MODE_BY_NAME
from ccpr_ros.core.config import read_parameter_file
from ccpr_ros.core.errors import ConfigError

N_DRIVES = 4


@dataclasses.dataclass(frozen=True)
class CanParam:
    """One flat key of can_bus.yaml: kind is 'str', 'int', 'float', 'int_list' or 'float_list'."""

    key: str
    kind: str
    description: str
    low: float | None = None
    high: float | None = None
    length: int | None = None
    choices: tuple[str, ...] | None = None


CAN_PARAMETERS: tuple[CanParam, ...] = (
    CanParam('can.interface', 'str', 'python-can interface (socketcan, virtual, ...)'),
    CanParam('can.channel', 'str', 'CAN channel (can0; any name on virtual)'),
    CanParam('can.bitrate', 'int', 'bus bitrate [bit/s]', low=10_000, high=1_000_000),
    CanParam('can.node_ids', 'int_list', 'CANopen node ids of the drives of winch_1..4',
             low=1, high=127, length=N_DRIVES),
    CanParam('can.master_node_id', 'int', 'node id of the driver heartbeat', low=1, high=127),
    CanParam('can.mode', 'str', 'cyclic drive mode', choices=tuple(MODE_BY_NAME)),
    CanParam('can.drive_profile', 'str', "drive profile YAML; '' = shipped"),
    CanParam('can.max_bus_load', 'float', 'largest worst-case bus load allowed', low=0.01,
             high=1.0),
    CanParam('can.boot_timeout', 'float', 'boot-up wait per drive [s]', low=0.01),
    CanParam('can.sdo_timeout', 'float', 'SDO response timeout [s]', low=0.001),
    CanParam('can.command_timeout', 'float', 'command watchdog [s]', low=0.001),
    CanParam('can.realtime_priority', 'int', 'SCHED_FIFO priority of the driver\'s threads '
             '(0 = normal scheduling; the node warns and runs normally if the OS refuses)',
             low=0, high=99),
    CanParam('can.max_lost_tpdo', 'int', 'consecutive cycles without TPDO before a drive is lost',
             low=1, high=1000),
    CanParam('can.csv_position_gain', 'float', 'csv position correction gain [1/s]', low=0.0),
    CanParam('can.max_setpoint_jump', 'float', 'largest setpoint-to-winch gap at enable [rad]',
             low=0.0),
    CanParam('can.heartbeat.master_period', 'float', 'driver heartbeat period [s]', low=0.001,
             high=65.0),
    CanParam('can.heartbeat.drive_consumer_timeout', 'float',
             'drive-side timeout on the driver heartbeat [s]', low=0.001, high=65.0),
    CanParam('can.heartbeat.drive_period', 'float', 'drive heartbeat period [s]', low=0.001,
             high=65.0),
    CanParam('can.heartbeat.drive_timeout', 'float', 'driver-side timeout on drive heartbeats [s]',
             low=0.001),
    CanParam('can.units.counts_per_rev', 'int', 'encoder counts per motor revolution', low=1),
    CanParam('can.units.velocity_units_per_rps', 'float',
             'device velocity units per motor rev/s', low=1e-9),
    CanParam('can.units.rated_torque', 'float', 'motor rated torque [N m]', low=1e-9),
    CanParam('can.units.polarity', 'int_list', '+1 pays out, -1 winds in, per drive',
             low=-1, high=1, length=N_DRIVES),
    CanParam('can.limits.length_margin', 'float', 'rope length limit margin [m]', low=0.0),
    CanParam('can.limits.speed_factor', 'float', 'winch speed limit factor', low=0.0),
    CanParam('can.homing.position', 'float_list', 'carrier position at set_home [m]',
             length=3),
    CanParam('can.homing.file', 'str', "winch offsets file; '' = $ROS_HOME/ccpr_ros/..."),
)
CAN_SPEC_BY_KEY = {p.key: p for p in CAN_PARAMETERS}


@dataclasses.dataclass(frozen=True)
class CanSettings:
    """Typed can_bus.yaml. Times in s, ids as ints, device scale factors as numbers."""

    interface: str
    channel: str
    bitrate: int
    node_ids: tuple[int, ...]
    master_node_id: int
    mode: Mode
    drive_profile: str
    max_bus_load: float
    boot_timeout: float
    sdo_timeout: float
    command_timeout: float
    realtime_priority: int  # SCHED_FIFO priority, 0 = normal
    max_lost_tpdo: int
    csv_position_gain: float
    max_setpoint_jump: float
    master_heartbeat_period: float
    drive_consumer_timeout: float
    drive_heartbeat_period: float
    drive_heartbeat_timeout: float
    counts_per_rev: int
    velocity_units_per_rps: float
    rated_torque: float
    polarity: tuple[int, ...]
    length_margin: float
    speed_factor: float
    home_position: np.ndarray
    home_file: Path
    params: Mapping[str, Any]

    def replace(self, overrides: Mapping[str, Any]) -> CanSettings:
        """New settings with some flat keys changed (validated)."""
        merged = dict(self.params)
        for key in overrides:
            if key not in CAN_SPEC_BY_KEY:
                raise ConfigError(f'unknown CAN parameter {key!r}; valid: '
                                  f'{", ".join(sorted(CAN_SPEC_BY_KEY))}')
        merged.update(overrides)
        return settings_from_params(merged)


def check_can_value(key: str, value: Any) -> Any:
    """Validate one flat CAN key; return it in canonical type.

    :raises ConfigError: naming the key, the bad value and what is valid.
    """
    spec = CAN_SPEC_BY_KEY.get(key)
    if spec is None:
        raise ConfigError(f'unknown CAN parameter {key!r}; valid: '
                          f'{", ".join(sorted(CAN_SPEC_BY_KEY))}')

    def number(v: Any, name: str, integer: bool) -> float | int:
        ok = isinstance(v, (int, np.integer)) if integer else \
            isinstance(v, (int, float, np.integer, np.floating))
        if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
            raise ConfigError(f'{name} must be {"an integer" if integer else "a number"}, '
                              f'got {v!r}')
        if spec.low is not None and v < spec.low or spec.high is not None and v > spec.high:
            raise ConfigError(f'{name} must be in [{spec.low}, {spec.high}], got {v}')
        return int(v) if integer else float(v)

    if spec.kind == 'str':
        if not isinstance(value, str):
            raise ConfigError(f'{key} must be a string, got {value!r}')
        if spec.choices and value not in spec.choices:
            raise ConfigError(f'{key} must be one of {list(spec.choices)}, got {value!r}')
        return value
    if spec.kind in ('int', 'float'):
        return number(value, key, spec.kind == 'int')
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ConfigError(f'{key} must be a list, got {value!r}')
    if spec.length is not None and len(value) != spec.length:
        raise ConfigError(f'{key} must have {spec.length} elements, got {len(value)}')
    integer = spec.kind == 'int_list'
    return tuple(number(v, f'{key}[{i}]', integer) for i, v in enumerate(value))


def default_home_file() -> Path:
    """``$ROS_HOME/ccpr_ros/winch_home.yaml`` (``~/.ros`` when ROS_HOME is unset)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return Path(ros_home) / 'ccpr_ros' / 'winch_home.yaml'


def settings_from_params(params: Mapping[str, Any]) -> CanSettings:
    """Validate flat ``can.*`` keys and build :class:`CanSettings`.

    :raises ConfigError: for a missing, unknown or invalid key.
    """
    params = {k: v for k, v in params.items() if k.startswith('can.')}
    for key in params:
        if key not in CAN_SPEC_BY_KEY:
            raise ConfigError(f'unknown CAN parameter {key!r}; valid: '
                              f'{", ".join(sorted(CAN_SPEC_BY_KEY))}')
    missing = [p.key for p in CAN_PARAMETERS if p.key not in params]
    if missing:
        raise ConfigError(f'missing CAN parameter {missing[0]!r}')
    p = {k: check_can_value(k, v) for k, v in params.items()}
    if len(set(p['can.node_ids'])) != N_DRIVES:
        raise ConfigError(f"can.node_ids must be 4 different ids, got {list(p['can.node_ids'])}")
    if p['can.master_node_id'] in p['can.node_ids']:
        raise ConfigError(f"can.master_node_id = {p['can.master_node_id']} is also a drive id "
                          f"in can.node_ids {list(p['can.node_ids'])}")
    if any(v not in (-1, 1) for v in p['can.units.polarity']):
        raise ConfigError(f"can.units.polarity entries must be +1 or -1, got "
                          f"{list(p['can.units.polarity'])}")
    if p['can.heartbeat.drive_consumer_timeout'] <= p['can.heartbeat.master_period']:
        raise ConfigError('can.heartbeat.drive_consumer_timeout = '
                          f"{p['can.heartbeat.drive_consumer_timeout']} s must exceed "
                          f"can.heartbeat.master_period = {p['can.heartbeat.master_period']} s")
    if p['can.heartbeat.drive_timeout'] <= p['can.heartbeat.drive_period']:
        raise ConfigError(f"can.heartbeat.drive_timeout = {p['can.heartbeat.drive_timeout']} s "
                          f"must exceed can.heartbeat.drive_period = "
                          f"{p['can.heartbeat.drive_period']} s")
    home_file = Path(p['can.homing.file']).expanduser() if p['can.homing.file'] \
        else default_home_file()
    return CanSettings(
        interface=p['can.interface'], channel=p['can.channel'], bitrate=p['can.bitrate'],
        node_ids=p['can.node_ids'], master_node_id=p['can.master_node_id'],
        mode=MODE_BY_NAME[p['can.mode']], drive_profile=p['can.drive_profile'],
        max_bus_load=p['can.max_bus_load'], boot_timeout=p['can.boot_timeout'],
        sdo_timeout=p['can.sdo_timeout'], command_timeout=p['can.command_timeout'],
        realtime_priority=p['can.realtime_priority'],
        max_lost_tpdo=p['can.max_lost_tpdo'], csv_position_gain=p['can.csv_position_gain'],
        max_setpoint_jump=p['can.max_setpoint_jump'],
        master_heartbeat_period=p['can.heartbeat.master_period'],
        drive_consumer_timeout=p['can.heartbeat.drive_consumer_timeout'],
        drive_heartbeat_period=p['can.heartbeat.drive_period'],
        drive_heartbeat_timeout=p['can.heartbeat.drive_timeout'],
        counts_per_rev=p['can.units.counts_per_rev'],
        velocity_units_per_rps=p['can.units.velocity_units_per_rps'],
        rated_torque=p['can.units.rated_torque'], polarity=p['can.units.polarity'],
        length_margin=p['can.limits.length_margin'], speed_factor=p['can.limits.speed_factor'],
        home_position=np.array(p['can.homing.position'], dtype=float), home_file=home_file,
        params=p)


def default_can_bus_path() -> Path:
    """The shipped ``can_bus.yaml``."""
    from ccpr_ros.core.config import default_config_dir
    return default_config_dir() / 'can_bus.yaml'


def load_can_settings(path: str | Path | None = None,
                      overrides: Mapping[str, Any] | None = None) -> CanSettings:
    """Read can_bus.yaml (default: the shipped one), apply flat overrides, validate.

    :raises ConfigError: naming the bad key.
    """
    params = read_parameter_file(path if path is not None else default_can_bus_path())
    params = {k: v for k, v in params.items() if k.startswith('can.')}
    for key in overrides or {}:
        if key not in CAN_SPEC_BY_KEY:
            raise ConfigError(f'unknown CAN parameter {key!r}; valid: '
                              f'{", ".join(sorted(CAN_SPEC_BY_KEY))}')
    params.update(overrides or {})
    return settings_from_params(params)
