# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The node graph of each mode: the one table ``ccpr_bringup`` and ``launch/ccpr.launch.py`` read.

A mode names the plant or driver; the three control nodes and the operator's nodes are the
same in every mode::

    sim       sim_plant   (the simulated rig)
    sim_can   sim_can     (can_driver against four emulated CiA 402 drives, virtual CAN)
    hardware  can_driver  (the real drives on SocketCAN)

The operator's nodes come after the control nodes: ``look_at`` always (it aims the camera head
at ``camera_target`` and publishes the camera frame; with no target it publishes nothing), and
``teleop_joy`` when asked for (``joy=True``: ``ccpr_bringup --joy``, ``joy:=true``), since
without a gamepad driver publishing ``joy`` it has nothing to do.

On the sim clock (``lockstep``, or a ``real_time_factor`` other than 1) the plant publishes the
clock and every other node runs on ``use_sim_time``. That clock lives inside the graph's
namespace (every node gets ``-r /clock:=/<namespace>/clock``, the plant's publisher and the
``use_sim_time`` subscription of rclpy's time source alike), so two graphs in two namespaces
never read each other's clock.

Every node of the motion chain (plant or driver, controller, inverse kinematics, planner) is
critical: when one exits, the graph is stopped (``ccpr_bringup`` names it and exits non-zero;
the launch file shuts down). A graph without its controller only holds, one without its planner
ignores goals: neither is a state to leave running unattended. The operator's nodes are not:
neither is on the way to the motors, and stopping a flying rig because its camera aim or its
gamepad bridge died would be worse than flying on (a dead ``teleop_joy`` stops the carrier by
the trajectory generator's ``cmd_vel`` dead man anyway); their exit is named and the graph runs
on, as it does without the recorder.

Start order: the plant first (it publishes the state the others wait for), then the controller,
then the reference chain, then the operator's nodes. Stop order is the reverse: the operator's
nodes and the planner first, so nothing new is asked for; the controller holds the last setpoint
until it stops; the plant or driver last, so that no controller ever outlives the plant's ability
to hold, and the plant still gets to stop its motors (its ``destroy_node`` disables the drives; a
stopped controller trips its watchdog first).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import re
from typing import Any, Iterable, Mapping

import yaml

#: the plant or driver of each mode
PLANTS = {'sim': 'sim_plant', 'sim_can': 'sim_can', 'hardware': 'can_driver'}
MODES = tuple(PLANTS)
#: the control nodes, in start order after the plant
CONTROL_NODES = ('pd_controller', 'inverse_kinematics', 'trajectory_generator')
#: the operator's nodes, after the control nodes, not critical: always in the graph
OPERATOR_NODES = ('look_at',)
#: the gamepad bridge, after the operator's nodes, not critical: only with ``joy=True``
JOY_NODE = 'teleop_joy'
#: lifecycle nodes: bringup and the launch file configure and activate them
MANAGED = ('can_driver',)
#: modes whose plant can run at another real-time factor (it then publishes the clock); every
#: plant runs in lockstep (hardware with emulated drives only, ``ccpr_drive_emulator
#: --lockstep``: can_driver refuses a real bus)
REAL_TIME_FACTOR_MODES = ('sim',)
#: shipped config files a plant reads before the user's parameter files
PLANT_CONFIG_FILES = {'sim_can': ('can_bus.yaml',), 'hardware': ('can_bus.yaml',)}
#: the recorder (``python -m ccpr_ros.ros.bag.recorder FOLDER``); not critical: the rig runs on
#: without it
RECORDER_MODULE = 'ccpr_ros.ros.bag.recorder'
DEFAULT_NAMESPACE = 'ccpr'
#: the one legitimate publisher of each internal topic of the loop and of the safety path
#: (relative names in the graph's namespace): every subscriber ignores any other publisher
#: (:mod:`ccpr_ros.ros.source_guard`). The plant's topics name the three plant nodes, of
#: which a graph runs one. ``/diagnostics`` has a publisher per node; the counts senders read
#: (``publishers on <topic>``, :class:`~ccpr_ros.ros.diagnostics.ConsumerMatch`) are trusted
#: from the trajectory generator only.
TOPIC_SOURCES: dict[str, tuple[str, ...]] = {
    'carrier_position': tuple(PLANTS.values()),
    'joint_states': tuple(PLANTS.values()),
    'cable_states': tuple(PLANTS.values()),
    'safety_state': tuple(PLANTS.values()),
    'carrier_setpoint': ('trajectory_generator',),
    'winch_setpoint': ('inverse_kinematics',),
    'motor_commands': ('pd_controller',),
    'trajectory_generator/goal_status': ('trajectory_generator',),
    '/diagnostics': ('trajectory_generator',),
}


@dataclass(frozen=True)
class GraphNode:
    """One node process of the graph (the executable is also the node's name)."""

    name: str
    critical: bool
    #: parameters set on top of the parameter files (they win over the files' node sections)
    parameters: Mapping[str, Any] = field(default_factory=dict)
    #: ROS remapping rules ``(from, to)``, besides the namespace
    remappings: tuple[tuple[str, str], ...] = ()
    #: shipped config files (``config/``) read before the user's parameter files
    config_files: tuple[str, ...] = ()


def normalized_namespace(namespace: str) -> str:
    """``/ccpr`` for ``ccpr``, ``/ccpr/``; ``/`` for an empty one."""
    return '/' + namespace.strip('/')


#: rcl's rules for a namespace (rmw_validate_namespace): absolute, tokens of ASCII letters,
#: digits and ``_`` not starting with a digit, no empty token; besides, no ``__`` (rcl's
#: reserved tokens, ``__ns``, ``__node``, begin with it)
_NAMESPACE = re.compile(r'/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?')
#: the longest name rcl takes for a topic or service (RMW_TOPIC_MAX_NAME_LENGTH)
TOPIC_NAME_MAX = 247
#: the longest name below a node: its parameter service ``<node>/set_parameters_atomically``
_LONGEST_NODE_NAME = max(len(name) for name in (
    *PLANTS.values(), *CONTROL_NODES, *OPERATOR_NODES, JOY_NODE))
NAMESPACE_MAX = TOPIC_NAME_MAX - len(f'/{"n" * _LONGEST_NODE_NAME}/set_parameters_atomically')


def namespace_problem(namespace: str) -> str | None:
    """Why rcl could not run the graph in ``namespace`` (as :func:`normalized_namespace`
    makes it absolute), or ``None``: checked before any node starts, since rcl refuses such a
    name only inside each node, with a traceback."""
    ns = normalized_namespace(namespace)
    if not _NAMESPACE.fullmatch(ns) or '__' in ns:
        return (f'namespace {namespace!r} is not a ROS namespace: give names of ASCII letters, '
                f"digits and '_' (not starting with a digit, no '__') separated by '/', "
                f"e.g. 'ccpr' or 'rig_a/ccpr'")
    if len(ns) > NAMESPACE_MAX:
        return (f'namespace {namespace[:40]!r}... is {len(ns)} characters long: at most '
                f'{NAMESPACE_MAX} leave room for the graph\'s names ({TOPIC_NAME_MAX} '
                f'characters in rcl)')
    return None


def namespace_argument(text: str) -> str:
    """argparse ``type`` of every tool's ``--namespace``: the value as given, once rcl could
    take it (else argparse names the option and why, exit code 2)."""
    import argparse
    problem = namespace_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def clock_topic(namespace: str) -> str:
    """The graph's clock topic: ``/<namespace>/clock`` (``/clock`` in the root namespace)."""
    ns = normalized_namespace(namespace)
    return f'{ns.rstrip("/")}/clock'


def sim_clock(lockstep: bool, real_time_factor: float | None) -> bool:
    """Whether the graph runs on the plant's clock."""
    return lockstep or (real_time_factor is not None and real_time_factor != 1.0)


def check_options(mode: str, lockstep: bool = False,
                  real_time_factor: float | None = None) -> str | None:
    """Why these options do not make a graph, or ``None``."""
    if mode not in PLANTS:
        return f'mode must be one of {", ".join(MODES)}, got {mode!r}'
    if real_time_factor is not None:
        if lockstep:
            return 'lockstep and real_time_factor exclude each other'
        if mode not in REAL_TIME_FACTOR_MODES:
            return f'real_time_factor applies to mode {" and ".join(REAL_TIME_FACTOR_MODES)} only'
        if not real_time_factor > 0.0:
            return f'real_time_factor must be > 0, got {real_time_factor}'
    return None


def graph_nodes(mode: str, namespace: str = DEFAULT_NAMESPACE, *, lockstep: bool = False,
                real_time_factor: float | None = None, model: str | None = None,
                parameters: Mapping[str, Any] | None = None,
                joy: bool = False) -> list[GraphNode]:
    """The nodes of a mode, in start order (stop them in reverse).

    :param joy: also ``teleop_joy`` (a gamepad driver publishes ``joy`` in the namespace).
    :param model: ``plant.model`` for every node (the controller's feedforward uses the same
        model as the plant); ``None``: from the parameter files.
    :param parameters: extra parameters for every node.
    :raises ValueError: options that do not make a graph (:func:`check_options`).
    """
    problem = check_options(mode, lockstep, real_time_factor)
    if problem is not None:
        raise ValueError(problem)
    common = dict(parameters or {})
    if model:
        common['plant.model'] = model
    on_sim_clock = sim_clock(lockstep, real_time_factor)
    clock = clock_topic(namespace)
    remappings = (('/clock', clock),) if on_sim_clock and clock != '/clock' else ()
    plant = dict(common)
    if lockstep:
        plant['lockstep'] = True
    if real_time_factor is not None:
        plant['real_time_factor'] = float(real_time_factor)
    control = {**common, 'use_sim_time': True} if on_sim_clock else common
    operators = OPERATOR_NODES + ((JOY_NODE,) if joy else ())
    return [GraphNode(PLANTS[mode], True, plant, remappings, PLANT_CONFIG_FILES.get(mode, ())),
            *(GraphNode(name, True, control, remappings) for name in CONTROL_NODES),
            *(GraphNode(name, False, control, remappings) for name in operators)]


def overrides_document(nodes: Iterable[GraphNode]) -> dict[str, Any]:
    """The nodes' :attr:`GraphNode.parameters` as a ROS parameter file, a section per node.

    Given after the user's files, it wins over their node sections too: rcl applies a file's
    sections by node pattern, each pattern where it first appeared, so ``-p`` (pattern ``/**``)
    would lose to a ``/**/sim_plant`` section, while a later ``/**/sim_plant`` section wins.
    """
    document = {f'/**/{node.name}': {'ros__parameters': dict(node.parameters)}
                for node in nodes if node.parameters}
    return document or {'/**': {'ros__parameters': {}}}


class _NoAliasDumper(yaml.SafeDumper):
    """Writes a value shared by several sections out in full each time: rcl's parameter file
    parser refuses YAML anchors and aliases ("Will not support aliasing")."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def parameter_file_text(document: Mapping[str, Any]) -> str:
    """A ROS parameter file document (e.g. :func:`overrides_document`) as YAML that rcl reads."""
    return yaml.dump(dict(document), Dumper=_NoAliasDumper, sort_keys=False)


def recorder_arguments(folder: str, clock: str | None = None) -> list[str]:
    """Arguments of the Python interpreter that runs the recorder into ``folder``; with
    ``clock`` (a graph on sim time: its clock topic) it logs on that clock, as
    ``ros2 bag record --use-sim-time`` does."""
    return ['-m', RECORDER_MODULE, folder] + (
        ['--use-sim-time', '--clock-topic', clock] if clock else [])
