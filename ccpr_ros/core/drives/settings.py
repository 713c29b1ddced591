# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CAN bus settings (``config/can_bus.yaml``): typed once, validated with clear errors.

The file is a ROS 2 parameter file. Its keys are described in :data:`CAN_PARAMETERS`, a table of
:class:`~ccpr_ros.core.rig.config.ParamSpec` like every other parameter table of the project: the
nodes declare them from it (read-only) and :func:`settings_from_params` checks them with
:func:`~ccpr_ros.core.rig.config.check_spec_value`; without ROS :func:`load_can_settings` reads the
file.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ccpr_ros.core.drives.cia402 import Mode, MODE_BY_NAME
from ccpr_ros.core.rig.config import check_spec_value, ParamSpec, read_parameter_file
from ccpr_ros.core.rig.errors import ConfigError

N_DRIVES = 4
ENCODERS = ('incremental', 'absolute')


def _p(key: str, kind: str, description: str, **bounds: Any) -> ParamSpec:
    return ParamSpec(key, kind, description, **bounds)


CAN_PARAMETERS: tuple[ParamSpec, ...] = (
    _p('can.interface', 'str', 'python-can interface (socketcan; virtual or udp_multicast for '
       'emulated drives)'),
    _p('can.channel', 'str', 'CAN channel (can0; any name on virtual; a multicast group on '
       'udp_multicast)'),
    _p('can.bitrate', 'int', 'bus bitrate [bit/s]', low=10_000, high=1_000_000),
    _p('can.node_ids', 'int_list', 'CANopen node ids of the drives of winch_1..4', low=1,
       high=127, length=N_DRIVES),
    _p('can.master_node_id', 'int', 'node id of the driver heartbeat', low=1, high=127),
    _p('can.mode', 'str', 'cyclic drive mode', choices=tuple(MODE_BY_NAME)),
    _p('can.drive_profile', 'str', "drive profile YAML; '' = shipped"),
    _p('can.max_bus_load', 'float', 'largest worst-case bus load allowed', low=0.01, high=1.0),
    _p('can.boot_timeout', 'float', 'boot-up wait after the NMT reset [s]', low=0.01),
    _p('can.sdo_timeout', 'float', 'SDO response timeout [s]', positive=True),
    _p('can.sdo_retries', 'int', 'SDO requests repeated this often after a timeout', low=0,
       high=10),
    _p('can.command_timeout', 'float', 'command watchdog [s]', positive=True),
    _p('can.lockstep_timeout', 'float', 'lockstep (emulated drives only): wall time without an '
       'answer from a peer (controller, drives, driver) that counts as a dead peer [s]',
       positive=True),
    _p('can.realtime_priority', 'int', "SCHED_FIFO priority of the driver's threads (0 = normal "
       'scheduling; the node warns and runs normally if the OS refuses)', low=0, high=99),
    _p('can.tf_rate_hz', 'float', 'world -> carrier (forward kinematics) on /tf per second '
       '[Hz] (0 = every cycle); carrier -> camera_mount goes once on /tf_static', low=0.0),
    _p('can.max_lost_tpdo', 'int', 'consecutive cycles without TPDO before a drive is lost',
       low=1, high=1000),
    _p('can.csv_position_gain', 'float', 'csv position correction gain [1/s]', low=0.0),
    _p('can.max_setpoint_jump', 'float', 'csp/csv: refuse to enable with winch_setpoint '
       'farther than this from the winch [rad]', low=0.0),
    _p('can.heartbeat.master_period', 'float', 'driver heartbeat period [s]', low=0.001,
       high=65.0),
    _p('can.heartbeat.drive_consumer_timeout', 'float',
       'drive-side timeout on the driver heartbeat [s]', low=0.001, high=65.0),
    _p('can.heartbeat.drive_period', 'float', 'drive heartbeat period [s]', low=0.001,
       high=65.0),
    _p('can.heartbeat.drive_timeout', 'float', 'driver-side timeout on drive heartbeats [s]',
       low=0.001),
    _p('can.failsafe.abort_connection_option', 'int', 'drive reaction to a lost driver '
       '(0x6007): 1 fault, 2 disable voltage, 3 quick stop', low=1, high=3),
    _p('can.failsafe.communication_error', 'int', 'NMT reaction to a communication error '
       '(0x1029:1, where present): 0 pre-operational, 1 no change, 2 stopped', low=0, high=2),
    _p('can.failsafe.external_watchdog', 'bool', 'the rig has another watchdog that stops the '
       'drives when this computer dies (then a drive without 0x1016 or 0x6007 may enable)'),
    _p('can.units.counts_per_rev', 'int', 'encoder counts per motor revolution', low=1),
    _p('can.units.velocity_units_per_rps', 'float', 'device velocity units per motor rev/s',
       positive=True),
    _p('can.units.rated_torque', 'float', 'motor rated torque [N m]', positive=True),
    _p('can.units.polarity', 'int_list', '+1 pays out, -1 winds in, per drive', low=-1, high=1,
       length=N_DRIVES),
    _p('can.homing.position', 'float_list', 'carrier position at set_home [m]', length=3),
    _p('can.homing.file', 'str', "winch offsets file; '' = $ROS_HOME/ccpr_ros/..."),
    _p('can.homing.tolerance', 'float', '~/set_home refuses if a previous home puts the '
       'carrier farther than this from can.homing.position [m]', positive=True),
    _p('can.homing.encoder', 'str', 'position after a drive power cycle: incremental = lost '
       '(home again), absolute = kept', choices=ENCODERS),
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
    sdo_retries: int
    command_timeout: float
    lockstep_timeout: float  # [s] of wall time: a dead peer in lockstep
    realtime_priority: int  # SCHED_FIFO priority, 0 = normal
    tf_rate_hz: float  # [Hz] world -> carrier on /tf, 0 = every cycle
    max_lost_tpdo: int
    csv_position_gain: float
    max_setpoint_jump: float
    master_heartbeat_period: float
    drive_consumer_timeout: float
    drive_heartbeat_period: float
    drive_heartbeat_timeout: float
    abort_connection_option: int  # 0x6007
    communication_error: int  # 0x1029:1
    external_watchdog: bool
    counts_per_rev: int
    velocity_units_per_rps: float
    rated_torque: float
    polarity: tuple[int, ...]
    home_position: np.ndarray
    home_file: Path
    home_tolerance: float
    absolute_encoders: bool
    params: Mapping[str, Any]

    def replace(self, overrides: Mapping[str, Any]) -> CanSettings:
        """New settings with some flat keys changed (validated)."""
        _refuse_unknown(overrides)
        return settings_from_params({**self.params, **overrides})


def _refuse_unknown(keys) -> None:
    for key in keys:
        if key not in CAN_SPEC_BY_KEY:
            raise ConfigError(f'unknown CAN parameter {key!r}; valid: '
                              f'{", ".join(sorted(CAN_SPEC_BY_KEY))}')


def default_home_file() -> Path:
    """``$ROS_HOME/ccpr_ros/winch_home.yaml`` (``~/.ros`` when ROS_HOME is unset)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return Path(ros_home) / 'ccpr_ros' / 'winch_home.yaml'


def settings_from_params(params: Mapping[str, Any]) -> CanSettings:
    """Validate flat ``can.*`` keys and build :class:`CanSettings`.

    :raises ConfigError: for a missing, unknown or invalid key.
    """
    params = {k: v for k, v in params.items() if k.startswith('can.')}
    _refuse_unknown(params)
    missing = [p.key for p in CAN_PARAMETERS if p.key not in params]
    if missing:
        raise ConfigError(f'missing CAN parameter {missing[0]!r}')
    p = {k: check_spec_value(CAN_SPEC_BY_KEY[k], v) for k, v in params.items()}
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
        sdo_timeout=p['can.sdo_timeout'], sdo_retries=p['can.sdo_retries'],
        command_timeout=p['can.command_timeout'], lockstep_timeout=p['can.lockstep_timeout'],
        realtime_priority=p['can.realtime_priority'], tf_rate_hz=p['can.tf_rate_hz'],
        max_lost_tpdo=p['can.max_lost_tpdo'], csv_position_gain=p['can.csv_position_gain'],
        max_setpoint_jump=p['can.max_setpoint_jump'],
        master_heartbeat_period=p['can.heartbeat.master_period'],
        drive_consumer_timeout=p['can.heartbeat.drive_consumer_timeout'],
        drive_heartbeat_period=p['can.heartbeat.drive_period'],
        drive_heartbeat_timeout=p['can.heartbeat.drive_timeout'],
        abort_connection_option=p['can.failsafe.abort_connection_option'],
        communication_error=p['can.failsafe.communication_error'],
        external_watchdog=p['can.failsafe.external_watchdog'],
        counts_per_rev=p['can.units.counts_per_rev'],
        velocity_units_per_rps=p['can.units.velocity_units_per_rps'],
        rated_torque=p['can.units.rated_torque'], polarity=p['can.units.polarity'],
        home_position=np.array(p['can.homing.position'], dtype=float), home_file=home_file,
        home_tolerance=p['can.homing.tolerance'],
        absolute_encoders=p['can.homing.encoder'] == 'absolute', params=p)


def default_can_bus_path() -> Path:
    """The shipped ``can_bus.yaml``."""
    from ccpr_ros.core.rig.config import default_config_dir
    return default_config_dir() / 'can_bus.yaml'


def shipped_can_defaults() -> dict[str, Any]:
    """Flat ``can.*`` keys of the shipped ``can_bus.yaml`` (the nodes' defaults)."""
    return {k: v for k, v in read_parameter_file(default_can_bus_path()).items()
            if k.startswith('can.')}


def load_can_settings(path: str | Path | None = None,
                      overrides: Mapping[str, Any] | None = None) -> CanSettings:
    """Read can_bus.yaml (default: the shipped one), apply flat overrides, validate.

    :raises ConfigError: naming the bad key.
    """
    params = read_parameter_file(path if path is not None else default_can_bus_path())
    params = {k: v for k, v in params.items() if k.startswith('can.')}
    _refuse_unknown(overrides or {})
    params.update(overrides or {})
    return settings_from_params(params)
