# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The sim graph end to end: real rclpy nodes in separate processes over Fast DDS on localhost.

* the paper's move through ``ccpr_demo`` (graph, recording, CSV, figures) arrives within the
  goal tolerance and its tracking error stays within 1.5x the headless ``run_scenario`` of the
  same model and parameters;
* bad goals (outside, NaN, wrong frame, infeasible) are rejected while the move under way
  continues unchanged;
* a stream of goals on a moving circle at 20 Hz is followed with a bounded lag.

The graphs run in lockstep (sim_plant advances one control period per command and publishes
``/clock``, every node on sim time), so the results do not depend on how loaded the host is;
times below are graph (sim) time. Every wait is bounded; process groups are killed on teardown.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/conftest.py

import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.core.studies import report  # noqa: E402
from ccpr_ros.core.rig.config import default_config_dir, load_rig  # noqa: E402
from ccpr_ros.core.studies.scenario import load_scenario, run_scenario, scenario_rig  # noqa: E402
from ccpr_ros.tools.graph_session import GraphClient, ros_environment  # noqa: E402
from tests.support.graph import lockstep_graph  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
BAD_GOALS = {
    'outside': ((5.0, 0.6, -0.6), 'world', 'outside the workspace'),
    'nan': ((1.5, float('nan'), -0.6), 'world', 'not a finite'),
    'frame': ((1.5, 0.6, -0.6), 'map', "frame 'map'"),
    # Just below the top keep-out band the ropes are nearly horizontal: holding 5 kg there
    # needs about 380 N per rope, more than rope.tension_max.
    'infeasible': ((1.5, 0.6, -0.052), 'world', 'no feasible static tension'),
}


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


class Recorder:
    """Stamped carrier_setpoint and carrier_position samples, kept by the test client."""

    def __init__(self, client: GraphClient) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.setpoints: list[tuple[int, np.ndarray]] = []
        self.positions: list[tuple[int, np.ndarray]] = []
        self.statuses: list = []
        from diagnostic_msgs.msg import DiagnosticStatus

        from ccpr_ros.ros import qos
        self._subscriptions = [
            client.node.create_subscription(MultiDOFJointTrajectory, 'carrier_setpoint',
                                            self._on_setpoint, deep),
            client.node.create_subscription(PointStamped, 'carrier_position',
                                            self._on_position, deep),
            client.node.create_subscription(DiagnosticStatus,
                                            'trajectory_generator/goal_status',
                                            self.statuses.append, qos.LATCHED)]

    def matched(self) -> bool:
        """Whether the graph's publisher of each topic has been matched."""
        return all(sub.get_publisher_count() > 0 for sub in self._subscriptions)

    def _on_setpoint(self, msg) -> None:
        p = msg.points[0].transforms[0].translation
        self.setpoints.append((_stamp_ns(msg), np.array([p.x, p.y, p.z])))

    def _on_position(self, msg) -> None:
        self.positions.append((_stamp_ns(msg), np.array([msg.point.x, msg.point.y,
                                                         msg.point.z])))

    @staticmethod
    def arrays(samples, since: int = 0) -> tuple[np.ndarray, np.ndarray]:
        kept = [(t, p) for t, p in samples if t >= since]
        return (np.array([t for t, _ in kept], dtype=np.int64),
                np.array([p for _, p in kept]).reshape(-1, 3))


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    """A lockstep sim graph (elastic model, no wind) in its own namespace, and a client."""
    with lockstep_graph(tmp_path_factory.mktemp('graph'), f'itest{os.getpid()}', START,
                        bringup=True, client_name='itest') as (graph, client):
        client.recorder = Recorder(client)
        client.spin_until(client.recorder.matched, 30.0, 'the recorder matched',
                          check=graph.failed)
        yield graph, client


def _spin_graph_time(client: GraphClient, seconds: float, wall_limit: float, graph) -> None:
    start = client.now_ns()
    client.spin_until(lambda: client.now_ns() - start >= seconds * 1e9, wall_limit,
                      f'{seconds} s of graph time', check=graph.failed)


def _go(client: GraphClient, graph, goal, wall_limit: float = 90.0) -> None:
    rig = load_rig()
    client.send_goal(goal, rig.world_frame)
    client.spin_until(lambda: client.status.state == 'reached'
                      and np.linalg.norm(client.position - goal) <= rig.trajectory.goal_tolerance,
                      wall_limit, f'arrival at {list(goal)}', check=graph.failed)


# --- the paper's move through ccpr_demo ----------------------------------------------------------

@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo')
    env = ros_environment()
    result = subprocess.run([sys.executable, '-m', 'ccpr_ros.tools.demo', '--out', str(out),
                             '--namespace', f'demo{os.getpid()}'], env=env,
                            capture_output=True, text=True, timeout=240)
    return out, result


def test_paper_move_through_the_graph(demo_run):
    out, result = demo_run
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert 'arrived after' in result.stdout
    for name in ('timeseries.csv', 'fig6_tracking.png', 'fig7_deviation.png',
                 'fig8_forces_controls.png', 'recording/metadata.yaml'):
        assert (out / name).is_file(), name
    ts = report.read_csv(out / 'timeseries.csv')
    assert set(ts) == set(report.COLUMNS)
    rig = load_rig()
    final = np.array([ts['x'][-1], ts['y'][-1], ts['z'][-1]])
    assert np.linalg.norm(final - END) <= rig.trajectory.goal_tolerance
    # Samples at the control rate (lockstep: one joint_states per control period).
    assert np.median(np.diff(ts['t'])) == pytest.approx(rig.control.period, rel=1e-3)


def test_paper_move_tracks_like_the_headless_run(demo_run):
    out, result = demo_run
    assert result.returncode == 0, result.stderr[-3000:]
    scenario = load_scenario(default_config_dir() / 'scenarios' / 'paper.yaml')
    headless = run_scenario(scenario, scenario_rig(scenario, load_rig()))
    graph_ts = report.read_csv(out / 'timeseries.csv')
    # Same window as the headless run: from the goal (t = 0) for the scenario's duration.
    keep = graph_ts['t'] <= scenario.duration
    graph_summary = report.summarize({k: v[keep] for k, v in graph_ts.items()})
    reference = headless.summary
    for key in ('cartesian_error_max', 'cartesian_error_rms'):
        assert graph_summary[key] <= 1.5 * reference[key], (
            f'{key}: graph {graph_summary[key] * 1e3:.2f} mm, headless '
            f'{reference[key] * 1e3:.2f} mm')
    # It is the same physics: the graph's error is not implausibly small either (the wind
    # acts on it too: the paper scenario enables it).
    assert graph_summary['cartesian_error_max'] >= 0.2 * reference['cartesian_error_max']


# --- bad goals while moving ----------------------------------------------------------------------

def test_bad_goals_are_rejected_and_the_move_goes_on(graph):
    graph, client = graph
    rig = load_rig()
    recorder = client.recorder
    _go(client, graph, START)
    accepted = client.send_goal(END, rig.world_frame)
    client.spin_until(lambda: client.status.accepted, 30.0, 'goal accepted',
                      check=graph.failed)
    t_goal = _stamp_ns(accepted)
    _spin_graph_time(client, 0.8, 60.0, graph)  # cruising

    reasons = {}
    for name, (goal, frame, expected) in BAD_GOALS.items():
        _spin_graph_time(client, 0.02, 20.0, graph)  # a stamp of its own for each goal
        client.send_goal(goal, frame)
        client.spin_until(lambda: client.status.state is not None, 20.0,
                          f'status of the {name} goal', check=graph.failed)
        reasons[name] = client.status.rejection()
        assert client.status.state == 'rejected', (name, client.status.state)
        assert expected in reasons[name], (name, reasons[name])

    client.spin_until(lambda: np.linalg.norm(client.position - END)
                      <= rig.trajectory.goal_tolerance
                      and np.linalg.norm(recorder.setpoints[-1][1] - END) < 1e-9, 90.0,
                      'arrival at the first goal', check=graph.failed)

    # The reference after the goal is the unchanged straight trapezoid from START to END.
    t, p = Recorder.arrays(recorder.setpoints, since=t_goal)
    assert len(t) > 500
    direction = (END - START) / np.linalg.norm(END - START)
    rel = p - START
    off_line = np.linalg.norm(rel - np.outer(rel @ direction, direction), axis=1)
    assert off_line.max() < 2e-3, f'the reference left the line by {off_line.max()} m'
    along = rel @ direction
    assert np.all(np.diff(along) >= -1e-9), 'the reference went backwards'
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # No jump: consecutive setpoints are at most one period at max speed apart (1 % slack for
    # stamps), measured per graph-time interval.
    dt = np.diff(t) * 1e-9
    assert np.all(step <= rig.trajectory.max_speed * np.maximum(dt, rig.control.period) * 1.01
                  + 1e-9)
    assert along.max() == pytest.approx(np.linalg.norm(END - START), abs=1e-6)
    # Same plan as announced on acceptance: cruise speed and number of ticks (the generator
    # advances one control period per tick).
    announced = [float({kv.key: kv.value for kv in st.values}['duration'])
                 for st in recorder.statuses
                 if {kv.key: kv.value for kv in st.values}.get('state') == 'accepted'
                 and {kv.key: kv.value for kv in st.values}.get('stamp')
                 == f'{accepted.header.stamp.sec}.{accepted.header.stamp.nanosec:09d}']
    assert announced, 'no accepted status for the goal'
    # A tick that comes late (a /clock sample lost) advances the reference by the graph time
    # that passed, so the move is measured in graph time, not in ticks.
    periods = np.maximum(np.round(dt / rig.control.period), 1.0)
    moving = periods[step > 1e-12].sum()
    # (3 %: a loaded client misses some of the 500 setpoints a second it listens to, the first
    # ones after the goal among them: 1.3 % short measured with two CPU hogs)
    assert moving * rig.control.period == pytest.approx(announced[0], rel=0.03)
    assert (step / (periods * rig.control.period)).max() == pytest.approx(
        rig.trajectory.max_speed, rel=0.02)


# --- a moving object -----------------------------------------------------------------------------

RADIUS = 0.25       # [m]
OMEGA = 1.0         # [rad/s]: 0.25 m/s, 0.25 m/s^2 centripetal
CENTRE = np.array([1.5, 0.6, -0.6])
GOAL_PERIOD = 0.05  # [s]: goals at 20 Hz (graph time)


def circle(t: np.ndarray | float) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return np.stack([CENTRE[0] + RADIUS * np.cos(OMEGA * t), CENTRE[1] + RADIUS *
                     np.sin(OMEGA * t), np.full_like(t, CENTRE[2])], -1)


def time_lag(times: np.ndarray, positions: np.ndarray, t0: int) -> tuple[float, float]:
    """The delay tau [s] that best aligns the carrier with ``circle(t - tau)``, and the RMS
    distance [m] left after that shift (how well the shape is followed)."""
    t = (times - t0) * 1e-9
    taus = np.arange(0.0, 1.0, 0.005)
    rms = [np.sqrt(np.mean(np.sum((positions - circle(t - tau)) ** 2, axis=1))) for tau in taus]
    k = int(np.argmin(rms))
    return float(taus[k]), float(rms[k])


def test_follows_a_goal_stream_on_a_moving_circle(graph):
    graph, client = graph
    rig = load_rig()
    recorder = client.recorder
    _go(client, graph, circle(0.0))
    t0 = client.now_ns()
    sent = 0
    duration = 5.0
    while True:
        t = (client.now_ns() - t0) * 1e-9
        if t >= duration:
            break
        if t >= sent * GOAL_PERIOD:
            client.send_goal(circle(t), rig.world_frame)
            sent += 1
        client.executor.spin_once(timeout_sec=0.002)
        assert graph.failed() is None
    assert sent >= 0.9 * duration / GOAL_PERIOD, f'only {sent} goals in {duration} s'

    steady = t0 + int(2.0e9)  # after the start-up transient
    times, positions = Recorder.arrays(recorder.positions, since=steady)
    times, positions = times[times <= t0 + int(duration * 1e9)], positions[
        times <= t0 + int(duration * 1e9)]
    # Samples over the 3 s window at the control rate (1500); a client starved by a loaded host
    # misses some, and the fit of the delay needs a few hundred spread over the window.
    assert len(times) > 200 and (times[-1] - times[0]) * 1e-9 > 2.5
    tau, residual = time_lag(times, positions, t0)
    distance = np.linalg.norm(positions - circle((times - t0) * 1e-9), axis=1)
    print(f'circle: carrier {tau:.3f} s behind the object, {residual * 1e3:.1f} mm RMS off the '
          f'delayed circle; distance to the object p50 {np.median(distance) * 1e3:.1f} mm, '
          f'p95 {np.percentile(distance, 95) * 1e3:.1f} mm, max {distance.max() * 1e3:.1f} mm; '
          f'{sent} goals')
    # The stamped goals are a stream: the trajectory generator tracks the subject's predicted
    # moving state, so the carrier is on it, not behind it. Before (each goal planned to rest):
    # 0.16 s behind, 31 mm p50. Measured here: 5 ms behind, 1.3 mm p95 on a quiet host; with
    # two CPU hogs 13.7 mm p95 (5.1 mm RMS): this client plays the subject, and starved, it
    # sends its goals late and unevenly.
    assert np.percentile(distance, 95) <= 0.025, f'{np.percentile(distance, 95) * 1e3:.1f} mm'
    assert tau <= 0.05 and residual <= 0.010
    # At the subject's speed (within 40 % over every 0.1 s), never above the limit.
    span = (times[-1] - times[0]) * 1e-9
    speed = RADIUS * OMEGA
    dist = np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()
    assert dist / span == pytest.approx(speed, rel=0.1)
    edges = np.searchsorted(times, np.arange(times[0], times[-1], int(0.1e9)))
    window = [np.linalg.norm(positions[j] - positions[i]) / ((times[j] - times[i]) * 1e-9)
              for i, j in zip(edges, edges[1:]) if times[j] > times[i]]
    assert 0.6 * speed <= min(window) and max(window) <= min(1.4 * speed,
                                                             rig.trajectory.max_speed)


# --- ccpr_goto -----------------------------------------------------------------------------------

def _goto(namespace: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    from ccpr_ros.tools.graph_session import executable
    return subprocess.run([executable('ccpr_goto'), *args, '--namespace', namespace],
                          env=ros_environment(), capture_output=True, text=True,
                          timeout=timeout)


def test_goto_arrives_and_reports_rejections(graph):
    graph, client = graph
    rig = load_rig()
    target = np.array([1.5, 0.6, -0.7])
    result = _goto(graph.namespace, *map(str, target), '--timeout', '90')
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'arrived at' in result.stdout
    client.spin_for(0.2)
    assert np.linalg.norm(client.position - target) <= 2 * rig.trajectory.goal_tolerance

    result = _goto(graph.namespace, '5.0', '0.6', '-0.6')
    assert result.returncode == 1
    assert 'goal rejected' in result.stderr and 'outside the workspace' in result.stderr
    result = _goto(graph.namespace, '1.5', '0.6', '-0.6', '--frame', 'map')
    assert result.returncode == 1 and "frame 'map'" in result.stderr


def test_goto_without_a_graph_says_so():
    result = _goto(f'nobody{os.getpid()}', '1.5', '0.6', '-0.6', '--wait', '1', timeout=60.0)
    assert result.returncode == 4
    assert 'nothing subscribes to' in result.stderr and 'ccpr_bringup sim' in result.stderr
