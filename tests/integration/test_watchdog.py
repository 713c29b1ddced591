# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Failures in the running graph: a controller crash mid-move, and a bad parameter file.

Each node runs in its own process, so that one of them can be killed (SIGKILL: a crash, no
clean shutdown) and started again. The graph runs in lockstep so that a loaded host slows it
down without changing its physics. Every wait is bounded; process groups are killed on teardown.
"""

from __future__ import annotations

import os
import re
import subprocess

import numpy as np
import pytest

pytest.importorskip('rclpy')

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.ros.realtime import thread_policies  # noqa: E402
from ccpr_ros.tools.graph_session import (executable, GraphClient, ros_environment,  # noqa: E402
                                          write_params_file)
from tests.support.graph import lockstep_graph as open_lockstep_graph  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
COMMAND_TIMEOUT = 0.1  # [s] sim_plant command_timeout (shipped ccpr.yaml), checked below
# [s] sim_plant lockstep_timeout: the wall-clock watchdog of a lockstep plant, longer than
# pd_controller.setpoint_wait, which a live controller may wait for its reference
LOCKSTEP_TIMEOUT = 5.0


class Watch:
    """carrier_position samples by their stamps (graph time)."""

    def __init__(self, client: GraphClient) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.samples: list[tuple[float, np.ndarray]] = []
        deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self._subscription = client.node.create_subscription(
            PointStamped, 'carrier_position', self._on_position, deep)

    def matched(self) -> bool:
        """Whether the plant's carrier_position publisher has been matched."""
        return self._subscription.get_publisher_count() > 0

    def _on_position(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.samples.append((stamp, np.array([msg.point.x, msg.point.y, msg.point.z])))

    def between(self, start: float, end: float = float('inf')) -> tuple[np.ndarray, np.ndarray]:
        kept = [(t, p) for t, p in self.samples if start <= t <= end]
        return np.array([t for t, _ in kept]), np.array([p for _, p in kept]).reshape(-1, 3)


def speeds(t: np.ndarray, p: np.ndarray, window: float = 0.05) -> np.ndarray:
    """Carrier speeds [m/s] over ``window`` of stamps."""
    out = []
    j = 0
    for i in range(len(t)):
        while t[i] - t[j] > window:
            j += 1
        if t[i] - t[j] >= 0.5 * window:
            out.append(np.linalg.norm(p[i] - p[j]) / (t[i] - t[j]))
    return np.array(out)


@pytest.fixture(scope='module')
def lockstep_graph(tmp_path_factory):
    with open_lockstep_graph(tmp_path_factory.mktemp('watchdog'), f'wtest{os.getpid()}', START,
                             bringup=False, client_name='wtest') as (graph, client):
        client.watch = Watch(client)
        client.spin_until(client.watch.matched, 30.0, 'the watch matched', check=graph.failed)
        yield graph, client


def test_lockstep_nodes_keep_normal_scheduling(lockstep_graph):
    """On simulated time nothing has a wall-clock deadline: the loop nodes do not ask for
    SCHED_FIFO (a FIFO lockstep loop would starve the reference chain it waits for). The
    real-time graph's FIFO is tested in test_nodes_bringup."""
    graph, _ = lockstep_graph
    for name in ('sim_plant', 'pd_controller', 'trajectory_generator', 'inverse_kinematics'):
        assert thread_policies(graph.processes[name].pid) == {(os.SCHED_OTHER, 0)}, name
        assert 'SCHED_FIFO' not in (graph.log_dir / f'{name}.log').read_text()


def test_shipped_command_timeout():
    from ccpr_ros.ros.params import shipped_node_defaults
    assert shipped_node_defaults('sim_plant')['command_timeout'] == COMMAND_TIMEOUT
    assert shipped_node_defaults('sim_plant')['lockstep_timeout'] == LOCKSTEP_TIMEOUT
    assert shipped_node_defaults('pd_controller')['setpoint_wait'] < LOCKSTEP_TIMEOUT


def _graph_seconds(client: GraphClient, seconds: float, wall_limit: float, graph) -> float:
    """Spin until ``seconds`` of graph time have passed and the carrier_position samples up to
    then are in (/clock can be taken before the positions queued behind it); return the time."""
    start = client.now_ns()
    client.spin_until(lambda: client.now_ns() - start >= seconds * 1e9, wall_limit,
                      f'{seconds} s of graph time', check=graph.failed)
    now = client.now_ns() * 1e-9
    watch = getattr(client, 'watch', None)
    if watch is not None:
        client.spin_until(lambda: watch.samples and watch.samples[-1][0] >= now - 0.01,
                          wall_limit, 'carrier_position up to now', check=graph.failed)
    return now


def call_service(client: GraphClient, srv_type, name: str, request, graph):
    """Call a service of the graph from the client node; return the response."""
    service = client.node.create_client(srv_type, name)
    client.spin_until(service.service_is_ready, 30.0, f'service {name}', check=graph.failed)
    future = service.call_async(request)
    client.spin_until(future.done, 30.0, f'answer of {name}', check=graph.failed)
    client.node.destroy_client(service)
    return future.result()


def test_controller_crash_mid_move(lockstep_graph):
    """A crashed controller: the plant's supervisor stops the carrier itself (controlled, within
    safety.braking_deceleration), holds it, and keeps holding after the controller comes back
    until ~/reset_faults; then nothing jumps, and the next goal is an ordinary move.

    Lockstep: the plant's watchdog runs on the wall clock; positions are judged in graph time
    (sim_plant's stamps)."""
    from std_srvs.srv import Trigger
    graph, client = lockstep_graph
    rig = load_rig()
    watch = client.watch
    client.send_goal(END, rig.world_frame)
    client.spin_until(lambda: client.status.accepted, 20.0, 'goal accepted', check=graph.failed)
    now = _graph_seconds(client, 1.0, 60.0, graph)  # cruising
    t, p = watch.between(now - 0.1)
    cruise = float(np.median(speeds(t, p)))
    assert cruise > 0.5 * rig.trajectory.max_speed, 'the carrier should be moving'

    log = graph.log_dir / 'sim_plant.log'
    log_before = len(log.read_text())
    killed = client.now_ns() * 1e-9
    graph.kill_node('pd_controller')

    # sim_plant notices within its timeout (it reports how long commands had been missing).
    client.spin_until(lambda: 'command watchdog: no valid command' in log.read_text()[log_before:],
                      10.0, 'the sim_plant watchdog', check=graph.failed)
    text = log.read_text()[log_before:]
    silent = float(re.search(r'no valid command for ([0-9.]+) s', text).group(1))
    print(f'watchdog tripped after {silent:.3f} s without commands '
          f'(lockstep_timeout {LOCKSTEP_TIMEOUT} s)')
    # Checked every command_timeout / 4 in lockstep, plus scheduling slack on a loaded host.
    assert LOCKSTEP_TIMEOUT <= silent <= LOCKSTEP_TIMEOUT + COMMAND_TIMEOUT / 4 + 0.25
    assert 'stopping the carrier' in text and 'latched until ~/reset_faults' in text
    client.spin_until(lambda: client.status.state == 'aborted', 30.0, 'the goal aborted',
                      check=graph.failed)

    # The controlled stop: from the cruise to rest within about |v| / a_brake, no faster than
    # it was going, then held still (not sinking, not coasting).
    stop_time = cruise / rig.safety.braking_deceleration
    now = _graph_seconds(client, stop_time + 0.6, 120.0, graph)
    t, p = watch.between(killed)
    v = speeds(t, p)
    assert v.max() <= max(cruise, rig.trajectory.max_speed) * 1.1 + 0.02
    t, p = watch.between(now - 0.3)
    drift = np.linalg.norm(p[-1] - p[0]) / (t[-1] - t[0])
    print(f'after the stop: drift {drift * 1e3:.2f} mm/s')
    assert drift < 0.005, f'not held: {drift:.4f} m/s'
    held = p[-1].copy()
    assert np.linalg.norm(held - END) > 0.1  # the move really was cut short

    # The controller comes back: the stop stays latched, the carrier stays where it is.
    graph.start_node('pd_controller')
    client.watch_commands()
    client.spin_until(client.loop_closed, 60.0, 'the loop closed again', check=graph.failed)
    now = _graph_seconds(client, 0.5, 60.0, graph)
    t, p = watch.between(now - 0.5)
    assert np.linalg.norm(p - held, axis=1).max() < 1e-3
    # ~/reset_faults: the commands blend in from the hold; the reference starts at the carrier.
    result = call_service(client, Trigger, f'/{graph.namespace}/sim_plant/reset_faults',
                          Trigger.Request(), graph)
    assert result.success and 'command watchdog' in result.message, result.message
    reset = client.now_ns() * 1e-9
    now = _graph_seconds(client, 1.0, 60.0, graph)
    t, p = watch.between(reset)
    v = speeds(t, p)
    moved = np.linalg.norm(p - held, axis=1).max()
    print(f'after the reset: moved {moved * 1e3:.2f} mm, peak speed {v.max() * 1e3:.1f} mm/s')
    # What moves is the carrier settling from the supervisor's hold (the measured winch angles)
    # onto the controller's reference (the rigid-rope inverse kinematics of the same point): the
    # ropes' stretch, a few millimetres for these tensions. Nothing like a chase (0.7-1.4 m/s
    # before the supervisor): the bound is trajectory.max_speed.
    assert moved < 5e-3 and v.max() < 0.1 * rig.trajectory.max_speed, \
        'the reset was not bumpless'

    # The next goal is an ordinary move: no faster than the limits allow, arrives, settles.
    restarted = client.now_ns() * 1e-9
    client.send_goal(END, rig.world_frame)
    client.spin_until(lambda: client.status.state == 'reached', 90.0, 'arrival after the reset',
                      check=graph.failed)
    arrived = _graph_seconds(client, 1.0, 60.0, graph) - 1.0
    t, p = watch.between(restarted)
    v = speeds(t, p)
    dt = np.maximum(np.diff(t), rig.control.period)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(steps <= 2.0 * dt + 1e-4), 'the carrier position jumped'
    print(f'the next move: peak speed {v.max():.3f} m/s (trajectory.max_speed '
          f'{rig.trajectory.max_speed} m/s)')
    # The elastic carrier overshoots the reference's speed a little (the PD tracks the winches,
    # the ropes stretch): 10 % is the margin.
    assert v.max() <= 1.1 * rig.trajectory.max_speed
    end = np.linalg.norm(p[t >= arrived + 0.5] - END, axis=1)
    assert len(end) and end.max() <= rig.trajectory.goal_tolerance, \
        f'not settled: {end.max() * 1e3:.1f} mm from the goal'


def test_bringup_with_a_bad_parameter_file_names_the_key(tmp_path):
    bad = tmp_path / 'bad.yaml'
    write_params_file(bad, {'carrier.mass': -5.0})
    result = subprocess.run([executable('ccpr_bringup'), 'sim', '--params-file', str(bad),
                             '--namespace', f'bad{os.getpid()}'], env=ros_environment(),
                            capture_output=True, text=True, timeout=90)
    assert result.returncode != 0
    output = result.stdout + result.stderr
    assert 'carrier.mass' in output, output[-2000:]
    assert 'Traceback' not in output
