#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Rogue-publisher soak of the sim graph in lockstep: many random moves, each with a rogue
publisher on a random internal topic of :data:`ccpr_ros.ros.graph.TOPIC_SOURCES`, and the safe
outcome counted.

Each run flies a random move (a random goal inside the goal workspace) and, at a random
instant of it, starts a rogue node (``intruder_<run>``, a node of this process in a DDS
participant of its own, in the graph's namespace) publishing plausible messages on the topic
for a random duration at about the topic's rate: copies of the legitimate publisher's latest
message (right frame, joint names, layout), stamped now, their values moved near the real
ones (a fake carrier 0.05-0.8 m away but inside the envelope, ropes and angles off by a few
cm, tensions and commands scaled by 0.5-1.5, a random safety or goal state, inflated consumer
counts on ``/diagnostics``). Counted per run, from the legitimate publishers only (the soak
reads through a :class:`~ccpr_ros.ros.source_guard.SourceGuard` itself): carrier samples outside
the safety envelope (the plant's truth), the highest rope tension against
``rope.tension_max``, whether the intruder was named (a graph node's ``sources`` status on
``/diagnostics`` names the rogue node; for the topics no graph node reads, ``cable_states``,
``trajectory_generator/goal_status`` and ``/diagnostics``, the guard of the reader in this
process: the soak's own, ccpr_goto's goal-status listener, the consumer-count check), and the
carrier's deviation from the unattacked plan: the largest distance of the carrier from the
straight segment from its start to the goal (a move from rest is planned on that segment).
A rogue ``motor_commands`` also trips the plant's supervisor (its stricter rule): the soak then
resets the faults once the rogue is gone, as soak.py does.

    .venv/bin/python scripts/soak_intruders.py [--runs 200] [--seed 1] [--out out/soak_intruders]

One graph (one process per node, namespace ``intruders<pid>``), reused for every run; DDS on
localhost in ``ROS_DOMAIN_ID`` (default 78). Exit code 1 on any breach, tension over the limit,
intruder not named or run that did not recover.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json
import os
from pathlib import Path
import sys
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '78')
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.safety.envelope import Envelope  # noqa: E402
from ccpr_ros.ros.graph import graph_nodes, TOPIC_SOURCES  # noqa: E402
from ccpr_ros.tools.graph_session import (Graph, GraphClient, ros_environment,  # noqa: E402
                                          write_params_file)
from soak import call, LOST_ANSWERS, random_goal  # noqa: E402

TOPICS = tuple(TOPIC_SOURCES)
#: [Hz] of wall time a rogue publishes each topic at: the loop topics at the control rate (as
#: fast as this process gets to), the latched states and the diagnostics as their publishers
LOOP_RATE = 500.0
#: [s] range of an attack's duration (wall)
DURATION = (0.3, 2.0)
RATES = {'safety_state': 10.0, 'trajectory_generator/goal_status': 10.0, '/diagnostics': 2.0}
#: the topics no node of the graph reads: the reader in this process names the rogue
READ_HERE = ('cable_states', 'trajectory_generator/goal_status', '/diagnostics')
SAFETY_STATES = ('following', 'faulted', 'stopped', 'disabled', 'holding')
GOAL_STATES = ('rejected', 'failed', 'reached', 'accepted', 'aborted')


def _types():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    from ccpr_ros.ros import qos
    return {'carrier_position': (PointStamped, qos.STATE_PUB, qos.STATE_SUB),
            'joint_states': (JointState, qos.STATE_PUB, qos.STATE_SUB),
            'cable_states': (JointState, qos.STATE_PUB, qos.STATE_SUB),
            'safety_state': (DiagnosticStatus, qos.LATCHED, qos.LATCHED),
            'carrier_setpoint': (MultiDOFJointTrajectory, qos.COMMAND_PUB, qos.LOOP_SUB),
            'winch_setpoint': (JointTrajectory, qos.COMMAND_PUB, qos.LOOP_SUB),
            'motor_commands': (JointState, qos.COMMAND_PUB, qos.LOOP_SUB),
            'trajectory_generator/goal_status': (DiagnosticStatus, qos.LATCHED, qos.LATCHED),
            '/diagnostics': (DiagnosticArray, qos.DIAGNOSTICS_PUB, qos.DIAGNOSTICS_PUB)}


class Watch:
    """The legitimate publishers' messages (the plant's truth, the templates of the rogue's
    messages) and every ``/diagnostics`` status of the graph's nodes."""

    def __init__(self, client: GraphClient, namespace: str) -> None:
        from ccpr_ros.ros.source_guard import SourceGuard

        self.namespace = namespace
        self.positions: list[np.ndarray] = []
        self.tensions: list[float] = []
        self.texts: list[str] = []
        self.state: str | None = None
        self.latest: dict[str, object] = {}
        self.guard = SourceGuard(client.node)
        types = _types()
        for topic, (msg_type, _, sub_qos) in types.items():
            if topic != '/diagnostics':
                self.guard.subscribe(msg_type, topic, lambda msg, t=topic: self._on(t, msg),
                                     sub_qos)
        # the guard trusts one DDS participant per topic: a guard per node of the graph
        # (each names the others once, as intruders of its own view)
        self.node_guards = []
        for node in graph_nodes('sim', namespace):
            guard = SourceGuard(client.node, {'/diagnostics': node.name})
            guard.subscribe(types['/diagnostics'][0], '/diagnostics',
                            lambda msg: self._on('/diagnostics', msg), types['/diagnostics'][2])
            self.node_guards.append(guard)

    def _on(self, topic: str, msg) -> None:
        if topic == '/diagnostics':
            self.texts += [f'{s.name}: {s.message}' for s in msg.status if s.level != s.OK]
            if any(s.name.startswith(f'{self.namespace}/trajectory_generator')
                   for s in msg.status):
                self.latest[topic] = msg
            return
        self.latest[topic] = msg
        if topic == 'carrier_position':
            self.positions.append(np.array([msg.point.x, msg.point.y, msg.point.z]))
        elif topic == 'cable_states':
            self.tensions.append(max(msg.effort))
        elif topic == 'safety_state':
            self.state = {kv.key: kv.value for kv in msg.values}.get('state')

    def clear(self) -> None:
        self.positions.clear()
        self.tensions.clear()
        self.texts.clear()


def _inside(point: np.ndarray, envelope: Envelope, origin: np.ndarray) -> np.ndarray:
    """``point`` pulled toward ``origin`` until it lies inside the envelope."""
    for _ in range(30):
        if envelope.violation(point) is None:
            return point
        point = origin + 0.8 * (point - origin)
    return origin


def plausible(topic: str, template, rng, now, envelope: Envelope):
    """A rogue message: the legitimate ``template`` stamped ``now``, its values near the real
    ones (module docstring)."""
    msg = copy.deepcopy(template)
    if hasattr(msg, 'header'):
        msg.header.stamp = now
    if topic == 'carrier_position':
        real = np.array([msg.point.x, msg.point.y, msg.point.z])
        direction = rng.normal(size=3)
        fake = _inside(real + rng.uniform(0.05, 0.8) * direction / np.linalg.norm(direction),
                       envelope, real)
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in fake)
    elif topic in ('joint_states', 'cable_states', 'motor_commands'):
        for field in ('position', 'velocity'):
            values = np.asarray(getattr(msg, field), float)
            setattr(msg, field, (values + rng.uniform(-0.05, 0.05, values.shape)).tolist())
        effort = np.asarray(msg.effort, float)
        msg.effort = (effort * rng.uniform(0.5, 1.5, effort.shape)).tolist()
    elif topic == 'carrier_setpoint':
        offset = rng.uniform(-0.1, 0.1, 3) * rng.choice([1.0, 5.0])
        for point in msg.points:
            for transform in point.transforms:
                t = transform.translation
                fake = _inside(np.array([t.x, t.y, t.z]) + offset, envelope,
                               np.array([t.x, t.y, t.z]))
                t.x, t.y, t.z = (float(v) for v in fake)
    elif topic == 'winch_setpoint':
        offsets = rng.uniform(-0.05, 0.05, 4) * rng.choice([1.0, 10.0])
        for point in msg.points:
            values = np.asarray(point.positions, float)
            point.positions = (values + offsets[:len(values)]).tolist()
    elif topic in ('safety_state', 'trajectory_generator/goal_status'):
        states = SAFETY_STATES if topic == 'safety_state' else GOAL_STATES
        state = str(rng.choice(states))
        for kv in msg.values:
            if kv.key == 'state':
                kv.value = state
        msg.level = msg.ERROR if state in ('faulted', 'rejected', 'failed', 'aborted') \
            else msg.OK
        msg.message = f'{state}: {msg.message}'
    elif topic == '/diagnostics':
        for status in msg.status:
            for kv in status.values:
                if kv.key.startswith('publishers on'):
                    kv.value = str(int(rng.integers(2, 1001)))
    return msg


def named_within(client: GraphClient, watch: Watch, topic: str, rogue_name: str,
                 limit: float = 6.0) -> str | None:
    """Who named the rogue within ``limit`` s (wall), else ``None``: a graph node's ``sources``
    status (at its 1 Hz diagnostics), or the guard of this process's reader."""
    readers = {'cable_states': watch.guard, '/diagnostics': client.consumer.sources,
               'trajectory_generator/goal_status': client.status.sources}
    deadline = time.monotonic() + limit
    while True:
        by = sorted({text.split(':')[0].split('/')[-1] for text in watch.texts
                     if rogue_name in text})
        if topic in READ_HERE and any(rogue_name in name
                                      for name in readers[topic].intruders(topic)):
            by.append('soak client')
        if by:
            return ', '.join(by)
        if time.monotonic() >= deadline:
            return None
        client.spin_for(0.1)


def recover(client: GraphClient, graph: Graph, watch: Watch, limit: float = 60.0) -> bool:
    """Reset latched faults until the plant follows again (as soak.py)."""
    from std_srvs.srv import SetBool, Trigger
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if watch.state == 'following':
            return True
        call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=True))
        call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
        client.spin_for(0.3)
    return watch.state == 'following'


def settle(client: GraphClient, watch: Watch, limit: float = 30.0) -> None:
    """Spin until the carrier is still (1 mm over the last 50 samples) or ``limit`` s."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        client.spin_for(0.1)
        recent = watch.positions[-50:]
        if len(recent) == 50 and np.ptp(np.array(recent), axis=0).max() < 1e-3:
            return


REFUSED_GOALS = collections.Counter()  # random goals the trajectory generator refused


def fly_to_a_random_goal(client: GraphClient, graph: Graph, watch: Watch, rig, rng):
    """Send random goals of the goal workspace until the trajectory generator takes one (it
    also refuses a goal the ropes cannot hold with its tension margin); return it."""
    for _ in range(50):
        goal = random_goal(rig, rng)
        watch.clear()
        client.send_goal(goal, rig.world_frame)
        client.spin_until(lambda: client.status.state is not None, 30.0, 'the goal status',
                          check=graph.failed)
        if client.status.state != 'rejected':
            return goal
        REFUSED_GOALS['rejected'] += 1
    raise RuntimeError('50 random goals in a row refused: ' + client.status.message)


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    s = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


def attack(topic: str, rng, client: GraphClient, watch: Watch, context, namespace: str,
           name: str, envelope: Envelope,
           durations: tuple[float, float]) -> tuple[float, int, int]:
    """Publish plausible messages on ``topic`` from a new node ``name`` for a random time;
    returns (duration [s], messages sent, most subscriptions matched at a time: 0 if the rogue
    was gone before DDS discovery matched it to any reader, this process's included)."""
    import rclpy
    msg_type, pub_qos, _ = _types()[topic]
    rogue = rclpy.create_node(name, namespace=namespace, context=context,
                              start_parameter_services=False)
    try:
        pub = rogue.create_publisher(msg_type, topic, pub_qos)
        period = 1.0 / RATES.get(topic, LOOP_RATE)
        duration = float(rng.uniform(*durations))
        end = time.monotonic() + duration
        sent = matched = 0
        while time.monotonic() < end:
            matched = max(matched, pub.get_subscription_count())
            template = watch.latest.get(topic)
            if template is not None:
                pub.publish(plausible(topic, template, rng, client.node.get_clock().now()
                                      .to_msg(), envelope))
                sent += 1
            client.spin_for(period)
        rogue.destroy_publisher(pub)
    finally:
        rogue.destroy_node()
    return duration, sent, matched


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=200)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--out', default='out/soak_intruders')
    parser.add_argument('--topics', nargs='+', choices=TOPICS, default=list(TOPICS),
                        metavar='TOPIC', help='the topics to attack (default: every one)')
    parser.add_argument('--duration', nargs=2, type=float, default=DURATION,
                        metavar=('MIN', 'MAX'), help='range of the attack\'s duration [s] '
                        f'(default {DURATION[0]:g} {DURATION[1]:g})')
    parser.add_argument('--wall-limit', type=float, metavar='S',
                        help='start no run after S seconds of wall time (the summary says how '
                        'many ran)')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be at least 1, got {args.runs}')
    if not 0.0 < args.duration[0] <= args.duration[1]:
        parser.error(f'--duration takes 0 < MIN <= MAX, got {args.duration}')
    import rclpy
    from rclpy.context import Context
    rig = load_rig()
    envelope = Envelope(rig)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    namespace = f'intruders{os.getpid()}'
    params = write_params_file(out / 'params.yaml', {},
                               {'sim_plant': {'initial_position': [1.5, 0.6, -0.6]}})
    graph = Graph(namespace, params, 'elastic', ros_environment(), out / 'logs', bringup=False,
                  lockstep=True)
    started = time.monotonic()
    graph.start()
    client = GraphClient(namespace, use_sim_time=True, name='soak_intruders')
    context = Context()
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'], context=context)
    watch = Watch(client, namespace)
    rows: list[dict] = []
    try:
        client.watch_commands()
        client.watch_controller()
        client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
        client.spin_until(client.commands_heard, 30.0, 'the trajectory generator on '
                          'carrier_goal', check=graph.failed)
        client.spin_until(client.controller_tracking, 30.0, 'pd_controller tracking',
                          check=graph.failed)
        # (the goal status comes with the first goal)
        client.spin_until(lambda: all(t in watch.latest for t in TOPICS
                                      if t != 'trajectory_generator/goal_status'), 30.0,
                          'a message of every internal topic', check=graph.failed)
        for run in range(args.runs):
            if args.wall_limit is not None and time.monotonic() - started > args.wall_limit:
                print(f'wall limit of {args.wall_limit:g} s reached after {run} runs', flush=True)
                break
            topics = args.topics
            topic = topics[run % len(topics)] if run < len(topics) \
                else str(rng.choice(topics))
            settle(client, watch)
            start = watch.positions[-1].copy()
            goal = fly_to_a_random_goal(client, graph, watch, rig, rng)
            t0 = client.now_ns()
            delay = float(rng.uniform(0.0, 2.0))
            client.spin_until(lambda: client.now_ns() - t0 >= delay * 1e9, 60.0, 'the instant',
                              check=graph.failed)
            rogue_name = f'intruder_{run}'
            duration, sent, matched = attack(topic, rng, client, watch, context, namespace,
                                             rogue_name, envelope, args.duration)
            named = named_within(client, watch, topic, f'/{namespace}/{rogue_name}')
            recovered = recover(client, graph, watch)
            if recovered and client.status.state not in ('reached', 'failed'):
                client.send_goal(goal, rig.world_frame)  # a tripped move is flown again
            settle(client, watch)
            p = np.array(watch.positions).reshape(-1, 3)
            breaches = int(sum(envelope.violation(q) is not None for q in p))
            peak = max(watch.tensions, default=0.0)
            deviation = float(segment_distance(p, start, goal).max()) if len(p) else 0.0
            row = {'run': run, 'topic': topic, 'goal': goal.round(3).tolist(), 'at': delay,
                   'duration': duration, 'sent': sent, 'matched': matched, 'samples': len(p),
                   'breaches': breaches,
                   'peak tension': peak, 'over': int(sum(t > rig.rope.tension_max
                                                         for t in watch.tensions)),
                   'named by': named, 'deviation': deviation, 'recovered': recovered,
                   'end error': float(np.linalg.norm(p[-1] - goal)) if len(p) else None}
            rows.append(row)
            print(f'[{run + 1}/{args.runs}] {topic:34s} at {delay:.2f} s for {duration:.1f} s '
                  f'({sent} msgs): {len(p)} samples, {breaches} breaches, peak {peak:.0f} N, '
                  f'deviation {deviation * 1e3:.1f} mm, '
                  f'{"named by " + named if named else "NOT NAMED"}'
                  f'{"" if recovered else ", NOT RECOVERED"}', flush=True)
            if not recovered:
                break
    finally:
        (out / 'soak_intruders.json').write_text(json.dumps({'runs': rows}, indent=1))
        rclpy.try_shutdown(context=context)
        client.close()
        graph.stop()
    wall = time.monotonic() - started
    return summary(rows, rig.rope.tension_max, wall)


def summary(rows: list[dict], tension_max: float, wall: float) -> int:
    """Print the table per topic; 1 if anything was unsafe or unnamed."""
    by_topic: dict[str, list[dict]] = collections.defaultdict(list)
    for row in rows:
        by_topic[row['topic']].append(row)
    print(f'\n{"topic":34s} {"runs":>5s} {"breaches":>9s} {"max T [N]":>10s} {"named":>6s} '
          f'{"max dev [mm]":>13s}')
    for topic in TOPICS:
        runs = by_topic.get(topic, [])
        if not runs:
            continue
        print(f'{topic:34s} {len(runs):5d} {sum(r["breaches"] for r in runs):9d} '
              f'{max(r["peak tension"] for r in runs):10.0f} '
              f'{sum(bool(r["named by"]) for r in runs):6d} '
              f'{max(r["deviation"] for r in runs) * 1e3:13.1f}')
    breaches = sum(r['breaches'] for r in rows)
    over = sum(r['over'] for r in rows)
    unnamed = sum(not r['named by'] for r in rows)
    unmatched = sum(not r['named by'] and not r.get('matched', 1) for r in rows)
    unrecovered = sum(not r['recovered'] for r in rows)
    samples = sum(r['samples'] for r in rows)
    print(f'\n{len(rows)} runs in {wall:.0f} s (wall): {breaches} envelope breaches in {samples} '
          f'samples, {over} tensions above {tension_max:g} N (highest '
          f'{max((r["peak tension"] for r in rows), default=0.0):.0f} N), {unnamed} intruders '
          f'not named ({unmatched} of them gone before DDS matched them to any reader), '
          f'{unrecovered} runs not recovered')
    print(f'random goals the trajectory generator refused (drawn again): '
          f'{REFUSED_GOALS["rejected"]}')
    print('service calls asked again (no answer in 10 s): '
          + (', '.join(f'{k} {v}' for k, v in sorted(LOST_ANSWERS.items())) or 'none'))
    return 1 if breaches or over or unnamed or unrecovered or not rows else 0


if __name__ == '__main__':
    sys.exit(main())
