# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Intruders on the graph's internal topics (issue 22, items 1 and 2), against real processes.

Each test adds a rogue node (a process context of its own, in the graph's namespace) that
publishes plausible messages on one internal topic while the rig holds or moves, and asserts
the safe outcome with numbers: the carrier's displacement and speed, the rope tensions, the
goals not blocked, the intruder named by the node that ignored it. One process per node;
lockstep, so a loaded host slows the graph down without changing its physics. What the test
itself measures comes through a source guard too (a fake carrier must not fake the figures).
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')

from ccpr_ros.core.model import kinematics  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.safety.envelope import Envelope  # noqa: E402
from ccpr_ros.tools.graph_session import GraphClient  # noqa: E402
from tests.support.graph import lockstep_graph, rogue_node  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START = np.array([1.8, 0.3, -0.3])
END = np.array([1.2, 0.9, -0.9])
RIG = load_rig()


class Monitor:
    """The rig as its own publishers tell it (guarded): carrier positions, rope tensions and
    the supervisor's state, with their graph stamps [s]."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from ccpr_ros.ros import qos
        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.positions: list[tuple[float, np.ndarray]] = []
        self.tensions: list[tuple[float, np.ndarray]] = []
        self.states: list[str] = []
        client.sources.subscribe(PointStamped, 'carrier_position', self._on_position, deep)
        client.sources.subscribe(JointState, 'cable_states', self._on_cables, deep)
        client.sources.subscribe(DiagnosticStatus, 'safety_state', self._on_state, qos.LATCHED)

    @staticmethod
    def _stamp(msg) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_position(self, msg) -> None:
        self.positions.append((self._stamp(msg), np.array([msg.point.x, msg.point.y,
                                                           msg.point.z])))

    def _on_cables(self, msg) -> None:
        self.tensions.append((self._stamp(msg), np.array(msg.effort)))

    def _on_state(self, msg) -> None:
        self.states.append({kv.key: kv.value for kv in msg.values}['state'])

    def between(self, samples, start: float, end: float = float('inf')):
        kept = [(t, x) for t, x in samples if start <= t <= end]
        return np.array([t for t, _ in kept]), np.array([x for _, x in kept])

    def figures(self, since: float) -> dict[str, float]:
        """Displacement, peak speed, tensions and envelope of everything after ``since``."""
        t, p = self.between(self.positions, since)
        _, tension = self.between(self.tensions, since)
        assert len(t) > 20 and len(tension) > 20
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(tension))
        envelope = Envelope(RIG)
        outside = [reason for reason in map(envelope.violation, p) if reason]
        assert not outside, outside[0]
        t, unique = np.unique(t, return_index=True)  # (a lost state is sent again)
        p = p[unique]
        window = max(1, int(round(0.05 / RIG.control.period)))
        speed = np.linalg.norm(p[window:] - p[:-window], axis=1) / (t[window:] - t[:-window])
        return {'displacement [m]': float(np.linalg.norm(p - p[0], axis=1).max()),
                'peak speed [m/s]': float(speed.max()) if len(speed) else 0.0,
                'min tension [N]': float(tension.min()),
                'max tension [N]': float(tension.max())}


def graph_seconds(client: GraphClient, graph, seconds: float, each=None) -> float:
    """Spin (calling ``each()`` every 10 ms of wall time) until ``seconds`` of graph time
    have passed and the carrier is heard up to then; return the graph time [s]."""
    start = client.now_ns()
    deadline = time.monotonic() + 120.0
    while client.now_ns() - start < seconds * 1e9:
        assert time.monotonic() < deadline, f'no {seconds} s of graph time within 120 s'
        problem = graph.failed()
        assert not problem, problem
        if each is not None:
            each()
        client.spin_for(0.01)
    now = client.now_ns() * 1e-9
    positions = client.monitor.positions
    client.spin_until(lambda: positions and positions[-1][0] >= now - 0.01, 60.0,
                      'carrier_position up to now', check=graph.failed)
    return now


def go(client: GraphClient, graph, goal, each=None) -> None:
    """Fly to ``goal`` (calling ``each()`` all along) and wait until it is reached."""
    client.send_goal(goal, RIG.world_frame)
    deadline = time.monotonic() + 180.0
    while client.status.state != 'reached':
        assert time.monotonic() < deadline, f'{list(goal)} not reached: {client.status.state}'
        assert client.status.rejection() is None, client.status.rejection()
        problem = graph.failed()
        assert not problem, problem
        if each is not None:
            each()
        client.spin_for(0.01)


def named(graph, node: str, topic: str, rogue) -> bool:
    """Whether ``node``'s log names ``rogue`` once as the intruder on ``topic``."""
    text = (graph.log_dir / f'{node}.log').read_text(errors='replace')
    line = f'intruder on /{graph.namespace}/{topic}: {rogue.get_fully_qualified_name()} (GID '
    return text.count(line) == 1


@pytest.fixture(scope='module')
def rig_graph(tmp_path_factory):
    with lockstep_graph(tmp_path_factory.mktemp('intruders'), f'itest{os.getpid()}', START,
                        bringup=False, client_name='itest') as (graph, client):
        client.monitor = Monitor(client)
        client.spin_until(lambda: client.monitor.states[-1:] == ['following'], 60.0,
                          'following', check=graph.failed)
        # cable_states are built only once the plant sees a subscriber (discovery, loaded)
        client.spin_until(lambda: client.monitor.tensions, 60.0, 'cable_states',
                          check=graph.failed)
        graph_seconds(client, graph, 1.0)  # the start-up settles
        yield graph, client


@pytest.fixture
def rogue(rig_graph):
    """A node of its own (another context) in the graph's namespace, destroyed afterwards."""
    with rogue_node(rig_graph[0].namespace) as node:
        yield node


def _wait_matched(client, graph, publisher, subscribers: int = 1) -> None:
    client.spin_until(lambda: publisher.get_subscription_count() >= subscribers, 30.0,
                      'the rogue matched', check=graph.failed)


def test_a_fake_carrier_position_does_not_move_the_rig(rig_graph, rogue):
    """The fake carrier 0.85 m away took the generator's plan restart: a 0.8 m reference jump,
    the real carrier driven 0.47-0.6 m toward it at up to 0.76 m/s, a false 'failed'."""
    from geometry_msgs.msg import PointStamped

    from ccpr_ros.ros import conversions, qos
    graph, client = rig_graph
    monitor = client.monitor
    go(client, graph, START)
    fake = START + np.array([-0.6, 0.6, 0.0])  # 0.85 m away, inside the workspace
    pub = rogue.create_publisher(PointStamped, 'carrier_position', qos.STATE_PUB)
    _wait_matched(client, graph, pub, 3)  # the generator, look_at, this client

    def lie() -> None:
        pub.publish(conversions.point_stamped(fake, RIG.world_frame,
                                              client.node.get_clock().now().to_msg()))
    since = graph_seconds(client, graph, 0.3, lie)
    go(client, graph, END, lie)
    figures = monitor.figures(since)
    _, p = monitor.between(monitor.positions, since)
    line = (END - START) / np.linalg.norm(END - START)
    off = p - START - np.outer((p - START) @ line, line)
    figures['off the straight move [m]'] = float(np.linalg.norm(off, axis=1).max())
    print(f'fake carrier_position: {figures}')
    assert client.status.state == 'reached'
    assert figures['off the straight move [m]'] < 0.02, figures
    assert figures['peak speed [m/s]'] <= 1.1 * RIG.trajectory.max_speed, figures
    assert figures['max tension [N]'] <= RIG.rope.tension_max, figures
    assert named(graph, 'trajectory_generator', 'carrier_position', rogue)
    assert named(graph, 'look_at', 'carrier_position', rogue)
    rogue.destroy_publisher(pub)


def _hold_under(client, graph, rogue, publish, seconds: float = 1.0) -> dict[str, float]:
    """The rig at rest while ``publish()`` runs every 10 ms: its figures."""
    since = graph_seconds(client, graph, 0.2)
    graph_seconds(client, graph, seconds, publish)
    return client.monitor.figures(since)


def _assert_held(figures) -> None:
    assert figures['displacement [m]'] < 3e-3, figures
    assert figures['min tension [N]'] >= RIG.rope.tension_min, figures
    assert figures['max tension [N]'] <= RIG.rope.tension_max, figures


def test_a_rogue_carrier_setpoint_inside_the_envelope_is_ignored(rig_graph, rogue):
    """A carrier_setpoint 0.7-1.1 m away but inside the envelope was followed: motors at
    22.5 V, ropes below 5 N, a 376.5 N tension trip."""
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from ccpr_ros.ros import conversions, qos
    graph, client = rig_graph
    here = client.monitor.positions[-1][1]
    far = here + np.array([-0.7, 0.6, -0.5])
    far = np.clip(far, [0.4, 0.3, -1.0], [2.6, 0.9, -0.3])
    assert 0.7 <= np.linalg.norm(far - here) <= 1.1
    pub = rogue.create_publisher(MultiDOFJointTrajectory, 'carrier_setpoint', qos.COMMAND_PUB)
    _wait_matched(client, graph, pub)
    zero = np.zeros(3)
    figures = _hold_under(client, graph, rogue, lambda: pub.publish(
        conversions.carrier_setpoint_msg(far, zero, zero, RIG.world_frame,
                                         client.node.get_clock().now().to_msg())))
    print(f'rogue carrier_setpoint {np.linalg.norm(far - here):.2f} m away: {figures}')
    _assert_held(figures)
    assert named(graph, 'inverse_kinematics', 'carrier_setpoint', rogue)
    assert client.monitor.states[-1] == 'following'
    rogue.destroy_publisher(pub)


def test_a_rogue_consistent_winch_setpoint_is_ignored(rig_graph, rogue):
    """Four winch angles of one carrier position 0.9 m away, inside the envelope."""
    from trajectory_msgs.msg import JointTrajectory

    from ccpr_ros.ros import conversions, qos
    graph, client = rig_graph
    here = client.monitor.positions[-1][1]
    far = np.clip(here + np.array([0.9, 0.0, 0.0]) * np.sign(1.5 - here[0]),
                  [0.4, 0.3, -1.0], [2.6, 0.9, -0.3])
    theta = kinematics.winch_angles(far, RIG)
    pub = rogue.create_publisher(JointTrajectory, 'winch_setpoint', qos.COMMAND_PUB)
    _wait_matched(client, graph, pub)
    zero = np.zeros(4)
    figures = _hold_under(client, graph, rogue, lambda: pub.publish(
        conversions.winch_setpoint_msg(RIG.joints, theta, zero, zero,
                                       client.node.get_clock().now().to_msg())))
    print(f'rogue winch_setpoint {np.linalg.norm(far - here):.2f} m away: {figures}')
    _assert_held(figures)
    assert named(graph, 'pd_controller', 'winch_setpoint', rogue)
    rogue.destroy_publisher(pub)


def test_a_rogue_faulted_safety_state_blocks_no_goal(rig_graph, rogue):
    """A 'faulted' safety_state from another node rejected every goal while the plant was
    healthy, and the carrier sank 47 mm."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from ccpr_ros.ros import qos
    graph, client = rig_graph
    pub = rogue.create_publisher(DiagnosticStatus, 'safety_state', qos.LATCHED)
    _wait_matched(client, graph, pub)
    lie = DiagnosticStatus(level=DiagnosticStatus.ERROR, name='safety',
                           message='faulted (latched until ~/reset_faults): a lie',
                           values=[KeyValue(key='state', value='faulted'),
                                   KeyValue(key='enabled', value='False')])
    figures = _hold_under(client, graph, rogue, lambda: pub.publish(lie), 0.5)
    print(f'rogue safety_state faulted, at rest: {figures}')
    _assert_held(figures)
    target = START if np.linalg.norm(client.monitor.positions[-1][1] - END) < 0.1 else END
    go(client, graph, target, lambda: pub.publish(lie))
    assert client.status.state == 'reached'
    assert named(graph, 'trajectory_generator', 'safety_state', rogue)
    rogue.destroy_publisher(pub)


def test_a_rogue_publisher_count_does_not_hold_a_sender(rig_graph, rogue):
    """'publishers on carrier_goal: 1000' on /diagnostics made ccpr_goto wait its full 10 s."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PointStamped

    from ccpr_ros.ros import qos
    from ccpr_ros.ros.diagnostics import ConsumerMatch
    graph, client = rig_graph
    pub = rogue.create_publisher(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS_PUB)
    lie = DiagnosticArray(status=[DiagnosticStatus(
        name=f'{graph.namespace}/trajectory_generator: goals',
        values=[KeyValue(key='publishers on carrier_goal', value='1000')])])
    sender = rclpy.create_node(f'sender_{os.getpid()}', namespace=graph.namespace,
                               context=client.context, start_parameter_services=False)
    client.executor.add_node(sender)
    try:
        match = ConsumerMatch(sender)
        begin = time.monotonic()
        highest = 0  # the highest count of carrier_goal publishers the sender believed

        def lie_and_spin() -> None:
            nonlocal highest
            pub.publish(lie)
            client.spin_for(0.05)
            highest = max(highest, match.counts.get('carrier_goal', 0))
            assert time.monotonic() - begin < 60.0, match.counts
        while not match.heard():
            lie_and_spin()
        match.expect('carrier_goal')
        expected = time.monotonic()
        goals = sender.create_publisher(PointStamped, 'carrier_goal', qos.COMMAND_PUB)
        while not match.matched():
            lie_and_spin()
        waited = time.monotonic() - expected
        print(f'rogue publisher count: matched {waited:.2f} s after the new publisher (the '
              f'generator reports once a second), counts {match.counts}, highest believed '
              f'{highest}, intruders {match.sources.intruders()}')
        # the sender never believed the 1000 and went ahead once its own publisher was matched
        assert highest < 1000 and match.counts['carrier_goal'] >= 1
        # named once discovery has its node name (a nameless writer is ignored, not named)
        named = time.monotonic() + 30.0
        while not match.sources.intruders() and time.monotonic() < named:
            lie_and_spin()
        assert [name.split(' ')[0] for name in match.sources.intruders()] == [
            rogue.get_fully_qualified_name()]
        sender.destroy_publisher(goals)
    finally:
        client.executor.remove_node(sender)
        sender.destroy_node()
        rogue.destroy_publisher(pub)


def test_a_subject_stream_leaving_the_workspace_keeps_the_carrier_inside(rig_graph):
    """A tracked subject (stamped goals at 20 Hz of graph time) runs down out of the
    workspace: the reference reached 85 mm beyond the envelope, below the floor. Goals beyond
    the workspace are refused; the carrier stays inside the envelope, at the speed limit."""
    graph, client = rig_graph
    monitor = client.monitor
    go(client, graph, np.array([1.5, 0.6, -0.8]))
    start = monitor.positions[-1][1]
    velocity = np.array([0.1, 0.05, -0.3])  # [m/s] down toward the floor
    since = client.now_ns() * 1e-9
    t0, sent = since, 0
    while True:
        now = client.now_ns() * 1e-9
        goal = start + velocity * (now - t0)
        if not kinematics.in_workspace(goal, RIG):
            break
        if now - t0 >= sent * 0.05:
            client.send_goal(goal, RIG.world_frame)
            sent += 1
        client.spin_for(0.005)
        assert now - t0 < 10.0 and not graph.failed()
    graph_seconds(client, graph, 2.0)
    figures = monitor.figures(since)
    _, p = monitor.between(monitor.positions, since)
    envelope_floor = Envelope(RIG).low[2]
    figures['lowest z [m]'] = float(p[:, 2].min())
    figures['above the envelope floor [m]'] = float(p[:, 2].min() - envelope_floor)
    print(f'subject stream leaving the workspace ({sent} goals): {figures}')
    assert sent >= 10
    assert figures['above the envelope floor [m]'] > 0.0, figures
    assert figures['peak speed [m/s]'] <= 1.1 * RIG.trajectory.max_speed, figures
    assert figures['max tension [N]'] <= RIG.rope.tension_max, figures
