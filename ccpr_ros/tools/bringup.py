# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_bringup: start the CCPR node graph without ``ros2 launch`` (the wheel environment).

::

    ccpr_bringup sim [--single-process] [--params-file F ...] [--namespace ccpr]
                     [--model elastic|paper] [--log-level L] [--lockstep | --real-time-factor X]
                     [--set KEY=VALUE ...] [--record DIR] [--joy]
    ccpr_bringup sim_can ...     # sim_can (drives emulated on virtual CAN) instead of sim_plant
    ccpr_bringup hardware ...    # can_driver (SocketCAN) instead of sim_plant

The graph of each mode is the table in :mod:`ccpr_ros.ros.graph`, which ``launch/ccpr.launch.py``
reads too. By default every node runs in its own process (``python -m ccpr_ros.nodes.<name>``,
what the console scripts run); ``--single-process`` builds them all in this process on one
executor.

bringup owns its children. SIGINT, SIGTERM or SIGHUP stop them one after another, in the reverse
of the start order (the operator's nodes, planner, inverse kinematics, controller, then the
plant or driver: see :mod:`ccpr_ros.ros.graph`), each with SIGTERM and, after 5 s, SIGKILL; if a
node of the motion chain exits on its own, the others are stopped too, the one that died is
named and the exit code is non-zero; so is a lifecycle driver that leaves ``active``
(``hardware``: a ``shutdown`` of can_driver to ``finalized``, a ``deactivate``): bringup names
it and its state, stops the graph in order and exits with code 1
(:class:`ccpr_ros.ros.lifecycle.LifecycleWatch`). If
bringup itself is killed outright, the kernel SIGTERMs every node
(:mod:`ccpr_ros.tools.children`). The parameter overrides live in an anonymous in-memory file
(``memfd``) the nodes read through ``/proc/self/fd``: nothing is left on disk, however bringup
ends.

``--lockstep`` and ``--real-time-factor`` (sim) make the plant or driver publish the graph's
clock, ``/<namespace>/clock``; the other nodes then get ``use_sim_time:=true`` and read it
there. ``hardware --lockstep`` is for drives emulated by ``ccpr_drive_emulator --lockstep``
(can_driver refuses it on a real bus).

``--joy`` adds ``teleop_joy`` (a gamepad driver publishing ``joy`` in the namespace flies the
carrier); ``look_at`` is always there. Those two are not critical: when one exits it is named
and the graph runs on.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import signal
import sys
from typing import Any, Sequence

import yaml

from ccpr_ros.ros import graph
from ccpr_ros.core.rig.config import default_config_dir, default_config_path
from ccpr_ros.tools import children

_STOP_GRACE = 5.0  # [s] after SIGTERM before SIGKILL, per node
_POLL = 0.1  # [s]


def node_names(mode: str, joy: bool = False) -> list[str]:
    """Executables of a mode, in start order (the plant or driver first)."""
    return [node.name for node in graph.graph_nodes(mode, joy=joy)]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='ccpr_bringup', description=__doc__.split('\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('mode', choices=graph.MODES, help='which plant or driver to run')
    parser.add_argument('--single-process', action='store_true',
                        help='run every node in this process on one executor')
    parser.add_argument('--params-file', action='append', dest='params_files', metavar='F',
                        help='ROS 2 parameter file, repeatable (later files win; default: the '
                        'shipped ccpr.yaml; sim_can and hardware read the shipped can_bus.yaml '
                        'first, so add your own bus file here)')
    parser.add_argument('--namespace', default=graph.DEFAULT_NAMESPACE,
                        type=graph.namespace_argument,
                        help='namespace of every node')
    parser.add_argument('--model', choices=('elastic', 'paper'),
                        help='plant.model (default: from the parameter file)')
    parser.add_argument('--log-level', default='info',
                        choices=('debug', 'info', 'warn', 'error', 'fatal'))
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument('--lockstep', action='store_true',
                       help='advance the plant one control period per command (clock on '
                       '/<namespace>/clock; hardware: emulated drives only, '
                       'ccpr_drive_emulator --lockstep)')
    clock.add_argument('--real-time-factor', type=float,
                       help='sim: simulated seconds per wall second (clock on '
                       '/<namespace>/clock)')
    parser.add_argument('--set', action='append', default=[], metavar='KEY:=VALUE',
                        help='extra parameter for every node (ROS -p syntax; KEY=VALUE works '
                        'too), repeatable')
    parser.add_argument('--record', metavar='DIR',
                        help='also record every topic to the MCAP bag folder DIR (python -m '
                        'ccpr_ros.ros.bag.recorder; it must not exist or be empty)')
    parser.add_argument('--joy', action='store_true',
                        help='also run teleop_joy: a gamepad (sensor_msgs/Joy on joy, e.g. '
                        'from the joy package\'s joy_node) flies the carrier through cmd_vel')
    args = parser.parse_args(argv)
    args.params_files = args.params_files or [str(default_config_path())]
    for path in args.params_files:
        if not os.path.isfile(path):
            parser.error(f'--params-file {path!r} is not a file')
    problem = graph.check_options(args.mode, args.lockstep, args.real_time_factor)
    if problem is not None:
        parser.error(problem.replace('lockstep', '--lockstep')
                     .replace('real_time_factor', '--real-time-factor'))
    for item in args.set:
        if '=' not in item:
            parser.error(f'--set takes KEY:=VALUE, got {item!r}')
        key, text = _split_set(item)
        try:
            yaml.safe_load(text)
        except yaml.YAMLError as exc:
            problem = ' '.join(str(exc).split())
            parser.error(f'--set {key}: cannot parse {text!r} as a YAML value: {problem}')
    return args


def _split_set(item: str) -> tuple[str, str]:
    """``KEY:=VALUE`` (ROS -p) or ``KEY=VALUE``."""
    sep = ':=' if ':=' in item else '='
    key, text = item.split(sep, 1)
    return key, text


def set_parameters(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--set`` items, values parsed as YAML (as ROS reads ``-p``); whole numbers given to
    a floating-point parameter (``1`` or ``[1, 0.9, -0.9]``) become floats, as rcl would
    otherwise type them as integers, which the node's declaration refuses."""
    return {key: _as_declared(key, yaml.safe_load(text))
            for key, text in map(_split_set, args.set)}


def _parameter_spec(key: str):
    """The spec of ``key`` in any node's table (rig, node settings, CAN bus), else ``None``."""
    from ccpr_ros.core.drives.settings import CAN_SPEC_BY_KEY
    from ccpr_ros.core.rig.config import SPEC_BY_KEY
    from ccpr_ros.ros.node_settings import NODE_PARAMETERS
    for table in (SPEC_BY_KEY, CAN_SPEC_BY_KEY):
        if key in table:
            return table[key]
    return next((spec for specs in NODE_PARAMETERS.values() for spec in specs
                 if spec.key == key), None)


def _as_declared(key: str, value: Any) -> Any:
    spec = _parameter_spec(key)
    kind = spec.kind if spec is not None else ''

    def number(item: Any) -> Any:
        return float(item) if isinstance(item, int) and not isinstance(item, bool) else item

    if kind == 'float':
        return number(value)
    if kind == 'float_list' and isinstance(value, list):
        return [number(item) for item in value]
    return value


#: parameters a node declares besides its spec tables (can_driver.py, sim_can.py)
_DRIVER_PARAMETERS = ('command_source', 'lockstep')
OWN_PARAMETERS = {'can_driver': _DRIVER_PARAMETERS,
                  'sim_can': (*_DRIVER_PARAMETERS, 'start_enabled')}


def undeclared(keys: Sequence[str], node_names: Sequence[str]) -> list[str]:
    """The keys no node of ``node_names`` declares: not a rig key (every node reads the whole
    rig), nor a preset or a CAN bus key, nor one of the nodes' own settings."""
    from ccpr_ros.core.rig.config import PRESETS, SPEC_BY_KEY
    from ccpr_ros.ros.node_settings import NODE_PARAMETERS
    known = {'use_sim_time', *SPEC_BY_KEY}
    for name in node_names:
        known.update(spec.key for spec in NODE_PARAMETERS.get(name, ()))
        known.update(OWN_PARAMETERS.get(name, ()))
    return sorted(key for key in keys
                  if key not in known and not key.startswith(('can.', PRESETS)))


def graph_nodes(args: argparse.Namespace) -> list[graph.GraphNode]:
    """The nodes of the command line's graph, in start order."""
    return graph.graph_nodes(args.mode, args.namespace, lockstep=args.lockstep,
                             real_time_factor=args.real_time_factor, model=args.model,
                             parameters=set_parameters(args), joy=args.joy)


def node_overrides(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Parameters bringup sets on one node (``--set``, ``--model``, the sim clock)."""
    return next(dict(n.parameters) for n in graph_nodes(args) if n.name == name)


def overrides_fd(args: argparse.Namespace) -> int:
    """bringup's overrides (:func:`ccpr_ros.ros.graph.overrides_document`) in an in-memory file,
    read by the nodes as ``/proc/self/fd/<fd>``."""
    return children.memory_file('ccpr_bringup_overrides',
                                graph.parameter_file_text(
                                    graph.overrides_document(graph_nodes(args))))


def ros_arguments(args: argparse.Namespace, node: graph.GraphNode, overrides_file: str,
                  namespace: bool = True) -> list[str]:
    """The ``--ros-args`` of a node process (``namespace``: with the ``__ns`` remap)."""
    shipped = [str(default_config_dir() / name) for name in node.config_files]
    files = [x for path in [*shipped, *args.params_files, overrides_file]
             for x in ('--params-file', path)]
    remaps = [('__ns', graph.normalized_namespace(args.namespace))] if namespace else []
    remaps += list(node.remappings)
    rules = [x for source, target in remaps for x in ('-r', f'{source}:={target}')]
    return ['--ros-args', *rules, *files, '--log-level', args.log_level]


def node_command(args: argparse.Namespace, node: graph.GraphNode,
                 overrides_file: str) -> list[str]:
    """The command line of one node process."""
    return [sys.executable, '-m', f'ccpr_ros.nodes.{node.name}',
            *ros_arguments(args, node, overrides_file)]


def _record_clock(args: argparse.Namespace) -> str | None:
    """The clock topic the recorder logs on: the graph's, when the graph runs on sim time."""
    return graph.clock_topic(args.namespace) if graph.sim_clock(
        args.lockstep, args.real_time_factor) else None


def _say(text: str) -> None:
    print(f'ccpr_bringup: {text}', file=sys.stderr, flush=True)


def run_processes(args: argparse.Namespace) -> int:
    """Run each node as a child process until a stop signal or a node exits."""
    nodes = graph_nodes(args)
    processes: dict[str, Any] = {}
    fd = overrides_fd(args)
    overrides_file = f'/proc/self/fd/{fd}'
    code = 0
    watches: list[Any] = []  # the managed nodes' lifecycle states (ccpr_ros.ros.lifecycle)
    with children.StopRequest() as stop:
        try:
            if args.record:
                processes['recorder'] = children.spawn(
                    [sys.executable, *graph.recorder_arguments(args.record, _record_clock(args))])
                _say(f"started the recorder (pid {processes['recorder'].pid}) into "
                     f'{args.record}')
            for node in nodes:
                if stop.signal_name:
                    break
                processes[node.name] = children.spawn(
                    node_command(args, node, overrides_file), pass_fds=(fd,))
                _say(f'started {node.name} (pid {processes[node.name].pid})')
            os.close(fd)  # each node has its own descriptor
            fd = -1
            for node in nodes:  # a lifecycle node: configure, then activate it
                if node.name in graph.MANAGED and not stop.signal_name:
                    from ccpr_ros.ros.lifecycle import bring_up
                    problem = bring_up(node.name, args.namespace)
                    if problem is not None:
                        _say(f'{problem}; stopping the others')
                        code = 1
                        break
                    _say(f'{node.name} configured and active')
                    from ccpr_ros.ros.lifecycle import LifecycleWatch
                    watches.append(LifecycleWatch(node.name, args.namespace))
            critical = {node.name for node in nodes if node.critical}
            ended: set[str] = set()
            while not stop.signal_name and not code:
                left = next((why for why in (watch.poll() for watch in watches) if why), None)
                if left is not None:
                    _say(f'{left}; stopping the graph')
                    code = 1
                    break
                for name, process in processes.items():
                    if process.poll() is None or name in ended:
                        continue
                    ended.add(name)
                    if name in critical:
                        code = process.returncode if process.returncode > 0 else 1
                        _say(f'{name} (pid {process.pid}) exited with code '
                             f'{process.returncode}; stopping the others')
                        break
                    _say(f'{name} (pid {process.pid}) exited with code {process.returncode}; '
                         f'the graph runs on')
                else:
                    stop.sleep(_POLL)
            if stop.signal_name:
                _say(f'{stop.signal_name}: stopping the nodes')
        finally:
            if fd >= 0:
                os.close(fd)
            for watch in watches:
                watch.close()
            # The graph in reverse start order, the recorder (started first) last.
            children.stop_in_order(reversed(processes.items()), signal.SIGTERM, _STOP_GRACE,
                                   _say)
    _say('all nodes stopped' + (f' (exit code {code})' if code else ''))
    return code


def node_class(name: str):
    """The node class of ``ccpr_ros.nodes.<name>`` (``NODE_CLASS`` or its one Node subclass)."""
    from rclpy.node import Node
    module = importlib.import_module(f'ccpr_ros.nodes.{name}')
    cls = getattr(module, 'NODE_CLASS', None)
    if cls is not None:
        return cls
    candidates = [obj for obj in vars(module).values() if inspect.isclass(obj)
                  and issubclass(obj, Node) and obj.__module__ == module.__name__]
    if len(candidates) != 1:
        raise RuntimeError(f'ccpr_ros.nodes.{name} must define NODE_CLASS for --single-process')
    return candidates[0]


def run_single_process(args: argparse.Namespace) -> int:
    """Build every node in this process and spin them on one executor."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ccpr_ros.core.rig.errors import CcprError
    from ccpr_ros.nodes.common import begin_cleanup, EXIT_BAD_CONFIG, init, make_executor, spin
    from ccpr_ros.ros.name_claim import claim_name, drop_probes

    graph_nodes_ = graph_nodes(args)
    # Before rclpy starts its threads (a fork with threads running is best avoided).
    recorder = (children.spawn([sys.executable, *graph.recorder_arguments(
        args.record, _record_clock(args))]) if args.record else None)
    fd = overrides_fd(args)
    # One process: the plant's shipped files and the clock remap go to every node (the other
    # nodes do not declare can.*; all of them read the graph's clock).
    init(ros_arguments(args, graph_nodes_[0], f'/proc/self/fd/{fd}', namespace=False))
    os.close(fd)  # rcl has read it
    nodes = []
    executor = make_executor()
    try:
        for name in [node.name for node in graph_nodes_]:
            try:
                taken = claim_name(name, namespace=args.namespace)
                if taken is not None:
                    raise CcprError(taken)
                node = node_class(name)(namespace=args.namespace)
            except CcprError as exc:
                rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
                return EXIT_BAD_CONFIG
            nodes.append(node)
            executor.add_node(node)
            if name in graph.MANAGED:  # a lifecycle node: configure, then activate it
                from ccpr_ros.ros.lifecycle import bring_up_in_process
                problem = bring_up_in_process(node)
                if problem is not None:
                    _say(problem)
                    return 1
        drop_probes()
        _say(f"running {', '.join(n.get_name() for n in nodes)} in one process")
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        begin_cleanup()
        drop_probes()
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
        signal.alarm(0)
        if recorder is not None:
            children.stop_one(recorder, signal.SIGTERM, _STOP_GRACE)
    return 0


def check_parameters(args: argparse.Namespace) -> str | None:
    """Validate the parameter file and overrides with the core before starting anything.

    :returns: the core's message naming the bad key, or ``None``.
    """
    from ccpr_ros.core.rig.config import PRESETS, rig_from_params, SPEC_BY_KEY
    from ccpr_ros.core.rig.errors import CcprError
    from ccpr_ros.ros.node_settings import NODE_PARAMETERS, check_spec_value
    from ccpr_ros.ros.params import file_sections, shipped_rig_defaults

    try:
        sections: dict[str, dict[str, Any]] = {}
        for path in args.params_files:
            for name, values in file_sections(path).items():
                sections.setdefault(name, {}).update(values)
        # What the nodes will see: shipped defaults, then the files, then bringup's overrides.
        params = shipped_rig_defaults()
        given = {**sections.get('/**', {}), **set_parameters(args)}
        if args.model:
            given['plant.model'] = args.model
        unknown = undeclared(list(given), [node.name for node in graph_nodes(args)])
        if unknown:
            _say(f'warning: unknown parameters {unknown} (ignored): no node of the '
                 f'{args.mode} graph declares them')
        # named goals are checked with the rig (3 finite numbers inside the workspace)
        params.update({k: v for k, v in given.items()
                       if k in SPEC_BY_KEY or k.startswith(PRESETS)})
        rig_from_params(params)
        for node in graph_nodes(args):
            specs = {spec.key: spec for spec in NODE_PARAMETERS.get(node.name, ())}
            given = {**sections.get(node.name, {}), **node.parameters}
            for key, value in given.items():
                if key in specs:
                    check_spec_value(specs[key], value)
    except CcprError as exc:
        return str(exc)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_bringup``."""
    args = parse_args(argv)
    problem = check_parameters(args)
    if problem is not None:
        _say(f'refusing to start: {problem}')
        return 2
    if args.single_process:
        return run_single_process(args)
    return run_processes(args)


if __name__ == '__main__':
    raise SystemExit(main())
