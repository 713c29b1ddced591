# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_demo --out DIR``: the paper's move through the full ROS graph, recorded and plotted.

What it does, one line per phase:

1. writes the run's parameter file (``ccpr.yaml`` with the scenario's overrides: the paper's
   wind on, the plant starting at the scenario's start point);
2. starts the MCAP recorder and the sim graph (``ccpr_bringup sim``: trajectory_generator,
   inverse_kinematics, pd_controller and sim_plant, each in its own process, namespace
   ``ccpr``), and waits until the control loop is closed, the controller tracks the reference
   (its ``/diagnostics``) and the recorder has subscribed;
3. sends the scenario's goal on ``carrier_goal`` and shows the distance left;
4. runs on for ``--settle`` seconds after arrival, then stops the recorder and the graph;
5. rebuilds the time series from the recording and writes ``DIR/timeseries.csv``, the paper's
   Figs. 6-8 (``DIR/fig*.png``) and prints the summary.

DDS stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in the ``ROS_DOMAIN_ID``
of the environment. The recording (``DIR/recording``) opens in Foxglove and ``ros2 bag``.

SIGINT, SIGTERM or SIGHUP end the run: the recorder and the graph are stopped (the graph's
nodes one by one, the plant last). If the demo is killed outright, the kernel stops them
(:mod:`ccpr_ros.tools.children`).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from ccpr_ros.ros.graph import (clock_topic, graph_nodes, GraphNode, normalized_namespace,
                                overrides_document, recorder_arguments)
from ccpr_ros.tools import children


class RecorderDied(RuntimeError):
    """The recorder process ended before the demo stopped it."""

    def __init__(self, code: int | None, log: Path, when: str = 'during the run') -> None:
        self.code, self.log = code, Path(log)
        if code is not None and code < 0 and -code in signal.valid_signals():
            how, last = f'killed by {signal.Signals(-code).name}', ''
        else:  # it ended by itself: its last words say why
            how = f'exit code {code}'
            last = next((line.strip() for line in reversed(self._log_lines()) if line.strip()),
                        '')
        super().__init__(f'the recorder died {when} ({how}; log {self.log}'
                         + (f': {last}' if last else '') + ')')

    def _log_lines(self) -> list[str]:
        try:
            return self.log.read_text(errors='replace').splitlines()
        except OSError:
            return []


def ros_environment(domain_id: int | str | None = None) -> dict[str, str]:
    """The environment for graph processes: localhost-only DDS, the given (or current) domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('MPLBACKEND', 'Agg')
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def executable(name: str) -> str:
    """Path of a console script of this package (next to the interpreter, else on PATH)."""
    local = Path(sys.executable).with_name(name)
    if local.exists():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f'{name} is not installed (pip install -e . or colcon build)')
    return found


def write_params_file(path: Path, overrides: Mapping[str, Any],
                      node_overrides: Mapping[str, Mapping[str, Any]] | None = None,
                      source: Path | None = None) -> Path:
    """Copy a ROS parameter file with some flat keys changed (``disturbance.wind.enabled``)."""
    from ccpr_ros.core.rig.config import default_config_path

    doc = yaml.safe_load((source or default_config_path()).read_text())

    def put(section: dict, key: str, value: Any) -> None:
        *parents, leaf = key.split('.')
        for part in parents:
            section = section.setdefault(part, {})
        section[leaf] = value.tolist() if isinstance(value, np.ndarray) else value

    for key, value in overrides.items():
        put(doc['/**']['ros__parameters'], key, value)
    for node, values in (node_overrides or {}).items():
        section = doc.setdefault(f'/**/{node}', {}).setdefault('ros__parameters', {})
        for key, value in values.items():
            put(section, key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT the process group of ``proc``, then SIGKILL it after ``timeout``; return code."""
    children.stop_one(proc, signal.SIGINT, max(timeout, 0.01))
    return proc.returncode


class Graph:
    """The sim graph as child processes (:func:`ccpr_ros.tools.children.spawn`: each in its own
    session, SIGTERMed by the kernel if this process dies).

    ``bringup=True`` runs ``ccpr_bringup sim`` (one process for the graph); otherwise each node
    is started directly (``ros2 run``-style, with the arguments of :mod:`ccpr_ros.ros.graph`), so a
    test can kill and restart one node. ``lockstep``: the plant in lockstep, every node on the
    graph's clock (``/<namespace>/clock``).
    """

    def __init__(self, namespace: str, params_file: Path, model: str | None, env: dict,
                 log_dir: Path, bringup: bool = True, lockstep: bool = False) -> None:
        self.namespace = namespace
        self.params_file = Path(params_file)
        self.model = model
        self.env = env
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.bringup = bringup
        self.lockstep = lockstep
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs: list[Any] = []

    def _spawn(self, name: str, cmd: list[str], pass_fds: Sequence[int] = ()) -> subprocess.Popen:
        log = (self.log_dir / f'{name}.log').open('a')
        self._logs.append(log)
        proc = children.spawn(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL, pass_fds=tuple(pass_fds))
        self.processes[name] = proc
        return proc

    def nodes(self) -> list[GraphNode]:
        """The graph's nodes, in start order."""
        return graph_nodes('sim', self.namespace, lockstep=self.lockstep, model=self.model)

    def node_command(self, name: str, overrides_file: str | None = None,
                     extra: Sequence[str] = ()) -> list[str]:
        """The command line of one node (``overrides_file``: its
        :func:`~ccpr_ros.ros.graph.overrides_document`, after the parameter file)."""
        node = next(n for n in self.nodes() if n.name == name)
        files = [self.params_file] + ([overrides_file] if overrides_file else [])
        return [executable(name), '--ros-args', '-r',
                f'__ns:={normalized_namespace(self.namespace)}',
                *(x for rule in node.remappings for x in ('-r', ':='.join(rule))),
                *(x for path in files for x in ('--params-file', str(path))), *extra]

    def start(self) -> None:
        if self.bringup:
            cmd = [executable('ccpr_bringup'), 'sim', '--namespace', self.namespace,
                   '--params-file', str(self.params_file)]
            if self.model:
                cmd += ['--model', self.model]
            if self.lockstep:
                cmd += ['--lockstep']
            self._spawn('graph', cmd)
        else:
            for node in self.nodes():
                self.start_node(node.name)

    def start_node(self, name: str, extra: Sequence[str] = ()) -> subprocess.Popen:
        node = next(n for n in self.nodes() if n.name == name)
        fd = children.memory_file(f'ccpr_{name}_overrides',
                                  yaml.safe_dump(overrides_document([node])))
        try:
            return self._spawn(name, self.node_command(name, f'/proc/self/fd/{fd}', extra),
                               pass_fds=(fd,))
        finally:
            os.close(fd)

    def kill_node(self, name: str) -> None:
        """SIGKILL one node (a crash, no clean shutdown)."""
        proc = self.processes.pop(name)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5.0)

    def failed(self) -> str | None:
        """Name and exit code of a process that ended, if any."""
        for name, proc in self.processes.items():
            if proc.poll() is not None:
                return f'{name} exited with code {proc.returncode}'
        return None

    def log_tail(self, lines: int = 20) -> str:
        out = []
        for path in sorted(self.log_dir.glob('*.log')):
            text = path.read_text(errors='replace').splitlines()[-lines:]
            out.append(f'--- {path.name}\n' + '\n'.join(text))
        return '\n'.join(out)

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT the processes one after another in the reverse of the start order (the plant
        last, see :mod:`ccpr_ros.ros.graph`), each SIGKILLed after ``timeout``; their exit codes."""
        codes = children.stop_in_order(reversed(list(self.processes.items())), signal.SIGINT,
                                       timeout)
        self.processes.clear()
        for log in self._logs:
            log.close()
        self._logs.clear()
        return codes

    def __enter__(self) -> 'Graph':
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


class Phases:
    """``[k/n] text ... done (1.2 s)`` lines for a new user."""

    def __init__(self, total: int, quiet: bool = False) -> None:
        self.total = total
        self.k = 0
        self.quiet = quiet
        self.start = time.monotonic()
        self._phase_start = self.start

    def begin(self, text: str) -> None:
        self.k += 1
        self._phase_start = time.monotonic()
        if not self.quiet:
            print(f'[{self.k}/{self.total}] {self.elapsed():5.1f} s  {text} ...', flush=True)

    def note(self, text: str) -> None:
        if not self.quiet:
            print(f'               {text}', flush=True)

    def elapsed(self) -> float:
        return time.monotonic() - self.start


class GraphClient:
    """A node in this process that watches the graph and sends goals.

    ``use_sim_time``: on the graph's clock (``/<namespace>/clock``, see :mod:`ccpr_ros.ros.graph`).
    rclpy installs no signal handlers for it: Ctrl-C stays with the owner of the process.
    """

    def __init__(self, namespace: str, use_sim_time: bool = False,
                 name: str = 'ccpr_demo') -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions
        from geometry_msgs.msg import PointStamped

        from ccpr_ros.ros import qos
        from ccpr_ros.ros.diagnostics import ConsumerMatch
        from ccpr_ros.tools.goto import GoalStatusListener

        self._rclpy = rclpy
        self.context = Context()
        clock = ['-r', f'/clock:={clock_topic(namespace)}'] if use_sim_time else []
        rclpy.init(args=['--ros-args', '--disable-rosout-logs', *clock], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            f'{name}_{os.getpid()}', namespace=namespace, context=self.context,
            start_parameter_services=False,
            parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.position: np.ndarray | None = None
        self.positions: list[tuple[float, np.ndarray]] = []
        self.consumer = ConsumerMatch(self.node)
        self.goal_pub = self.command_publisher(PointStamped, 'carrier_goal')
        self.node.create_subscription(PointStamped, 'carrier_position', self._on_position,
                                      qos.STATE_SUB)
        self.status = GoalStatusListener(self.node)

    def command_publisher(self, msg_type: Any, topic: str) -> Any:
        """A publisher of the trajectory generator's ``topic`` (relative), which
        :meth:`commands_heard` waits for."""
        from ccpr_ros.ros import qos
        self.consumer.expect(topic)
        return self.node.create_publisher(msg_type, topic, qos.COMMAND_PUB)

    def commands_heard(self) -> bool:
        """Whether the trajectory generator has matched each of :meth:`command_publisher`'s
        publishers, as it reports (its ``/diagnostics``), and they it: a command sent before
        would be lost to it (:class:`ccpr_ros.ros.diagnostics.ConsumerMatch`)."""
        return self.consumer.matched() and self.goal_pub.get_subscription_count() > 0

    def _on_position(self, msg: Any) -> None:
        self.position = np.array([msg.point.x, msg.point.y, msg.point.z])
        self.positions.append((time.monotonic(), self.position))

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(end - time.monotonic(), 0.0)))

    def watch_commands(self) -> None:
        """Count ``motor_commands`` (raw, not deserialized) until :meth:`loop_closed` holds."""
        from sensor_msgs.msg import JointState

        from ccpr_ros.ros import qos
        self._commands: list[float] = []
        self._command_sub = self.node.create_subscription(
            JointState, 'motor_commands', lambda _: self._commands.append(time.monotonic()),
            qos.LOOP_SUB, raw=True)

    def loop_closed(self, count: int = 20, window: float = 0.5) -> bool:
        """Whether the controller answers the plant: ``count`` commands in the last ``window``.

        The plant publishes its initial state at once, before its first (possibly
        JIT-compiling) step, so ``carrier_position`` alone does not say that the loop runs.
        """
        now = time.monotonic()
        del self._commands[:-count]
        closed = (self.position is not None and len(self._commands) >= count
                  and now - self._commands[0] <= window)
        if closed:
            self.node.destroy_subscription(self._command_sub)
        return closed

    def spin_until(self, condition, timeout: float, what: str, check=None,
                   progress=None) -> float:
        """Spin until ``condition()``; raise ``TimeoutError`` naming ``what`` after ``timeout``.

        :param progress: called with the seconds waited so far (for a progress line).
        """
        start = time.monotonic()
        while not condition():
            waited = time.monotonic() - start
            if check is not None:
                problem = check()
                if problem:
                    raise RuntimeError(f'while waiting for {what}: {problem}')
            if waited > timeout:
                raise TimeoutError(f'no {what} after {timeout:.0f} s')
            if progress is not None:
                progress(waited)
            self.executor.spin_once(timeout_sec=0.02)
        return time.monotonic() - start

    def watch_setpoints(self) -> None:
        """Keep the stamp of the newest ``carrier_setpoint`` until :meth:`reference_live`."""
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        from ccpr_ros.ros import qos
        self._setpoint_stamp = 0

        def on_setpoint(msg: Any) -> None:
            self._setpoint_stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        self._setpoint_sub = self.node.create_subscription(
            MultiDOFJointTrajectory, 'carrier_setpoint', on_setpoint, qos.LOOP_SUB)

    def reference_live(self, lag: float = 0.02) -> bool:
        """Whether the trajectory generator publishes on the graph's clock (within ``lag`` s).

        On sim time a node stamps 0 until its first ``/clock``; a goal sent before it is live
        would start the move late.
        """
        live = self._setpoint_stamp > 0 and self.now_ns() - self._setpoint_stamp <= lag * 1e9
        if live:
            self.node.destroy_subscription(self._setpoint_sub)
        return live

    def watch_controller(self) -> None:
        """Follow the ``pd_controller``'s ``/diagnostics`` until :meth:`controller_tracking`."""
        from diagnostic_msgs.msg import DiagnosticArray

        from ccpr_ros.ros import qos
        self._controller_mode: str | None = None
        name = f'{self.node.get_namespace().strip("/")}/pd_controller: control loop'

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                if status.name == name:
                    self._controller_mode = next(
                        (kv.value for kv in status.values if kv.key == 'mode'), None)
        self._controller_sub = self.node.create_subscription(
            DiagnosticArray, '/diagnostics', on_diagnostics, qos.DIAGNOSTICS_PUB)

    def controller_tracking(self) -> bool:
        """Whether the controller tracks ``winch_setpoint`` (its ``/diagnostics`` mode).

        The loop closes before the inverse kinematics' ``winch_setpoint`` has reached the
        controller (which holds the measured position until it has): a goal sent in between
        would run its reference ahead of a carrier that does not move.
        """
        tracking = self._controller_mode == 'tracking'
        if tracking:
            self.node.destroy_subscription(self._controller_sub)
        return tracking

    def subscribed(self, topics: Sequence[str], node_name: str) -> bool:
        """Whether ``node_name`` has subscribed to every topic (fully qualified)."""
        return all(any(info.node_name == node_name
                       for info in self.node.get_subscriptions_info_by_topic(t))
                   for t in topics)

    def send_goal(self, goal: Sequence[float], frame: str, ahead: float = 0.0) -> Any:
        """Publish ``goal``, stamped now plus ``ahead`` [s]: under sim time the trajectory
        generator takes a goal at its stamp plus its ``command_delay``, so a client whose view
        of a lockstep clock lags stamps ahead to have it taken at a tick of its choosing."""
        from geometry_msgs.msg import PointStamped
        from rclpy.duration import Duration
        msg = PointStamped()
        msg.header.frame_id = frame
        msg.header.stamp = (self.node.get_clock().now() + Duration(seconds=ahead)).to_msg()
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in goal)
        self.status.expect(msg)
        self.goal_pub.publish(msg)
        return msg

    def now_ns(self) -> int:
        """The graph's ROS time [ns] (sim time when ``use_sim_time``)."""
        return self.node.get_clock().now().nanoseconds

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ccpr_demo', description='The paper\'s move through the full ROS graph: '
        'recording (MCAP), time series, Figs. 6-8 and a summary.',
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='out/demo', help='output folder (default: %(default)s)')
    parser.add_argument('--scenario', default=None,
                        help='scenario YAML (default: the shipped scenarios/paper.yaml)')
    parser.add_argument('--model', choices=('paper', 'elastic'), default=None,
                        help="plant model (default: the scenario's)")
    parser.add_argument('--namespace', default='ccpr', help='graph namespace (default: ccpr)')
    parser.add_argument('--settle', type=float, default=1.0,
                        help='seconds to run on after arrival (default: 1)')
    parser.add_argument('--timeout', type=float, default=30.0,
                        help='seconds allowed for the move (default: 30)')
    parser.add_argument('--real-time', action='store_true',
                        help='run sim_plant on the wall clock (default: lockstep, one control '
                             'period per command on /clock, so a loaded host slows the run '
                             'down instead of changing its result)')
    parser.add_argument('--no-bringup', action='store_true',
                        help='start the four nodes directly instead of through ccpr_bringup')
    return parser


def _clean_outputs(out: Path) -> None:
    if (out / 'recording').exists():
        shutil.rmtree(out / 'recording')
    for name in ('timeseries.csv', 'summary.txt'):
        (out / name).unlink(missing_ok=True)
    for figure in out.glob('fig*.png'):
        figure.unlink()


def run_demo(args: argparse.Namespace) -> int:
    """The demo; returns the process exit code."""
    from ccpr_ros.ros import recording
    from ccpr_ros.core.rig.config import default_config_dir, load_rig
    from ccpr_ros.core.studies.scenario import load_scenario, scenario_rig
    from ccpr_ros.tools.goto import move_time, Progress

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _clean_outputs(out)
    scenario_path = Path(args.scenario or default_config_dir() / 'scenarios' / 'paper.yaml')
    scenario = load_scenario(scenario_path)
    model = args.model or scenario.model
    rig = scenario_rig(scenario, load_rig(), {'plant.model': model})
    ns = args.namespace.strip('/')
    phases = Phases(5)
    domain = os.environ.get('ROS_DOMAIN_ID', '0')

    phases.begin(f'parameters: {scenario_path.name} ({scenario.name}), model {model}, '
                 f'wind {"on" if rig.disturbance.wind_enabled else "off"}')
    overrides = {**scenario.parameters, 'plant.model': model}
    plant = {'initial_position': scenario.start}
    if not args.real_time:
        overrides['use_sim_time'] = True
        plant.update(lockstep=True, publish_clock=True)
    # The scenario is an experiment re-enacted as run_scenario flies it (the paper's move under
    # the paper's wind, which no rope check passes): the trajectory generator flies it unchecked.
    params_file = write_params_file(out / 'params.yaml', overrides, {
        'sim_plant': plant, 'trajectory_generator': {'rope_check': False}})
    phases.note(f'{params_file}')

    env = ros_environment()
    phases.begin(f'starting the recorder and the sim graph (namespace /{ns}, '
                 f'ROS_DOMAIN_ID {domain}, localhost only)')
    log_dir = out / 'logs'
    if log_dir.exists():
        shutil.rmtree(log_dir)
    log_dir.mkdir(parents=True)
    recorder_log = log_dir / 'recorder.log'
    with recorder_log.open('w') as log:
        recorder = children.spawn(
            [sys.executable, *recorder_arguments(str(out / 'recording'),
                                                 None if args.real_time else clock_topic(ns))],
            env=env, stdout=subprocess.DEVNULL, stderr=log, stdin=subprocess.DEVNULL)
    graph = Graph(ns, params_file, model, env, log_dir, bringup=not args.no_bringup,
                  lockstep=not args.real_time)
    client = None
    recorder_died: RecorderDied | None = None
    start_ns = end_ns = None

    def check() -> str | None:
        """What ended the run: a dead recorder (nothing would record the rest), a graph process."""
        if recorder.poll() is not None:
            raise RecorderDied(recorder.returncode, recorder_log)
        return graph.failed()

    try:
        graph.start()
        client = GraphClient(ns, use_sim_time=not args.real_time)
        client.watch_commands()
        client.watch_setpoints()
        client.watch_controller()
        waiting = Progress(quiet=False, stream=sys.stdout, every=5.0)
        waited = client.spin_until(
            client.loop_closed, 90.0,
            f'closed control loop (carrier_position and motor_commands flowing in /{ns})',
            check=check, progress=lambda s: waiting.show(
                f'               waiting for the control loop (the plant compiles its model '
                f'on first use) {s:4.1f} s'))
        waiting.done('')
        client.spin_until(client.reference_live, 30.0, 'carrier_setpoint on the graph clock',
                          check=check)
        client.spin_until(client.controller_tracking, 30.0,
                          'pd_controller tracking winch_setpoint (its /diagnostics)', check=check)
        needed = recording.relevant_topics(ns) + ([] if args.real_time else [clock_topic(ns)])
        client.spin_until(lambda: client.subscribed(needed, recording.RECORDER_NODE), 30.0,
                          'recorder subscriptions', check=check)
        client.spin_until(client.commands_heard, 30.0,
                          'the trajectory generator on carrier_goal', check=check)
        client.spin_for(0.3)  # let the recorder's readers match every writer
        phases.note(f'graph up in {waited:.1f} s, carrier at '
                    f'{np.round(client.position, 4).tolist()} m; recording '
                    f'{len(needed)}+ topics to {out / "recording"}')

        goal = scenario.goal
        distance0 = float(np.linalg.norm(goal - client.position))
        expected = move_time(distance0, rig.trajectory.max_speed,
                             rig.trajectory.max_acceleration)
        phases.begin(f'moving {np.round(client.position, 3).tolist()} -> {goal.tolist()} m '
                     f'({distance0:.3f} m, about {expected:.1f} s)')
        goal_msg = client.send_goal(goal, rig.world_frame)
        start_ns = goal_msg.header.stamp.sec * 10**9 + goal_msg.header.stamp.nanosec
        sent = time.monotonic()
        progress = Progress(quiet=False, stream=sys.stdout)
        tolerance = rig.trajectory.goal_tolerance
        while True:
            client.spin_for(0.02)
            elapsed = time.monotonic() - sent
            rejection = client.status.rejection()
            if rejection:
                raise RuntimeError(f'the goal was refused: {rejection}')
            problem = check()
            if problem:
                raise RuntimeError(problem)
            left = float(np.linalg.norm(goal - client.position))
            if left <= tolerance and client.status.accepted:
                break
            if elapsed > args.timeout:
                raise TimeoutError(f'the carrier is still {left * 1e3:.1f} mm from the goal '
                                   f'after {args.timeout:.0f} s')
            done = min(max(1.0 - left / distance0, 0.0), 1.0) if distance0 else 1.0
            progress.show(f'               [{"#" * int(30 * done):<30}] {left:.3f} m left, '
                          f'{elapsed:4.1f} s')
        arrived_ns = client.node.get_clock().now().nanoseconds
        graph_time = (arrived_ns - start_ns) * 1e-9
        progress.done(f'               arrived after {graph_time:.2f} s of graph time '
                      f'({elapsed:.1f} s wall), {left * 1e3:.2f} mm from the goal; '
                      f'running on {args.settle:.1f} s')
        # Settle in graph time (sim time in lockstep), bounded in wall time.
        client.spin_until(lambda: client.node.get_clock().now().nanoseconds - arrived_ns
                          >= args.settle * 1e9, 30.0 + 10.0 * args.settle,
                          'graph time passing after arrival', check=check)
        end_ns = client.node.get_clock().now().nanoseconds
    except RecorderDied as exc:
        recorder_died = exc  # stop the graph, then keep what the recording holds
    finally:
        phases.begin('stopping the recorder and the graph')
        recorder_code = stop_process(recorder, timeout=15.0)
        codes = graph.stop()
        if client is not None:
            client.close()
        bad = {k: v for k, v in codes.items() if v not in (0, -signal.SIGINT, 130)}
        if bad:
            phases.note(f'unclean exit: {bad} (logs in {log_dir})')
        if recorder_died is None and recorder_code not in (0, -signal.SIGINT):
            recorder_died = RecorderDied(recorder_code, recorder_log, 'when it was stopped')
        if recorder_died is not None:
            phases.note(str(recorder_died))

    phases.begin('time series, figures and summary from the recording')
    if recorder_died is None:
        _outputs_from_recording(out, rig, ns, model, start_ns, end_ns, phases)
        print(f'\ndone in {phases.elapsed():.1f} s; outputs in {out}/')
        return 0
    # A dead recorder left a bag of everything up to its last flush: keep what it holds.
    if start_ns is None:
        try:
            held = sum(n for _, n in recording.topic_summary(out / 'recording').values())
        except FileNotFoundError:
            held = 0
        outcome = (f'no time series: the recorder died before the move started (the recording '
                   f'holds {held} messages, none of the move)')
    else:
        try:
            t_end = _outputs_from_recording(out, rig, ns, model, start_ns, end_ns, phases,
                                            partial=str(recorder_died))
            outcome = (f'the time series and figures in {out}/ are from the partial recording '
                       f'(up to t = {t_end:.2f} s)')
        except (ValueError, FileNotFoundError) as exc:
            outcome = f'no time series from the partial recording: {exc}'
    print(f'ccpr_demo: error: {recorder_died}; {outcome}', file=sys.stderr)
    return 1


def _outputs_from_recording(out: Path, rig: Any, ns: str, model: str, start_ns: int | None,
                            end_ns: int | None, phases: Phases, partial: str | None = None
                            ) -> float:
    """``timeseries.csv``, the figures and ``summary.txt`` from ``out/recording``; print the
    summary and return the time series' last ``t`` [s].

    :param partial: why the recording ends early (said in the summary and the figures' title).
    :raises ValueError: if the recording lacks the time series (a topic has no messages).
    :raises FileNotFoundError: if there is no recording.
    """
    from ccpr_ros.ros import recording
    from ccpr_ros.core.studies import report

    counts = recording.topic_summary(out / 'recording')
    total = sum(n for _, n in counts.values())
    phases.note(f'{total} messages on {len(counts)} topics in {out / "recording"}')
    ts = recording.read_timeseries(out / 'recording', rig, ns, start_ns=start_ns, end_ns=end_ns)
    csv_path = report.write_csv(ts, out / 'timeseries.csv')
    title = f'(ROS graph, {model} model{", partial recording" if partial else ""})'
    figures = report.save_figures(ts, out, voltage_limit=rig.motor.voltage_limit, title=title)
    summary = report.format_summary(report.summarize(ts))
    if partial:
        summary = (f'PARTIAL RECORDING: {partial}; the time series ends at '
                   f't = {ts["t"][-1]:.2f} s.\n{summary}')
    (out / 'summary.txt').write_text(summary + '\n')
    phases.note(f'{csv_path} ({recording.timeseries_summary(ts)})')
    for figure in figures:
        phases.note(str(figure))
    print()
    print(summary)
    return float(ts['t'][-1])


def _interrupt(signum, frame) -> None:
    """The first SIGINT, SIGTERM or SIGHUP ends the run (the ``finally`` of :func:`run_demo`
    stops the recorder and the graph); later ones are ignored, so they cannot cut that short."""
    for sig in children.STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ccpr_demo``; returns the process exit code."""
    from ccpr_ros.core.rig.errors import CcprError

    args = _parser().parse_args(argv)
    for sig in children.STOP_SIGNALS:
        signal.signal(sig, _interrupt)
    try:
        return run_demo(args)
    except (CcprError, RuntimeError, TimeoutError, FileNotFoundError, ValueError) as exc:
        print(f'ccpr_demo: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('ccpr_demo: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
