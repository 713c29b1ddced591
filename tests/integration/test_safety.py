# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The graph tried as an attacker, a clumsy operator and a loaded machine would try it.

Each test is one way a command, a value or a fault could reach the motors; each asserts the safe
outcome with numbers: the carrier inside the safety envelope, its speed and rope tensions within
bounds, nothing non-finite, the cause named. One process per node (so a node can be stopped or
a rogue added); lockstep, so a loaded host slows the graph down without changing its physics,
except the stall test, which is about wall-clock time. Every wait is bounded.
"""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')

from ccpr_ros.core.model import kinematics  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.safety.envelope import Envelope  # noqa: E402
from ccpr_ros.core.model.statics import required_rope_force, tension_distribution  # noqa: E402
from ccpr_ros.tools.graph_session import (Graph, GraphClient, ros_environment,  # noqa: E402
                                          write_params_file)
from tests.support.graph import lockstep_graph, rogue_node  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])


class Monitor:
    """What the test sees of the rig: carrier positions, rope tensions and the supervisor's
    state, each with its graph stamp [s]."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.positions: list[tuple[float, np.ndarray]] = []
        self.tensions: list[tuple[float, np.ndarray]] = []
        self.states: list[tuple[str, str]] = []
        self.warnings: list[str] = []  # '/diagnostics' statuses above OK: 'name: message'
        node = client.node
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda msg: self.warnings.extend(
            f'{s.name}: {s.message}' for s in msg.status if s.level != s.OK), 50)
        node.create_subscription(PointStamped, 'carrier_position', self._on_position, deep)
        node.create_subscription(JointState, 'cable_states', self._on_cables, deep)
        node.create_subscription(
            DiagnosticStatus, 'safety_state', self._on_state,
            QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))

    @staticmethod
    def _stamp(msg) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_position(self, msg) -> None:
        self.positions.append((self._stamp(msg), np.array([msg.point.x, msg.point.y,
                                                           msg.point.z])))

    def _on_cables(self, msg) -> None:
        self.tensions.append((self._stamp(msg), np.array(msg.effort)))

    def _on_state(self, msg) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        self.states.append((values['state'], msg.message))

    @property
    def state(self) -> str | None:
        return self.states[-1][0] if self.states else None

    def between(self, samples, start: float, end: float = float('inf')):
        kept = [(t, x) for t, x in samples if start <= t <= end]
        return np.array([t for t, _ in kept]), np.array([x for _, x in kept])


def speeds(t: np.ndarray, p: np.ndarray, window: float = 0.05) -> np.ndarray:
    """Carrier speeds [m/s] over ``window`` of stamps."""
    out, j = [], 0
    for i in range(len(t)):
        while t[i] - t[j] > window:
            j += 1
        if t[i] - t[j] >= 0.5 * window:
            out.append(np.linalg.norm(p[i] - p[j]) / (t[i] - t[j]))
    return np.array(out)


def static_tension(p: np.ndarray, rig) -> float:
    """The largest rope tension of the carrier at rest at ``p`` [N] (the statics' distribution)."""
    weight = required_rope_force(np.zeros(3), np.zeros(3), rig)
    return float(tension_distribution(p, weight, rig).tensions.max())


def graph_seconds(client: GraphClient, seconds: float, graph, wall_limit: float = 120.0) -> float:
    """Spin until ``seconds`` of graph time have passed; return the graph time [s]."""
    start = client.now_ns()
    client.spin_until(lambda: client.now_ns() - start >= seconds * 1e9, wall_limit,
                      f'{seconds} s of graph time', check=graph.failed)
    now = client.now_ns() * 1e-9
    monitor = client.monitor
    client.spin_until(lambda: monitor.positions and monitor.positions[-1][0] >= now - 0.01,
                      wall_limit, 'carrier_position up to now', check=graph.failed)
    return now


def call(client: GraphClient, graph, srv_type, name: str, request):
    """Call a service of the graph; return the response."""
    service = client.node.create_client(srv_type, f'/{graph.namespace}/{name}')
    client.spin_until(service.service_is_ready, 30.0, f'service {name}', check=graph.failed)
    future = service.call_async(request)
    client.spin_until(future.done, 30.0, f'answer of {name}', check=graph.failed)
    client.node.destroy_client(service)
    return future.result()


def reset_faults(client: GraphClient, graph) -> str:
    from std_srvs.srv import Trigger
    result = call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert result.success, result.message
    client.spin_until(lambda: client.monitor.state == 'following', 30.0, 'following again',
                      check=graph.failed)
    return result.message


def go(client: GraphClient, graph, goal, wall_limit: float = 120.0) -> None:
    rig = load_rig()
    client.send_goal(goal, rig.world_frame)
    client.spin_until(lambda: client.status.state == 'reached', wall_limit,
                      f'arrival at {list(goal)}', check=lambda: graph.failed() or (
                          client.status.rejection()))


def start_cruising(client: GraphClient, graph, goal=END) -> float:
    """Send ``goal`` and wait until the carrier cruises; return the graph time [s]."""
    rig = load_rig()
    client.send_goal(goal, rig.world_frame)
    client.spin_until(lambda: client.status.accepted, 30.0, 'goal accepted', check=graph.failed)
    return graph_seconds(client, 0.6, graph)


def assert_safe(monitor: Monitor, since: float, rig, speed_bound: float) -> dict[str, float]:
    """Everything after ``since`` inside the envelope, finite, under the speed and tension
    bounds; returns the figures."""
    envelope = Envelope(rig)
    t, p = monitor.between(monitor.positions, since)
    assert len(t) > 20 and np.all(np.isfinite(p))
    outside = [envelope.violation(q) for q in p]
    assert not any(outside), next(o for o in outside if o)
    v = speeds(t, p)
    _, tension = monitor.between(monitor.tensions, since)
    assert len(tension) and np.all(np.isfinite(tension))
    figures = {'peak speed [m/s]': float(v.max()), 'peak tension [N]': float(tension.max()),
               'highest z [m]': float(p[:, 2].max())}
    assert figures['peak speed [m/s]'] <= speed_bound, figures
    assert figures['peak tension [N]'] <= rig.rope.tension_max, figures
    return figures


@pytest.fixture(scope='module')
def rig_graph(tmp_path_factory):
    with lockstep_graph(tmp_path_factory.mktemp('safety'), f'stest{os.getpid()}', START,
                        bringup=False, client_name='stest') as (graph, client):
        client.monitor = Monitor(client)
        client.spin_until(lambda: client.monitor.state == 'following', 30.0, 'following',
                          check=graph.failed)
        graph_seconds(client, 1.5, graph)  # the start-up settles (the PD takes the weight)
        yield graph, client


@pytest.fixture
def rogue(rig_graph):
    """A node of its own (another context) in the graph's namespace, destroyed afterwards."""
    with rogue_node(rig_graph[0].namespace) as node:
        yield node


def _log(graph, name: str) -> str:
    return (graph.log_dir / f'{name}.log').read_text(errors='replace')


def test_huge_disturbances_are_refused_and_nothing_moves(rig_graph):
    """1e6 N threw the carrier to x = 243 m; 1e308 N left the plant NaN for good."""
    from geometry_msgs.msg import WrenchStamped
    from ccpr_ros.ros import qos
    graph, client = rig_graph
    monitor = client.monitor
    pub = client.node.create_publisher(WrenchStamped, 'disturbance', qos.STATE_PUB)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 30.0, 'disturbance subscriber',
                      check=graph.failed)
    before = graph_seconds(client, 0.1, graph)
    for fx in (1e6, 1e308, 0.0):
        msg = WrenchStamped()
        msg.header.frame_id = 'world'
        msg.wrench.force.x = fx
        pub.publish(msg)
        graph_seconds(client, 0.2, graph)
    client.node.destroy_publisher(pub)
    t, p = monitor.between(monitor.positions, before)
    # Applied for a single 2 ms period, 1e6 N would give the 5 kg carrier 400 m/s; what moves
    # is the start-up still settling (the carrier creeps about 1 mm/s onto the PD's rest).
    assert np.all(np.isfinite(p)) and np.linalg.norm(p - p[0], axis=1).max() < 3e-3
    assert _log(graph, 'sim_plant').count('exceeds safety.max_disturbance = 10 N') >= 1
    assert monitor.state == 'following'


def test_a_rogue_motor_commands_publisher_stops_the_rig(rig_graph, rogue):
    """A second publisher (0 V, +-1e308 V) moved the carrier above the anchors at 9.6 m/s."""
    from sensor_msgs.msg import JointState
    from ccpr_ros.ros import conversions, qos
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    go(client, graph, START)
    cruise_start = start_cruising(client, graph)
    pub = rogue.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
    # Its messages are ignored from the first (not from the command source's GID); the trip
    # comes once discovery names the node (nameless endpoints get 2 s), so it publishes on
    # until then.
    deadline = time.monotonic() + 30.0
    k = 0
    while monitor.state not in ('stopping', 'holding'):
        assert time.monotonic() < deadline, 'no stop 30 s after the rogue began'
        u = (0.0, 1e308, -1e308)[k % 3]
        pub.publish(conversions.joint_state_msg(rig.joints, rogue.get_clock().now().to_msg(),
                                                effort=np.full(4, u)))
        k += 1
        client.spin_for(0.01)
    reason = monitor.states[-1][1]
    assert 'command source' in reason and rogue.get_name() in reason, reason
    # the goal under way is aborted (on a loaded host the graph may have flown it to its end
    # before discovery named the rogue: then it was reached, and the rig stops from rest)
    client.spin_until(lambda: client.status.state in ('aborted', 'reached'), 30.0,
                      'the goal aborted', check=graph.failed)
    graph_seconds(client, 0.8, graph)
    figures = assert_safe(monitor, cruise_start, rig, 1.1 * rig.trajectory.max_speed)
    print(f'rogue motor_commands: {figures}')
    from std_srvs.srv import Trigger
    refused = call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
    assert not refused.success and rogue.get_name() in refused.message
    rogue.destroy_publisher(pub)
    deadline = time.monotonic() + 20.0
    while True:
        result = call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
        if result.success or time.monotonic() > deadline:
            break
        client.spin_for(0.1)
    assert result.success, result.message
    client.spin_until(lambda: monitor.state == 'following', 30.0, 'following again',
                      check=graph.failed)


class GoalStatuses:
    """Every ``goal_status`` of the trajectory generator, in order: ``(state, message)``."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus

        from ccpr_ros.ros import qos
        self.seen: list[tuple[str, str]] = []
        self._sub = client.node.create_subscription(
            DiagnosticStatus, 'trajectory_generator/goal_status', self._on_status, qos.LATCHED)
        self._node = client.node

    def _on_status(self, msg) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        self.seen.append((values.get('state'), msg.message))

    @property
    def state(self) -> str | None:
        return self.seen[-1][0] if self.seen else None

    def close(self) -> None:
        self._node.destroy_subscription(self._sub)


def _resting_since(t: np.ndarray, p: np.ndarray, speed: float, window: float = 0.1) -> float:
    """The first stamp [s] from which the carrier's speed over every ``window`` stays below
    ``speed`` [m/s] to the end of the samples."""
    edges = np.searchsorted(t, np.arange(t[0], t[-1], window))
    moving = [t[i] for i, j in zip(edges, edges[1:])
              if j > i and np.linalg.norm(p[j] - p[i]) / (t[j] - t[i]) >= speed]
    return float(moving[-1] + window) if moving else float(t[0])


# a path of four legs (2.5 m: about 9 s at trajectory.max_speed), flown once
PATH = np.array([[1.2, 0.4, -0.4], [1.2, 0.9, -0.7], [1.9, 0.9, -0.8], [1.9, 0.4, -0.5]])
REST_SPEED = 1e-3  # [m/s] at rest
REST_WITHIN = 2.0  # [s] of graph time after the trip. The stop brakes 0.3 m/s at 2.5 m/s^2
#                    (0.22 s with its 0.1 s jerk ramps), then the elastic ropes ring down
#                    (about 2 % of critical damping per rope): measured 0.70 s.


def test_a_safety_trip_aborts_a_path_which_does_not_resume_after_the_reset(rig_graph, rogue):
    """A carrier_path under way, a real trip mid-path (a rogue motor_commands publisher: the
    command-source check): the path is aborted in goal_status naming the cause, the carrier
    comes to rest inside the envelope, and after ~/reset_faults it stays there until a new
    command, which is flown."""
    from nav_msgs.msg import Path
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from ccpr_ros.ros import conversions, qos
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    if monitor.state != 'following':  # a test before left it tripped
        reset_faults(client, graph)
    go(client, graph, START)
    statuses = GoalStatuses(client)
    paths = client.command_publisher(Path, 'carrier_path')
    pub = None
    try:
        client.spin_until(lambda: client.commands_heard() and paths.get_subscription_count(),
                          30.0, 'the trajectory generator on carrier_path', check=graph.failed)
        stamp = client.node.get_clock().now().to_msg()
        msg = conversions.path_msg(PATH, rig.world_frame, stamp)
        paths.publish(msg)
        client.spin_until(lambda: statuses.state == 'accepted' and 'following a path'
                          in statuses.seen[-1][1], 30.0, 'the path accepted',
                          check=graph.failed)
        start = graph_seconds(client, 1.5, graph)  # cruising on the first leg
        _, p = monitor.between(monitor.positions, start - 0.1)
        assert np.linalg.norm(p[-1] - START) > 0.2, 'not under way'
        # The trip: a second motor_commands publisher (ignored from its first message; the
        # stop comes once discovery names it, so it publishes until then)
        pub = rogue.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
        deadline = time.monotonic() + 30.0
        while monitor.state not in ('stopping', 'holding'):
            assert time.monotonic() < deadline, 'no trip 30 s after the rogue began'
            pub.publish(conversions.joint_state_msg(rig.joints, rogue.get_clock().now().to_msg(),
                                                    effort=np.zeros(4)))
            client.spin_for(0.01)
        tripped = client.now_ns() * 1e-9
        reason = monitor.states[-1][1]
        assert 'command source' in reason and rogue.get_name() in reason, reason
        # goal_status: the path is aborted, naming the plant and the cause
        client.spin_until(lambda: statuses.state == 'aborted', 30.0, 'the path aborted',
                          check=graph.failed)
        state, message = statuses.seen[-1]
        assert 'sim_plant' in message and 'command source' in message, message
        assert rogue.get_name() in message, message
        # the carrier comes to rest, inside the envelope, short of the path's end
        graph_seconds(client, REST_WITHIN + 1.0, graph)
        t, p = monitor.between(monitor.positions, tripped - 0.2)
        rest = _resting_since(t, p, REST_SPEED)
        figures = assert_safe(monitor, tripped - 0.2, rig, 1.1 * rig.trajectory.max_speed)
        print(f'trip mid-path: at rest (< {REST_SPEED * 1e3:g} mm/s over 0.1 s) '
              f'{rest - tripped:.3f} s after the trip, {figures}')
        assert rest - tripped <= REST_WITHIN, f'{rest - tripped:.3f} s'
        held = p[-1]
        assert np.linalg.norm(held - PATH[-1]) > 0.3  # stopped, not flown to the end
        # reset: the rogue gone first (the reset is refused while it publishes)
        rogue.destroy_publisher(pub)
        pub = None
        deadline = time.monotonic() + 20.0
        while True:
            result = call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
            if result.success or time.monotonic() > deadline:
                break
            client.spin_for(0.1)
        assert result.success, result.message
        client.spin_until(lambda: monitor.state == 'following', 30.0, 'following again',
                          check=graph.failed)
        reset = client.now_ns() * 1e-9
        aborted_at = len(statuses.seen)
        graph_seconds(client, 3.0, graph)  # the path would be well under way again by now
        t, p = monitor.between(monitor.positions, reset)
        drift = float(np.linalg.norm(p - held, axis=1).max())
        print(f'after the reset: {drift * 1e3:.2f} mm from where it stopped in 3 s')
        # the enable ramp settles the ropes by a fraction of a millimetre (doc/safety.md)
        assert drift < 2e-3, f'{drift * 1e3:.2f} mm'
        assert statuses.state == 'aborted' and len(statuses.seen) == aborted_at, \
            statuses.seen[aborted_at - 1:]
        # a new command is flown
        go(client, graph, PATH[0])
        assert np.linalg.norm(monitor.positions[-1][1] - PATH[0]) <= 2 * \
            rig.trajectory.goal_tolerance
    finally:
        if pub is not None:
            rogue.destroy_publisher(pub)
            # a trip can still come after the rogue is gone (discovery names it late on a
            # loaded host): let it, then reset, so that the next test starts from a free rig
            client.spin_for(3.0)
        client.node.destroy_publisher(paths)
        statuses.close()
        if monitor.state != 'following':
            reset_faults(client, graph)


def test_rogue_joint_states_do_not_steer_the_controller(rig_graph, rogue):
    """Plausible but rogue joint_states (+2 rad) lifted the carrier to z = +0.31 m."""
    from sensor_msgs.msg import JointState
    from ccpr_ros.ros import conversions, qos
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    before = graph_seconds(client, 0.1, graph)
    theta = kinematics.winch_angles(monitor.positions[-1][1], rig) + [2.0, 0.0, 0.0, 0.0]
    pub = rogue.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 30.0, 'the controller matched',
                      check=graph.failed)
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        pub.publish(conversions.joint_state_msg(rig.joints, rogue.get_clock().now().to_msg(),
                                                theta, np.zeros(4), np.zeros(4)))
        client.spin_for(0.01)
    graph_seconds(client, 0.3, graph)
    rogue.destroy_publisher(pub)
    t, p = monitor.between(monitor.positions, before)
    assert np.linalg.norm(p - p[0], axis=1).max() < 2e-3
    log = _log(graph, 'pd_controller')  # ignored by source (ros/source_guard.py), named
    assert 'intruder on' in log and 'joint_states' in log and rogue.get_name() in log, log[-2000:]
    assert monitor.state == 'following'


def test_rogue_setpoints_outside_the_workspace_are_refused(rig_graph, rogue):
    """Rogue winch_setpoint / carrier_setpoint outside the workspace were tracked (963 N)."""
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
    from ccpr_ros.ros import conversions, qos
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    before = graph_seconds(client, 0.1, graph)
    carrier = rogue.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint',
                                     qos.COMMAND_PUB)
    winch = rogue.create_publisher(JointTrajectory, 'winch_setpoint', qos.COMMAND_PUB)
    client.spin_until(lambda: carrier.get_subscription_count() > 0
                      and winch.get_subscription_count() > 0, 30.0, 'the nodes matched',
                      check=graph.failed)
    above = np.array([1.5, 0.6, 0.14])
    shallow = kinematics.winch_angles(np.array([1.5, 0.6, -0.005]), rig)
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        stamp = client.node.get_clock().now().to_msg()
        carrier.publish(conversions.carrier_setpoint_msg(above, np.zeros(3), np.zeros(3),
                                                         rig.world_frame, stamp))
        winch.publish(conversions.winch_setpoint_msg(rig.joints, shallow, np.zeros(4),
                                                     np.zeros(4), stamp))
        client.spin_for(0.01)
    graph_seconds(client, 0.3, graph)
    rogue.destroy_publisher(carrier)
    rogue.destroy_publisher(winch)
    t, p = monitor.between(monitor.positions, before)
    assert np.linalg.norm(p - p[0], axis=1).max() < 2e-3
    _, tension = monitor.between(monitor.tensions, before)
    assert tension.max() <= 1.5 * static_tension(p[0], rig)
    for node, topic in (('inverse_kinematics', 'carrier_setpoint'),
                        ('pd_controller', 'winch_setpoint')):  # ignored by source, named
        log = _log(graph, node)
        assert 'intruder on' in log and topic in log and rogue.get_name() in log, log[-2000:]


def test_disable_then_enable_mid_move_is_bumpless(rig_graph):
    """~/enable false 2 s then true: the carrier sank 84 mm, then jerked back (625 N, 1.3 m/s)."""
    from std_srvs.srv import SetBool
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    go(client, graph, START)
    cruising = start_cruising(client, graph)
    t, p = monitor.between(monitor.positions, cruising - 0.1)
    cruise = float(np.median(speeds(t, p)))
    disabled = client.now_ns() * 1e-9
    result = call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=False))
    assert result.success
    client.spin_until(lambda: client.status.state == 'aborted', 30.0, 'the goal aborted',
                      check=graph.failed)
    graph_seconds(client, 2.0, graph)
    t, p = monitor.between(monitor.positions, client.now_ns() * 1e-9 - 1.0)
    held = p[-1]
    sink = np.linalg.norm(p - p[0], axis=1).max()
    assert sink < 2e-3, f'the brakes let it move {sink * 1e3:.1f} mm'
    result = call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=True))
    assert result.success
    enabled = client.now_ns() * 1e-9
    graph_seconds(client, 1.0, graph)
    t, p = monitor.between(monitor.positions, enabled)
    moved = np.linalg.norm(p - held, axis=1).max()
    v = speeds(t, p)
    figures = assert_safe(monitor, disabled, rig, max(cruise, rig.trajectory.max_speed) * 1.1)
    # The target: no rope pulls more than 1.5 x its largest static tension along the
    # braking and the hold (the supervisor takes over the controller's holding voltage; the
    # headless test_the_supervisor_takes_over_a_moving_carrier_bumplessly measures 1.40 x at
    # most over 0.33-0.75 m depth; before, this graph measured 1.92 x at 0.56 m).
    _, p_window = monitor.between(monitor.positions, disabled)
    static = max(static_tension(q, rig) for q in p_window[::25])
    print(f'disable/enable: cruise {cruise:.3f} m/s, after enable moved {moved * 1e3:.2f} mm at '
          f'{v.max() * 1e3:.1f} mm/s; from the disable {figures}, static up to {static:.1f} N')
    assert moved < 5e-3 and v.max() < 0.1 * rig.trajectory.max_speed
    assert figures['peak tension [N]'] <= 1.5 * static
    go(client, graph, END)


def test_live_parameters_outside_their_bounds_are_refused(rig_graph):
    """kp = 1e308, max_speed = 100, max_acceleration = 1e4, use_sim_time = true were taken."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    graph, client = rig_graph

    def value(x):
        if isinstance(x, bool):
            return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=x)
        if isinstance(x, list):
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                  double_array_value=x)
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=x)

    cases = [('pd_controller', 'control.kp', [1e308] * 4, 'control.kp'),
             ('pd_controller', 'control.kp', [13500.0] * 4, 'unstable'),
             ('pd_controller', 'control.kd', [70.0] * 4, 'unstable'),
             ('trajectory_generator', 'trajectory.max_speed', 100.0, 'limits.max_speed'),
             ('trajectory_generator', 'trajectory.max_acceleration', 1e4,
              'limits.max_acceleration'),
             ('trajectory_generator', 'use_sim_time', True, 'read-only')]
    for node, name, new, words in cases:
        request = SetParameters.Request(parameters=[Parameter(name=name, value=value(new))])
        result = call(client, graph, SetParameters, f'{node}/set_parameters', request).results[0]
        assert not result.successful, (node, name)
        assert words in result.reason or 'out of range' in result.reason, (name, result.reason)


def test_a_flood_of_bad_goals_is_logged_a_line_a_second(rig_graph):
    """A 10 kHz flood of bad goals wrote one line per goal and starved the reference loop."""
    from geometry_msgs.msg import PointStamped
    graph, client = rig_graph
    log = graph.log_dir / 'trajectory_generator.log'
    before = log.read_text().count('goal rejected')
    start = client.now_ns()
    msg = PointStamped()
    msg.header.frame_id = 'world'
    msg.point.x, msg.point.y, msg.point.z = 5.0, 0.6, -0.6
    # 3000 goals as fast as this client can (10 kHz on a quiet host, 1 kHz with two CPU hogs):
    # one log line a second for the cause, the count in the next
    began, sent = time.monotonic(), 0
    while sent < 3000:
        client.goal_pub.publish(msg)
        sent += 1
        if sent % 100 == 0:
            client.executor.spin_once(timeout_sec=0.0)
    client.spin_for(1.0)
    elapsed = time.monotonic() - began
    lines = log.read_text().count('goal rejected') - before
    print(f'flood: {sent} bad goals in {elapsed - 1.0:.2f} s, {lines} log lines')
    assert lines <= math.ceil(elapsed) + 2
    assert client.now_ns() > start  # the graph went on
    go(client, graph, START)  # and takes a good goal


@pytest.mark.parametrize('name', ['pd_controller', 'sim_plant'])
def test_a_stalled_node_resumes_without_a_chase(rig_graph, name):
    """A node stopped (SIGSTOP) for 2 s mid-move and continued: the graph waits (lockstep), no
    trip, and after it the carrier goes on no faster than the plan and with its ropes' tensions
    within 1.5 x the static ones."""
    rig = load_rig()
    graph, client = rig_graph
    monitor = client.monitor
    go(client, graph, START)
    cruising = start_cruising(client, graph)
    pid = graph.processes[name].pid
    monitor.warnings.clear()
    os.killpg(pid, signal.SIGSTOP)
    client.spin_for(2.0)
    os.killpg(pid, signal.SIGCONT)
    client.spin_until(lambda: client.status.state == 'reached', 120.0, 'arrival',
                      check=graph.failed)
    client.spin_for(0.5)
    # the stall is named by the node that waited for the stopped one
    waiter, topic = {'pd_controller': ('sim_plant', 'motor_commands'),
                     'sim_plant': ('pd_controller', 'joint_states')}[name]
    client.spin_until(lambda: any(waiter in w and f's for {topic}' in w for w in monitor.warnings),
                      30.0, f'{waiter} naming the wait for {topic}', check=graph.failed)
    figures = assert_safe(monitor, cruising, rig, 1.1 * rig.trajectory.max_speed)
    _, p = monitor.between(monitor.positions, cruising)
    static = max(static_tension(q, rig) for q in p[::50])
    print(f'SIGSTOP {name} 2 s: {figures}, static up to {static:.1f} N')
    assert figures['peak tension [N]'] <= 1.5 * static
    assert monitor.state == 'following' and not any(
        state in ('stopping', 'holding', 'faulted') for state, _ in monitor.states[-5:])


@pytest.fixture(scope='module')
def real_time_graph(tmp_path_factory):
    """The elastic sim graph on the wall clock, one process per node. The watchdog gets 0.3 s
    (the shipped 0.1 s is meant for a real-time host: on this loaded 2-core VM a whole graph of
    Python processes has scheduling gaps of that order)."""
    folder = tmp_path_factory.mktemp('stall')
    namespace = f'rtest{os.getpid()}'
    params = write_params_file(folder / 'params.yaml', {},
                               {'sim_plant': {'initial_position': START, 'command_timeout': 0.3,
                                              'realtime_priority': 0},
                                'pd_controller': {'realtime_priority': 0}})
    graph = Graph(namespace, params, 'elastic', ros_environment(), folder / 'logs',
                  bringup=False)
    client = None
    try:
        graph.start()
        client = GraphClient(namespace, name='rtest')
        client.monitor = Monitor(client)
        client.watch_commands()
        client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
        client.spin_until(lambda: client.goal_pub.get_subscription_count() > 0, 30.0,
                          'carrier_goal subscriber', check=graph.failed)
        yield graph, client
    except Exception:
        print(graph.log_tail())
        raise
    finally:
        if client is not None:
            client.close()
        graph.stop()


@pytest.mark.realtime
def test_a_stalled_plant_resumes_without_a_chase(real_time_graph):
    """sim_plant SIGSTOPped 2 s in real time: the reference ran 0.7 m ahead and the carrier
    chased it at 1.38 m/s on slack ropes.

    Not in the default suite: a real-time Python graph on a loaded 2-core host starves (gaps of
    0.1-0.2 s were seen), and a starved simulation is not the rig: it trips the supervisor on
    its own. The lockstep stalls below are the default suite's version of this row."""
    from trajectory_msgs.msg import MultiDOFJointTrajectory
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rig = load_rig()
    graph, client = real_time_graph
    monitor = client.monitor
    references: list[tuple[float, np.ndarray]] = []

    def on_setpoint(msg) -> None:
        p = msg.points[0].transforms[0].translation
        references.append((Monitor._stamp(msg), np.array([p.x, p.y, p.z])))

    client.node.create_subscription(MultiDOFJointTrajectory, 'carrier_setpoint', on_setpoint,
                                    QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
    client.send_goal(END, rig.world_frame)
    client.spin_until(lambda: client.status.accepted, 30.0, 'goal accepted', check=graph.failed)
    client.spin_until(lambda: np.linalg.norm(client.position - START) > 0.15, 30.0,
                      'the move under way', check=graph.failed)
    plant = graph.processes['sim_plant']
    os.killpg(plant.pid, signal.SIGSTOP)
    stopped_at = client.now_ns() * 1e-9  # the graph's (wall) clock, as the stamps
    stopped = time.monotonic()
    client.spin_for(2.0)
    os.killpg(plant.pid, signal.SIGCONT)
    resumed_graph = client.now_ns() * 1e-9
    # While the plant stood still, the plan waited for it: between the reference stamped at the
    # SIGSTOP and the last one before the SIGCONT it moved on by what the plan may run ahead of
    # the newest state (5 periods, 3 mm at 0.3 m/s) and a tick or two of scheduling (before: 0.7
    # m in 2 s).
    at_stop = [p for t, p in references if t <= stopped_at][-1]
    frozen = [p for t, p in references if t <= resumed_graph][-1]
    ahead = float(np.linalg.norm(frozen - at_stop))
    assert ahead <= 0.01, f'the reference ran {ahead * 1e3:.0f} mm on while the plant stood'
    client.spin_until(lambda: client.status.state == 'reached', 60.0, 'arrival',
                      check=graph.failed)
    client.spin_for(0.5)
    figures = assert_safe(monitor, resumed_graph, rig, 1.1 * rig.trajectory.max_speed)
    t, p = monitor.between(monitor.positions, resumed_graph)
    static = max(static_tension(q, rig) for q in p[::50])
    print(f'stall: the reference was {ahead * 1e3:.1f} mm ahead after '
          f'{time.monotonic() - stopped:.1f} s; '
          f'after the resume {figures}, static up to {static:.1f} N')
    assert figures['peak tension [N]'] <= 1.5 * static
    assert monitor.state == 'following'
