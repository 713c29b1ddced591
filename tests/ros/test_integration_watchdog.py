# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Failures in the running graph: a controller crash mid-move, and a bad parameter file.

Each node runs in its own process, so that one of them can be killed (SIGKILL: a crash, no
clean shutdown) and started again. The graph runs in lockstep so that a loaded host slows it
down without changing its physics. Every wait is bounded; process groups are killed on teardown.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/ros/conftest.py

import re  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.core.config import load_rig  # noqa: E402
from ccpr_ros.realtime import thread_policies  # noqa: E402
from ccpr_ros.tools.demo import (executable, GraphClient, ros_environment,  # noqa: E402
                                 write_params_file)
from graph_harness import lockstep_graph as open_lockstep_graph  # noqa: E402  (tests/ros on path)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
COMMAND_TIMEOUT = 0.1  # [s] sim_plant command_timeout (shipped ccpr.yaml), checked below
# [s] sim_plant lockstep_timeout: the wall-clock watchdog of a lockstep plant, longer than
# pd_controller.setpoint_wait, which a live controller may wait for its reference
LOCKSTEP_TIMEOUT = 1.0


class Watch:
    """carrier_position samples by their stamps (graph time)."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.samples: list[tuple[float, np.ndarray]] = []
        self.errors: list[tuple[float, str]] = []
        deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        client.node.create_subscription(PointStamped, 'carrier_position', self._on_position,
                                        deep)
        client.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                        20)

    def _on_position(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.samples.append((stamp, np.array([msg.point.x, msg.point.y, msg.point.z])))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if 'sim_plant' in status.name and 'watchdog' in status.name \
                    and status.level == status.ERROR:
                self.errors.append((time.time(), status.message))

    def between(self, start: float, end: float = float('inf')) -> tuple[np.ndarray, np.ndarray]:
        kept = [(t, p) for t, p in self.samples if start <= t <= end]
        return np.array([t for t, _ in kept]), np.array([p for _, p in kept]).reshape(-1, 3)


def step_response(gap: float, model: str = 'elastic', duration: float = 2.0):
    """The PD holding a reference ``gap`` [m] away (along the move) from a carrier at rest, in
    the headless model: the largest jump the trajectory generator leaves a restarted controller
    (``replan_error``). Returns ``(t, p, target)``."""
    from ccpr_ros.core import kinematics
    from ccpr_ros.core.control import PdController
    from ccpr_ros.core.plants import make_plant
    rig = load_rig()
    plant, controller = make_plant(model, rig), PdController.from_rig(rig)
    plant.reset(START + 0.5 * (END - START))
    target = plant.state.position + gap * (END - START) / np.linalg.norm(END - START)
    theta_ref = kinematics.winch_angles(target, rig)
    t, p = [], []
    for k in range(int(duration / rig.control.period)):
        state = plant.state
        u, _ = controller.command(theta_ref, np.zeros(4), state.theta, state.theta_dot)
        state = plant.step(u, rig.control.period)
        t.append(state.t)
        p.append(state.position)
    return np.array(t), np.array(p), target


def step_response_peak_speed(gap: float) -> float:
    """Peak carrier speed [m/s] (50 ms windows) of :func:`step_response`."""
    t, p, _ = step_response(gap)
    return float(speeds(t, p).max())


def step_response_overshoot(gap: float, tolerance: float) -> float:
    """How far [m] the carrier of :func:`step_response` strays from the target from 0.1 s after
    it first comes within ``tolerance`` of it (the elastic ropes ring under the PD)."""
    t, p, target = step_response(gap)
    distance = np.linalg.norm(p - target, axis=1)
    arrived = t[np.argmax(distance <= tolerance)]
    return float(distance[t >= arrived + 0.1].max())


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
        client.spin_for(0.5)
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
    from ccpr_ros.params import shipped_node_defaults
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


def test_controller_crash_mid_move(lockstep_graph):
    """Lockstep: the plant's watchdog runs on the wall clock and, once tripped, the plant keeps
    stepping with zero voltage; positions are judged in graph time (sim_plant's stamps)."""
    graph, client = lockstep_graph
    rig = load_rig()
    watch = client.watch
    client.send_goal(END, rig.world_frame)
    client.spin_until(lambda: client.status.accepted, 20.0, 'goal accepted', check=graph.failed)
    now = _graph_seconds(client, 1.0, 60.0, graph)  # cruising
    t, p = watch.between(now - 0.1)
    assert np.median(speeds(t, p)) > 0.2, 'the carrier should be moving'

    log = graph.log_dir / 'sim_plant.log'
    log_before = len(log.read_text())
    graph.kill_node('pd_controller')

    # sim_plant notices within its timeout (it reports how long commands had been missing).
    client.spin_until(lambda: 'no valid motor_commands' in log.read_text()[log_before:],
                      10.0, 'the sim_plant watchdog', check=graph.failed)
    text = log.read_text()[log_before:]
    silent = float(re.search(r'no valid motor_commands for ([0-9.]+) s', text).group(1))
    print(f'watchdog tripped after {silent:.3f} s without commands '
          f'(lockstep_timeout {LOCKSTEP_TIMEOUT} s)')
    # Checked every command_timeout / 4 in lockstep, plus scheduling slack on a loaded host.
    assert LOCKSTEP_TIMEOUT <= silent <= LOCKSTEP_TIMEOUT + COMMAND_TIMEOUT / 4 + 0.25
    assert 'zero voltage' in text

    # Zero voltage: nothing drives the carrier; the back-EMF of the shorted motors brakes it.
    now = _graph_seconds(client, 0.4, 60.0, graph)
    t, p = watch.between(now - 0.2)
    # What still moves is the elastic ropes ringing down (37 Hz, a few per cent damping) and
    # the slow sag against the back-EMF: the net drift over the last 0.2 s is below 10 % of the
    # cruise speed.
    drift = np.linalg.norm(p[-1] - p[0]) / (t[-1] - t[0])
    print(f'drift with zero voltage: {drift:.4f} m/s')
    assert drift < 0.1 * rig.trajectory.max_speed, f'still driven: {drift:.3f} m/s'
    assert np.linalg.norm(p[-1] - END) > 0.1  # the move really was cut short

    restarted = client.now_ns() * 1e-9
    graph.start_node('pd_controller')
    client.spin_until(lambda: np.linalg.norm(client.position - END)
                      <= rig.trajectory.goal_tolerance, 90.0, 'arrival after the restart',
                      check=graph.failed)
    arrived = _graph_seconds(client, 1.5, 60.0, graph) - 1.5
    t, p = watch.between(restarted)
    # No jump: the carrier moves continuously, no faster than the trajectory limits allow,
    # and settles on the held reference.
    v = speeds(t, p)
    dt = np.maximum(np.diff(t), rig.control.period)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(steps <= 2.0 * dt + 1e-4), 'the carrier position jumped'
    settled = p[t >= arrived + 0.1]
    overshoot = float(np.linalg.norm(settled - END, axis=1).max()) if len(settled) else np.inf
    print(f'restart: at the goal {arrived - restarted:.2f} s (graph time) after the restart, '
          f'peak speed {v.max():.3f} m/s (trajectory.max_speed {rig.trajectory.max_speed}), '
          f'{overshoot * 1e3:.1f} mm from the goal after arrival')
    # The trajectory generator re-plans from the carrier when the reference ran away from it
    # (replan_error), so the restarted controller follows a fresh plan instead of chasing the
    # old reference saturated (1.16 m/s before the re-plan existed). What it may still meet is
    # a reference about replan_error away: no faster than the model's PD step response to that
    # gap (0.58 m/s for 5 cm), with 25 % for the gap growing during the 0.2 s between two
    # re-plans (measured 0.57-0.63 m/s; the bound stays far below the 1.16 m/s of a chase).
    from ccpr_ros.params import shipped_node_defaults
    gap = shipped_node_defaults('trajectory_generator')['replan_error']
    bound = 1.25 * step_response_peak_speed(gap)
    print(f'peak speed bound {bound:.3f} m/s (PD step response to {gap} m)')
    assert v.max() <= bound, f'rushed at {v.max():.2f} m/s (bound {bound:.2f} m/s)'
    # The same gap bounds how far it strays once it first reached the goal: the headless PD's
    # step response to replan_error rings out to 28 mm (measured here 5-11 mm, as the gap a
    # restart meets is usually smaller); and it ends within goal_tolerance.
    stray = 1.25 * step_response_overshoot(gap, rig.trajectory.goal_tolerance)
    assert overshoot <= stray, f'{overshoot * 1e3:.1f} mm off (bound {stray * 1e3:.1f} mm)'
    end = np.linalg.norm(p[t >= arrived + 1.2] - END, axis=1)
    assert len(end) and end.max() <= rig.trajectory.goal_tolerance, \
        f'not settled: {end.max() * 1e3:.1f} mm from the goal 1.2 s after arrival'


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
