# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ctl: the operator's command line of a running graph (no ``ros2`` command needed).

Each command calls a service the nodes offer, on the graph in ``--namespace`` (the plant is
whichever of sim_plant, sim_can and can_driver runs there)::

    ccpr_ctl status      safety state, latched faults, drive states, the goal under way
    ccpr_ctl enable      <plant>/enable true        (std_srvs/SetBool)
    ccpr_ctl disable     <plant>/enable false       (the carrier is braked to rest, brakes hold)
    ccpr_ctl reset       <plant>/reset_faults       (std_srvs/Trigger)
    ccpr_ctl home        <driver>/set_home          (Trigger; can_driver, sim_can)
    ccpr_ctl stop        trajectory_generator/stop  (Trigger: the move brakes to rest)
    ccpr_ctl configure   lifecycle configure of the driver (boot of the drives)
    ccpr_ctl activate    lifecycle activate of the driver (SYNC running, enable allowed)
    ccpr_ctl presets     the named goals (presets:) of the parameter files; no graph needed

Exit codes: 0 done; 1 refused by the node (its message is printed); 2 bad arguments; 3 no
answer within --timeout; 4 no graph (no node the command needs in the namespace).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Callable, Sequence

from ccpr_ros.ros import graph

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_TIMEOUT, EXIT_NO_GRAPH = 0, 1, 2, 3, 4
DEFAULT_TIMEOUT = 5.0  # [s] discovery of the graph and each answer
PLANTS = tuple(graph.PLANTS.values())
#: plants with CANopen drives: homing, lifecycle and drive states
DRIVERS = ('sim_can', 'can_driver')
COMMANDS = ('status', 'enable', 'disable', 'home', 'reset', 'stop', 'configure', 'activate',
            'presets')


class CtlError(Exception):
    """A command that cannot be done; ``code`` is the exit code."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def _say(text: str) -> None:
    print(text, flush=True)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    doc = __doc__.split('\n\n')
    parser = argparse.ArgumentParser(
        prog='ccpr_ctl', description=doc[0],
        epilog='\n\n'.join(doc[1:]), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('command', choices=COMMANDS, help='what to do (see below)')
    parser.add_argument('--namespace', default=graph.DEFAULT_NAMESPACE,
                        type=graph.namespace_argument,
                        help=f'namespace of the graph ({graph.DEFAULT_NAMESPACE})')
    parser.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT, metavar='S',
                        help=f'seconds to wait for the graph and for each answer '
                        f'({DEFAULT_TIMEOUT:g})')
    parser.add_argument('--params-file', action='append', dest='params_files', metavar='F',
                        help='presets: parameter file, repeatable (later files win; default: '
                        'the shipped ccpr.yaml)')
    args = parser.parse_args(argv)
    if not 0.0 < args.timeout <= 3600.0:
        parser.error(f'--timeout must be in (0, 3600] s, got {args.timeout:g}')
    args.namespace = graph.normalized_namespace(args.namespace)
    return args


def list_presets(files: Sequence[str] | None) -> list[tuple[str, list[float]]]:
    """The ``presets:`` of the ``/**`` sections of ``files`` (later files win), by name."""
    from ccpr_ros.core.rig.config import default_config_path, PRESETS
    from ccpr_ros.ros.params import file_sections

    found: dict[str, Any] = {}
    for path in files or [str(default_config_path())]:
        if not os.path.isfile(path):
            raise CtlError(EXIT_USAGE, f'--params-file {path!r} is not a file')
        for key, value in file_sections(path).get('/**', {}).items():
            if key.startswith(PRESETS):
                found[key[len(PRESETS):]] = value
    return sorted(found.items())


class Session:
    """A hidden node (its name starts with ``_``) in a context of its own, on the graph."""

    def __init__(self, namespace: str, timeout: float) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.namespace, self.timeout = namespace, timeout
        self.context = Context()
        rclpy.init(args=['--ros-args', '--disable-rosout-logs'], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f'_ccpr_ctl_{os.getpid()}', namespace=namespace,
                                      context=self.context, start_parameter_services=False,
                                      enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def spin_until(self, condition: Callable[[], Any], timeout: float | None = None) -> Any:
        """Spin until ``condition()`` is truthy (returned) or the time-out (``None``)."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            value = condition()
            if value or time.monotonic() >= deadline:
                return value or None
            self.executor.spin_once(timeout_sec=0.05)

    def graph_nodes(self) -> list[str]:
        """The node names in the namespace (hidden ones left out)."""
        return sorted(name for name, ns in self.node.get_node_names_and_namespaces()
                      if ns == self.namespace and not name.startswith('_'))

    def find_driver(self) -> str:
        """The plant, if it is a CAN driver (homing, lifecycle)."""
        plant = self.find(PLANTS, 'plant')
        if plant not in DRIVERS:
            raise CtlError(EXIT_NO_GRAPH, f'the plant in {self.namespace} is {plant}: no CAN '
                           f'driver ({" or ".join(DRIVERS)}), no drives to home or boot')
        return plant

    def find(self, candidates: Sequence[str], what: str) -> str:
        """The first of ``candidates`` running in the namespace (waits for discovery)."""
        found = self.spin_until(lambda: next((n for n in candidates
                                              if n in self.graph_nodes()), None))
        if found is None:
            running = self.graph_nodes()
            where = (f'only {", ".join(running)} there' if running else 'no ccpr graph there')
            raise CtlError(EXIT_NO_GRAPH, f'no {what} ({" or ".join(candidates)}) in '
                           f'{self.namespace} in ROS_DOMAIN_ID {self.context.get_domain_id()} '
                           f'within {self.timeout:g} s ({where})')
        return found

    def call(self, srv_type: Any, name: str, request: Any) -> Any:
        """Call the service ``name`` (relative to the namespace); its response."""
        client = self.node.create_client(srv_type, name)
        service = self.node.resolve_service_name(name)
        try:
            if not self.spin_until(client.service_is_ready):
                raise CtlError(EXIT_TIMEOUT, f'{service} is not offered (waited '
                               f'{self.timeout:g} s)')
            future = client.call_async(request)
            if not self.spin_until(future.done):
                raise CtlError(EXIT_TIMEOUT, f'no answer from {service} within '
                               f'{self.timeout:g} s')
            return future.result()
        finally:
            self.node.destroy_client(client)


def _answer(service: str, response: Any) -> int:
    text = response.message or ('done' if response.success else 'refused')
    if response.success:
        _say(f'{service}: {text}')
        return EXIT_OK
    print(f'ccpr_ctl: {service} refused: {text}', file=sys.stderr)
    return EXIT_REFUSED


def enable(session: Session, on: bool) -> int:
    from std_srvs.srv import SetBool
    plant = session.find(PLANTS, 'plant')
    return _answer(f'{plant}/enable {str(on).lower()}',
                   session.call(SetBool, f'{plant}/enable', SetBool.Request(data=on)))


def trigger(session: Session, node: str, service: str) -> int:
    from std_srvs.srv import Trigger
    return _answer(f'{node}/{service}', session.call(Trigger, f'{node}/{service}',
                                                     Trigger.Request()))


def transition(session: Session, label: str) -> int:
    """Lifecycle ``configure`` or ``activate`` of the driver, as ``ros2 lifecycle set``."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    driver = session.find_driver()
    ids = {'configure': Transition.TRANSITION_CONFIGURE,
           'activate': Transition.TRANSITION_ACTIVATE}
    before = session.call(GetState, f'{driver}/get_state', GetState.Request()).current_state
    done = {'configure': ('inactive', 'active'), 'activate': ('active',)}[label]
    if before.label in done:
        _say(f'{driver}: already {"configured" if label == "configure" else "active"} '
             f'({before.label})')
        return EXIT_OK
    request = ChangeState.Request(transition=Transition(id=ids[label], label=label))
    response = session.call(ChangeState, f'{driver}/change_state', request)
    after = session.call(GetState, f'{driver}/get_state', GetState.Request()).current_state
    if response.success:
        _say(f'{driver}: {label}: {before.label} -> {after.label}')
        return EXIT_OK
    print(f'ccpr_ctl: {driver}: {label} refused in state {before.label} (now {after.label}); '
          f'its log and the CAN bus diagnostics (ccpr_ctl status) say why', file=sys.stderr)
    return EXIT_REFUSED


def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def status(session: Session) -> int:
    """Print the safety state, latched faults, drive states and the goal under way."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from ccpr_ros.ros import qos
    plant = session.find(PLANTS, 'plant')
    seen: dict[str, Any] = {}
    drives: dict[str, Any] = {}
    prefix = f'{session.namespace.strip("/")}/{plant}: '
    session.node.create_subscription(DiagnosticStatus, 'safety_state',
                                     lambda msg: seen.__setitem__('safety', msg), qos.LATCHED)
    session.node.create_subscription(DiagnosticStatus, 'trajectory_generator/goal_status',
                                     lambda msg: seen.__setitem__('goal', msg), qos.LATCHED)

    def on_diagnostics(msg: Any) -> None:
        for item in msg.status:
            if item.name.startswith(prefix):
                task = item.name[len(prefix):]
                if task.startswith('drive ') or task in ('CAN bus', 'homing'):
                    drives[task] = item
                seen['diagnostics'] = True
    session.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics,
                                     qos.DIAGNOSTICS_PUB)
    if not session.spin_until(lambda: 'safety' in seen):
        raise CtlError(EXIT_TIMEOUT, f'no {session.namespace}/safety_state from {plant} within '
                       f'{session.timeout:g} s')
    wants_drives = plant in DRIVERS
    session.spin_until(lambda: 'goal' in seen and (not wants_drives or drives)
                       and set(graph.CONTROL_NODES) <= set(session.graph_nodes()),
                       min(session.timeout, 3.0))
    safety = _values(seen['safety'])
    running = session.graph_nodes()
    missing = [name for name in graph.CONTROL_NODES if name not in running]
    _say(f'graph {session.namespace}: {", ".join(running)}'
         + (f' (not running: {", ".join(missing)})' if missing else ''))
    _say(f'plant:   {plant}')
    _say(f'safety:  {safety.get("state", "?")} '
         f'({"enabled" if safety.get("enabled") == "True" else "disabled"}): '
         f'{seen["safety"].message}')
    _say(f'faults:  {safety.get("trips") or "none latched"}')
    if not wants_drives:
        _say(f'drives:  none ({plant} simulates the winches)')
    elif not drives:
        _say('drives:  no /diagnostics from the driver yet')
    else:
        for task in sorted(drives):
            item = drives[task]
            values = _values(item)
            state = f' [{values["state"]}]' if 'state' in values else ''
            level = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}.get(
                int.from_bytes(item.level, 'little') if isinstance(item.level, bytes)
                else int(item.level), '?')
            _say(f'  {task:<18} {level:<5}{state} {item.message}')
    goal = seen.get('goal')
    if goal is None:
        _say('goal:    none yet (no goal_status from trajectory_generator)')
    else:
        values = _values(goal)
        where = (' (' + ', '.join(values[axis] for axis in 'xyz') + ')'
                 if all(axis in values for axis in 'xyz') else '')
        _say(f'goal:    {values.get("state", "?")}{where}: {goal.message}')
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    if args.command == 'presets':
        presets = list_presets(args.params_files)
        if not presets:
            _say('no presets in the parameter files')
        width = max((len(name) for name, _ in presets), default=0)
        for name, value in presets:
            _say(f'{name:<{width}}  ' + '  '.join(f'{float(v):7.3f}' for v in value) + '  m')
        return EXIT_OK
    session = Session(args.namespace, args.timeout)
    try:
        if args.command == 'status':
            return status(session)
        if args.command in ('enable', 'disable'):
            return enable(session, args.command == 'enable')
        if args.command == 'reset':
            return trigger(session, session.find(PLANTS, 'plant'), 'reset_faults')
        if args.command == 'home':
            return trigger(session, session.find_driver(), 'set_home')
        if args.command == 'stop':
            return trigger(session, session.find(('trajectory_generator',),
                                                 'trajectory generator'), 'stop')
        return transition(session, args.command)
    finally:
        session.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_ctl``."""
    args = parse_args(argv)
    try:
        return run(args)
    except CtlError as exc:
        print(f'ccpr_ctl: {args.command}: {exc}', file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print('ccpr_ctl: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
