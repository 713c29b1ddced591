# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""A session with a running graph: start the sim graph as child processes, watch it and send it
goals from a node in this process, stop it.

:class:`Graph` runs the sim graph (``ccpr_bringup sim``, or each node on its own so that one can
be killed and restarted); :class:`GraphClient` is the in-process node that waits for the loop to
close and sends goals; :func:`ros_environment`, :func:`write_params_file` and :func:`executable`
prepare what the processes are started with. ``ccpr_demo``, the integration tests and the scripts
under ``scripts/`` use it. It lives among the tools, not the ROS adapters, as it runs the
package's console scripts under :mod:`ccpr_ros.tools.children` and listens with
:mod:`ccpr_ros.tools.goto`'s goal status listener.
"""

from __future__ import annotations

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
                                overrides_document)
from ccpr_ros.tools import children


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
        last, see :mod:`ccpr_ros.ros.graph`), each SIGKILLed after ``timeout``; their exit
        codes."""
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
        from ccpr_ros.ros.source_guard import SourceGuard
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
        # every topic it reads from its one legitimate publisher only (an intruder's fake
        # carrier must not fake what a test measures)
        self.sources = SourceGuard(self.node)
        self.sources.subscribe(PointStamped, 'carrier_position', self._on_position,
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
        self._command_sub = self.sources.subscribe(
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
            self._command_sub.destroy()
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
        self._setpoint_sub = self.sources.subscribe(
            MultiDOFJointTrajectory, 'carrier_setpoint', on_setpoint, qos.LOOP_SUB)

    def reference_live(self, lag: float = 0.02) -> bool:
        """Whether the trajectory generator publishes on the graph's clock (within ``lag`` s).

        On sim time a node stamps 0 until its first ``/clock``; a goal sent before it is live
        would start the move late.
        """
        live = self._setpoint_stamp > 0 and self.now_ns() - self._setpoint_stamp <= lag * 1e9
        if live:
            self._setpoint_sub.destroy()
        return live

    def watch_controller(self) -> None:
        """Follow the ``pd_controller``'s ``/diagnostics`` until :meth:`controller_tracking`."""
        from diagnostic_msgs.msg import DiagnosticArray

        from ccpr_ros.ros import qos
        from ccpr_ros.ros.source_guard import SourceGuard
        self._controller_mode: str | None = None
        name = f'{self.node.get_namespace().strip("/")}/pd_controller: control loop'

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                if status.name == name:
                    self._controller_mode = next(
                        (kv.value for kv in status.values if kv.key == 'mode'), None)
        self._controller_sub = SourceGuard(self.node, {'/diagnostics': 'pd_controller'}).subscribe(
            DiagnosticArray, '/diagnostics', on_diagnostics, qos.DIAGNOSTICS_PUB)

    def controller_tracking(self) -> bool:
        """Whether the controller tracks ``winch_setpoint`` (its ``/diagnostics`` mode).

        The loop closes before the inverse kinematics' ``winch_setpoint`` has reached the
        controller (which holds the measured position until it has): a goal sent in between
        would run its reference ahead of a carrier that does not move.
        """
        tracking = self._controller_mode == 'tracking'
        if tracking:
            self._controller_sub.destroy()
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
