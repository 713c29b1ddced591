# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Per-node settings (timeouts, sim clock) that are not constants of the rig.

Rig constants live in the ``/**`` section of ``config/ccpr.yaml`` and :mod:`ccpr_ros.core.rig.config`.
The few values that belong to one node (how long a setpoint stays fresh, how fast the simulator
runs) live in that node's own section (``/**/sim_plant: ros__parameters:``) and are described and
checked here, with the same :class:`~ccpr_ros.core.rig.config.ParamSpec` table format, so that the ROS
adapter declares every parameter of a node from one table.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from ccpr_ros.core.rig.config import check_spec_value, ParamSpec, Rig
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.kinematics import workspace_violation

#: The loop nodes (pd_controller, sim_plant; can_driver has ``can.realtime_priority``) ask
#: for SCHED_FIFO, as ros2_control's controller manager does (priority 50).
REALTIME_PRIORITY = ParamSpec(
    'realtime_priority', 'int',
    'SCHED_FIFO priority for every thread of this node (1-99; 0 = normal scheduling); if the '
    'OS refuses (no CAP_SYS_NICE or rtprio limit) the node warns and runs normally',
    low=0, high=99)

#: The rig parameters each node reads, as key prefixes of
#: :data:`~ccpr_ros.core.rig.config.PARAMETERS`; a node declares only these (so a ``ros2 param set``
#: of a key the node does not use is refused, not silently ignored). The plant nodes (sim_plant,
#: sim_can, can_driver) are the rig and declare every key.
NODE_RIG_KEYS: dict[str, tuple[str, ...]] = {
    'trajectory_generator': ('world_frame', 'geometry.', 'workspace.', 'carrier.', 'gravity',
                             'rope.tension_', 'limits.', 'safety.envelope_margin',
                             'safety.keep_out', 'trajectory.', 'control.rate_hz'),
    'inverse_kinematics': ('joints', 'world_frame', 'geometry.', 'workspace.', 'winch.radius',
                           'carrier.', 'gravity', 'rope.', 'safety.', 'plant.model',
                           'control.rate_hz'),
    # the PD law, its saturation and feedforward, and the stability check (the whole plant)
    'pd_controller': ('joints', 'cables', 'world_frame', 'geometry.', 'workspace.', 'winch.',
                      'gear.', 'carrier.', 'gravity', 'motor.', 'rope.', 'safety.', 'control.',
                      'plant.'),
}


def rig_keys(node_name: str, keys) -> list[str]:
    """The keys of ``keys`` that ``node_name`` declares (all of them for a plant node)."""
    prefixes = NODE_RIG_KEYS.get(node_name)
    if prefixes is None:
        return list(keys)
    return [key for key in keys if key.startswith(prefixes)]


#: The one node that may publish the commands of a plant or driver (safety supervisor).
COMMAND_SOURCE = ParamSpec(
    'command_source', 'str',
    'the only node allowed to publish motor_commands (in csp/csv: winch_setpoint) to this '
    'plant, relative to its namespace or absolute; any other publisher stops the rig')

NODE_PARAMETERS: dict[str, tuple[ParamSpec, ...]] = {
    'trajectory_generator': (
        ParamSpec('path_step', 'float', 'time between poses of planned_path [s]',
                  positive=True),
        ParamSpec('replan_error', 'float',
                  'reference this far from a measured carrier that has (nearly) stopped, a '
                  'dead loop: restart the plan from the measured position [m]; 0 = never',
                  low=0.0),
        ParamSpec('state_timeout', 'float',
                  'no carrier_position for this long (wall clock) is a stall: the plan pauses '
                  'and resumes from the carrier when the state returns [s]', positive=True),
        ParamSpec('arrival_timeout', 'float',
                  'a goal whose plan has ended counts as failed when the carrier is still not '
                  'within trajectory.goal_tolerance this long after [s]', positive=True),
        ParamSpec('cmd_vel_timeout', 'float',
                  'dead man: no cmd_vel for this long brings the carrier to a smooth stop [s]',
                  positive=True),
        ParamSpec('path_mode', 'str', 'how carrier_path is flown: once (to rest at the last '
                  'waypoint), loop, ping-pong (until another command)',
                  choices=('once', 'loop', 'ping-pong')),
        ParamSpec('path_blend', 'float', 'blend radius of carrier_path waypoints (at most half '
                  'the shorter leg): corners cut by at most this, no stop at each [m]',
                  low=0.0, high=1.0),
        ParamSpec('rope_check', 'bool', 'check every plan and stick step against the ropes and '
                  'motors of plant.model (time-scaled or refused); false: speed, acceleration '
                  'and fences only (a re-enacted experiment: ccpr_demo)'),
        ParamSpec('command_delay', 'float', 'under use_sim_time: a carrier_goal, carrier_path '
                  'or cmd_vel takes effect at the first tick at or after its stamp plus this '
                  '(its arrival plus this if unstamped or stamped ahead), so the same stamped '
                  'commands give the same reference whatever their delivery; in real time, and '
                  'with 0, at arrival [s]', low=0.0, high=1.0),
    ),
    'inverse_kinematics': (),
    'teleop_joy': (
        ParamSpec('axes', 'float_list', 'sensor_msgs/Joy axis index of x, y, z (-1: none)',
                  length=3, low=-1.0),
        ParamSpec('scale', 'float_list',
                  'carrier speed per unit stick, x, y, z [m/s] (negative flips an axis)',
                  length=3),
        ParamSpec('deadman_button', 'int',
                  'button that must be held for the stick to move the carrier (-1: none)',
                  low=-1, high=127),
        ParamSpec('frame_id', 'str', 'frame of cmd_vel (the trajectory generator takes world)'),
    ),
    'look_at': (
        ParamSpec('rate_hz', 'float', 'camera_head and camera TF publications per second [Hz]',
                  positive=True),
    ),
    'pd_controller': (
        ParamSpec('setpoint_timeout', 'float',
                  'a winch_setpoint older than this is stale: hold its position [s]',
                  positive=True),
        ParamSpec('state_timeout', 'float',
                  'no joint_states for this long: stop commanding, diagnostics error [s]',
                  positive=True),
        ParamSpec('wait_for_setpoint', 'str',
                  'answer a joint_states sample stamped t only once a winch_setpoint stamped '
                  '>= t is in (a lockstep graph then equals the headless loop); auto = when '
                  'use_sim_time', choices=('auto', 'always', 'never')),
        ParamSpec('setpoint_wait', 'float',
                  'longest wall time to wait for that setpoint before answering anyway [s]',
                  positive=True),
        REALTIME_PRIORITY,
    ),
    'sim_plant': (
        ParamSpec('initial_position', 'float_list',
                  'carrier start position in world, at rest in equilibrium [m]', length=3),
        ParamSpec('command_timeout', 'float',
                  'no valid motor_commands for this long: zero voltage, diagnostics error [s]',
                  positive=True),
        ParamSpec('real_time_factor', 'float',
                  'simulated seconds per wall second (1 = real time); not 1 publishes /clock',
                  positive=True),
        ParamSpec('lockstep', 'bool',
                  'advance one control period per motor_commands message and publish /clock '
                  '(the other nodes then run with use_sim_time)'),
        ParamSpec('lockstep_timeout', 'float',
                  'lockstep: no valid motor_commands for this long of wall time means a dead '
                  'controller: zero voltage, keep stepping [s]; longer than '
                  'pd_controller.setpoint_wait, which a live controller may wait for the '
                  'reference chain while the plant waits for it', positive=True),
        ParamSpec('publish_clock', 'bool',
                  'publish /clock from the plant time even at real time'),
        ParamSpec('start_enabled', 'bool',
                  'motors enabled at start (false: zero voltage until ~/enable)'),
        ParamSpec('markers_rate_hz', 'float', 'markers publication rate [Hz]', positive=True),
        ParamSpec('tf_rate_hz', 'float',
                  'world -> carrier transforms on /tf per second [Hz] (0 = every control '
                  'period); carrier -> camera_mount goes once on /tf_static', low=0.0),
        COMMAND_SOURCE,
        REALTIME_PRIORITY,
    ),
}


@dataclasses.dataclass(frozen=True)
class TrajectoryNodeSettings:
    """Settings of the trajectory generator node."""

    path_step: float
    replan_error: float  # [m], 0 = off
    state_timeout: float  # [s]
    arrival_timeout: float  # [s]
    cmd_vel_timeout: float = 0.25  # [s] dead man of cmd_vel
    path_mode: str = 'once'  # once | loop | ping-pong
    path_blend: float = 0.05  # [m]
    rope_check: bool = True  # TensionCheck of every plan and stick step
    command_delay: float = 0.05  # [s] sim time: commands take effect this long after their stamp


@dataclasses.dataclass(frozen=True)
class TeleopJoySettings:
    """Settings of the gamepad node: which axes, how fast, which button is the dead man."""

    axes: tuple[int, int, int]  # -1 = not mapped
    scale: np.ndarray  # (3,) [m/s per unit axis]
    deadman_button: int  # -1 = none
    frame_id: str


def teleop_joy_settings(params: Mapping[str, Any]) -> TeleopJoySettings:
    """Build the teleop_joy settings. :raises ConfigError: naming the bad key."""
    p = check_node_params('teleop_joy', params)
    axes = p['axes']
    if any(a != int(a) for a in axes):
        raise ConfigError(f'axes must be whole axis indices (or -1), got {axes.tolist()}')
    return TeleopJoySettings(axes=tuple(int(a) for a in axes), scale=p['scale'],
                             deadman_button=p['deadman_button'], frame_id=p['frame_id'])


@dataclasses.dataclass(frozen=True)
class PdNodeSettings:
    """Settings of the PD controller node."""

    setpoint_timeout: float
    state_timeout: float
    wait_for_setpoint: str  # 'auto' | 'always' | 'never'
    setpoint_wait: float
    realtime_priority: int  # SCHED_FIFO priority, 0 = normal


@dataclasses.dataclass(frozen=True)
class SimPlantSettings:
    """Settings of the simulated plant node."""

    initial_position: np.ndarray  # (3,) [m]
    command_timeout: float
    real_time_factor: float
    lockstep: bool
    lockstep_timeout: float  # [s] wall time, replaces command_timeout in lockstep
    publish_clock: bool  # True whenever /clock is published (lockstep or real_time_factor != 1)
    start_enabled: bool
    markers_rate_hz: float
    tf_rate_hz: float  # [Hz] world -> carrier on /tf, 0 = every control period
    command_source: str
    realtime_priority: int  # SCHED_FIFO priority, 0 = normal


def check_node_params(node_name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Validate every setting of one node.

    :raises ConfigError: naming the first missing or invalid key.
    """
    specs = NODE_PARAMETERS.get(node_name)
    if specs is None:
        raise ConfigError(f'unknown node {node_name!r}; nodes: {sorted(NODE_PARAMETERS)}')
    checked = {}
    for spec in specs:
        if spec.key not in params:
            raise ConfigError(f'{node_name}: missing parameter {spec.key!r}')
        checked[spec.key] = check_spec_value(spec, params[spec.key])
    return checked


def trajectory_settings(params: Mapping[str, Any]) -> TrajectoryNodeSettings:
    """Build the trajectory generator settings. :raises ConfigError: naming the bad key."""
    p = check_node_params('trajectory_generator', params)
    return TrajectoryNodeSettings(path_step=p['path_step'], replan_error=p['replan_error'],
                                  state_timeout=p['state_timeout'],
                                  arrival_timeout=p['arrival_timeout'],
                                  cmd_vel_timeout=p['cmd_vel_timeout'],
                                  path_mode=p['path_mode'], path_blend=p['path_blend'],
                                  rope_check=p['rope_check'],
                                  command_delay=p['command_delay'])


def pd_settings(params: Mapping[str, Any]) -> PdNodeSettings:
    """Build the PD controller settings. :raises ConfigError: naming the bad key."""
    p = check_node_params('pd_controller', params)
    return PdNodeSettings(setpoint_timeout=p['setpoint_timeout'],
                          state_timeout=p['state_timeout'],
                          wait_for_setpoint=p['wait_for_setpoint'],
                          setpoint_wait=p['setpoint_wait'],
                          realtime_priority=p['realtime_priority'])


def sim_plant_settings(params: Mapping[str, Any], rig: Rig) -> SimPlantSettings:
    """Build the simulated plant settings; the start must lie inside the workspace.

    :raises ConfigError: naming the bad key.
    """
    p = check_node_params('sim_plant', params)
    reason = workspace_violation(p['initial_position'], rig)
    if reason is not None:
        raise ConfigError(f"initial_position = {p['initial_position'].tolist()} is outside the "
                          f'workspace: {reason}')
    return SimPlantSettings(
        initial_position=p['initial_position'], command_timeout=p['command_timeout'],
        real_time_factor=p['real_time_factor'], lockstep=p['lockstep'],
        lockstep_timeout=p['lockstep_timeout'],
        publish_clock=p['publish_clock'] or p['lockstep'] or p['real_time_factor'] != 1.0,
        start_enabled=p['start_enabled'], markers_rate_hz=p['markers_rate_hz'],
        tf_rate_hz=p['tf_rate_hz'], command_source=p['command_source'],
        realtime_priority=p['realtime_priority'])
