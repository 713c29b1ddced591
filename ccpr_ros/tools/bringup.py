# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_bringup: start the CCPR node graph without ``ros2 launch`` (the wheel environment).

::

    ccpr_bringup sim [--single-process] [--params-file F ...] [--namespace ccpr]
                     [--model elastic|paper] [--log-level L] [--lockstep | --real-time-factor X]
                     [--set KEY=VALUE ...]
    ccpr_bringup sim_can ...     # sim_can (drives emulated on virtual CAN) instead of sim_plant
    ccpr_bringup hardware ...    # can_driver (SocketCAN) instead of sim_plant

By default every node runs in its own process (``python -m ccpr_ros.nodes.<name>``, what the
console scripts run); ``--single-process`` builds them all in this process on one executor.
Ctrl-C or SIGTERM stops every node; if one node exits on its own, the others are stopped too,
the one that died is named and the exit code is non-zero.

``--lockstep`` (sim, sim_can) and ``--real-time-factor`` (sim) make sim_plant or sim_can publish
``/clock``; the other nodes then get ``use_sim_time:=true``.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Sequence

import yaml

from ccpr_ros.core.config import default_config_path

PLANT = {'sim': 'sim_plant', 'sim_can': 'sim_can', 'hardware': 'can_driver'}
MANAGED = ('can_driver',)  # lifecycle nodes bringup configures and activates
CONTROL = ('trajectory_generator', 'inverse_kinematics', 'pd_controller')
_STOP_GRACE = 5.0  # [s] after SIGINT before SIGTERM, and after SIGTERM before SIGKILL
_POLL = 0.1  # [s]


def node_names(mode: str) -> list[str]:
    """Executables of a mode; the plant or driver first (it publishes what the others wait for)."""
    return [PLANT[mode], *CONTROL]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='ccpr_bringup', description=__doc__.split('\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('mode', choices=sorted(PLANT), help='which plant or driver to run')
    parser.add_argument('--single-process', action='store_true',
                        help='run every node in this process on one executor')
    parser.add_argument('--params-file', action='append', dest='params_files', metavar='F',
                        help='ROS 2 parameter file, repeatable (later files win; default: the '
                        'shipped ccpr.yaml; e.g. add can_bus.yaml for hardware)')
    parser.add_argument('--namespace', default='ccpr', help='namespace of every node')
    parser.add_argument('--model', choices=('elastic', 'paper'),
                        help='plant.model (default: from the parameter file)')
    parser.add_argument('--log-level', default='info',
                        choices=('debug', 'info', 'warn', 'error', 'fatal'))
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument('--lockstep', action='store_true',
                       help='sim, sim_can: advance the plant one control period per command '
                       '(/clock)')
    clock.add_argument('--real-time-factor', type=float,
                       help='sim: simulated seconds per wall second (/clock)')
    parser.add_argument('--set', action='append', default=[], metavar='KEY:=VALUE',
                        help='extra parameter for every node (ROS -p syntax; KEY=VALUE works '
                        'too), repeatable')
    args = parser.parse_args(argv)
    args.params_files = args.params_files or [str(default_config_path())]
    for path in args.params_files:
        if not os.path.isfile(path):
            parser.error(f'--params-file {path!r} is not a file')
    if args.lockstep and args.mode == 'hardware':
        parser.error('--lockstep applies to modes sim and sim_can only (hardware runs on the '
                     'wall clock)')
    if args.real_time_factor is not None and args.mode != 'sim':
        parser.error('--real-time-factor applies to mode sim only')
    if args.real_time_factor is not None and args.real_time_factor <= 0.0:
        parser.error(f'--real-time-factor must be > 0, got {args.real_time_factor}')
    for item in args.set:
        if '=' not in item:
            parser.error(f'--set takes KEY:=VALUE, got {item!r}')
    return args


def _split_set(item: str) -> tuple[str, str]:
    """``KEY:=VALUE`` (ROS -p) or ``KEY=VALUE``."""
    sep = ':=' if ':=' in item else '='
    key, text = item.split(sep, 1)
    return key, text


def _sim_clock(args: argparse.Namespace) -> bool:
    return args.lockstep or (args.real_time_factor is not None and args.real_time_factor != 1.0)


def node_overrides(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Parameters bringup sets on one node (``--set``, ``--model``, the sim clock)."""
    items: dict[str, Any] = {}
    for item in args.set:
        key, text = _split_set(item)
        items[key] = yaml.safe_load(text)
    if args.model:
        items['plant.model'] = args.model
    if name in ('sim_plant', 'sim_can'):
        if args.lockstep:
            items['lockstep'] = True
        if args.real_time_factor is not None:
            items['real_time_factor'] = float(args.real_time_factor)
    elif _sim_clock(args):
        items['use_sim_time'] = True
    return items


def write_overrides(args: argparse.Namespace, path: str) -> None:
    """A second parameter file with bringup's overrides, one section per node.

    It is given after ``--params-file``, so it wins over the node sections of that file (a ``-p``
    on the command line would not: rcl ranks a file's node section above a ``-p`` wildcard).
    """
    document = {f'/**/{name}': {'ros__parameters': node_overrides(args, name)}
                for name in node_names(args.mode) if node_overrides(args, name)}
    with open(path, 'w') as stream:
        yaml.safe_dump(document or {'/**': {'ros__parameters': {}}}, stream)


def ros_arguments(args: argparse.Namespace, overrides_file: str,
                  namespace: bool = True) -> list[str]:
    """The ``--ros-args`` of a node process (``namespace``: with the ``__ns`` remap)."""
    files = [x for path in [*args.params_files, overrides_file] for x in ('--params-file', path)]
    remap = ['-r', f'__ns:=/{args.namespace.strip("/")}'] if namespace else []
    return ['--ros-args', *remap, *files, '--log-level', args.log_level]


def _say(text: str) -> None:
    print(f'ccpr_bringup: {text}', file=sys.stderr, flush=True)


def _stop(processes: dict[str, subprocess.Popen]) -> None:
    """SIGTERM every running node (the nodes treat it as Ctrl-C, and a node still importing
    dies quietly), then SIGKILL the ones that linger."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        running = {n: p for n, p in processes.items() if p.poll() is None}
        if not running:
            return
        for process in running.values():
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + _STOP_GRACE
        while time.monotonic() < deadline and any(p.poll() is None for p in running.values()):
            time.sleep(_POLL)
        for name, process in running.items():
            if process.poll() is None and sig != signal.SIGKILL:
                _say(f'{name} did not stop on {signal.Signals(sig).name}')


class _Stop(Exception):
    pass


def _raise_stop(signum, frame) -> None:
    raise _Stop(signal.Signals(signum).name)


def run_processes(args: argparse.Namespace) -> int:
    """Run each node as a child process until a signal or a node exits."""
    processes: dict[str, subprocess.Popen] = {}
    overrides = tempfile.NamedTemporaryFile('w', prefix='ccpr_bringup_', suffix='.yaml',
                                            delete=False)
    overrides.close()
    write_overrides(args, overrides.name)
    previous = {s: signal.signal(s, _raise_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    try:
        for name in node_names(args.mode):
            command = [sys.executable, '-m', f'ccpr_ros.nodes.{name}',
                       *ros_arguments(args, overrides.name)]
            # own session: a terminal's Ctrl-C reaches only bringup, which stops nodes in order
            processes[name] = subprocess.Popen(command, start_new_session=True)
            _say(f'started {name} (pid {processes[name].pid})')
        if PLANT[args.mode] in MANAGED:  # a lifecycle node: configure, then activate it
            from ccpr_ros.lifecycle import bring_up
            problem = bring_up(PLANT[args.mode], args.namespace)
            if problem is not None:
                _say(f'{problem}; stopping the others')
                code = 1
                raise _Stop(problem)
            _say(f'{PLANT[args.mode]} configured and active')
        while True:
            for name, process in processes.items():
                if process.poll() is not None:
                    code = process.returncode if process.returncode > 0 else 1
                    _say(f'{name} (pid {process.pid}) exited with code {process.returncode}; '
                         f'stopping the others')
                    raise _Stop(name)
            time.sleep(_POLL)
    except _Stop:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_IGN)
        _stop(processes)
        os.unlink(overrides.name)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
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

    from ccpr_ros.core.errors import CcprError
    from ccpr_ros.nodes.common import EXIT_BAD_CONFIG, init, make_executor, spin

    overrides = tempfile.NamedTemporaryFile('w', prefix='ccpr_bringup_', suffix='.yaml',
                                            delete=False)
    overrides.close()
    write_overrides(args, overrides.name)
    init(ros_arguments(args, overrides.name, namespace=False))
    os.unlink(overrides.name)  # rcl has read it
    nodes = []
    executor = make_executor()
    try:
        for name in node_names(args.mode):
            try:
                node = node_class(name)(namespace=args.namespace)
            except CcprError as exc:
                rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
                return EXIT_BAD_CONFIG
            nodes.append(node)
            executor.add_node(node)
            if name in MANAGED:
                from ccpr_ros.lifecycle import bring_up_in_process
                problem = bring_up_in_process(node)
                if problem is not None:
                    _say(problem)
                    return 1
        _say(f"running {', '.join(n.get_name() for n in nodes)} in one process")
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def check_parameters(args: argparse.Namespace) -> str | None:
    """Validate the parameter file and overrides with the core before starting anything.

    :returns: the core's message naming the bad key, or ``None``.
    """
    from ccpr_ros.core.config import rig_from_params, SPEC_BY_KEY
    from ccpr_ros.core.errors import CcprError
    from ccpr_ros.core.node_config import NODE_PARAMETERS, check_spec_value
    from ccpr_ros.params import file_sections, shipped_rig_defaults

    try:
        sections: dict[str, dict[str, Any]] = {}
        for path in args.params_files:
            for name, values in file_sections(path).items():
                sections.setdefault(name, {}).update(values)
        # What the nodes will see: shipped defaults, then the files, then bringup's overrides.
        params = shipped_rig_defaults()
        given = {**sections.get('/**', {}), **node_overrides(args, '')}
        unknown = sorted(k for k in given if k not in SPEC_BY_KEY and k != 'use_sim_time'
                         and not k.startswith('can.'))
        if unknown:
            _say(f'warning: the parameter files set unknown parameters {unknown} (ignored)')
        params.update({k: v for k, v in given.items() if k in SPEC_BY_KEY})
        rig_from_params(params)
        for name in node_names(args.mode):
            specs = {spec.key: spec for spec in NODE_PARAMETERS.get(name, ())}
            given = {**sections.get(name, {}), **node_overrides(args, name)}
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
