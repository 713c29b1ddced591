#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Fault-injection soak of the sim graph in lockstep: many runs, each with one random fault at a
random instant of a random move, and the safe outcome counted.

Faults: a node killed (SIGKILL) and restarted, a node stopped (SIGSTOP) and continued, a rogue
publisher on ``motor_commands``, a huge disturbance (1e6 N, 1e308 N), ``~/enable`` false then
true, commands with stale stamps. After each fault the rig is brought back (``~/reset_faults``
once the cause has gone) and must follow again. Counted over all runs: samples of the carrier
outside the safety envelope, rope tensions above ``rope.tension_max``, faults not named in
``/diagnostics`` or ``safety_state``, runs that did not recover.

    .venv/bin/python scripts/soak.py [--runs 200] [--seed 1] [--out out/soak]

One graph (one process per node, namespace ``soak<pid>``), DDS on localhost in
``ROS_DOMAIN_ID`` (default 77).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
from pathlib import Path
import signal
import sys
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '77')

import numpy as np  # noqa: E402

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.motion.goal_check import goal_rejection  # noqa: E402
from ccpr_ros.core.safety.envelope import Envelope  # noqa: E402
from ccpr_ros.tools.graph_session import (Graph, GraphClient, ros_environment,  # noqa: E402
                                          write_params_file)

FAULTS = ('kill', 'sigstop', 'rogue', 'disturbance', 'disable', 'stale_stamps')
NODES = ('pd_controller', 'trajectory_generator', 'inverse_kinematics', 'sim_plant')
# What names each fault (a word of a non-OK /diagnostics status or of safety_state).
NAMES = {'kill': ('command watchdog', 'stale', 'no joint_states', 'winch_setpoint', 'waited'),
         'sigstop': ('command watchdog', 'stale', 'no joint_states', 'winch_setpoint', 'stall',
                     'waited'),
         'rogue': ('command source',), 'disturbance': ('max_disturbance',),
         'disable': ('disabled',), 'stale_stamps': ('stamp',)}


class Watch:
    """Everything the soak counts, from the graph's topics."""

    def __init__(self, client: GraphClient) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.positions: list[np.ndarray] = []
        self.tensions: list[float] = []
        self.texts: list[str] = []
        self.state = None
        node = client.node
        node.create_subscription(PointStamped, 'carrier_position', lambda m: self.positions.append(
            np.array([m.point.x, m.point.y, m.point.z])), deep)
        node.create_subscription(JointState, 'cable_states',
                                 lambda m: self.tensions.append(max(m.effort)), deep)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        node.create_subscription(DiagnosticStatus, 'safety_state', self._on_state, latched)

    def _on_diagnostics(self, msg) -> None:
        self.texts += [f'{s.name}: {s.message}' for s in msg.status if s.level != s.OK]

    def _on_state(self, msg) -> None:
        self.state = {kv.key: kv.value for kv in msg.values}['state']
        self.texts.append(f'safety_state {self.state}: {msg.message}')

    def clear(self) -> None:
        self.positions.clear()
        self.tensions.clear()
        self.texts.clear()


def random_goal(rig, rng) -> np.ndarray:
    while True:
        p = rng.uniform([0.0, 0.0, -rig.box[2]], [rig.box[0], rig.box[1], 0.0])
        if goal_rejection(p, rig.world_frame, rig) is None:
            return p


LOST_ANSWERS = collections.Counter()  # service calls asked again: their answer never came


def call(client: GraphClient, graph: Graph, srv_type, name: str, request, tries: int = 3):
    """Call a service of the graph. A new client can see the service ready before the
    server's side has matched it, and its request or answer is then lost (seen once in 168
    runs at load 8: no answer in 60 s, none logged by the server): ask again, with a new
    client, after 10 s; such calls are counted in the summary."""
    for attempt in range(tries):
        service = client.node.create_client(srv_type, f'/{graph.namespace}/{name}')
        try:
            client.spin_until(service.service_is_ready, 60.0, f'service {name}',
                              check=graph.failed)
            future = service.call_async(request)
            deadline = time.monotonic() + 10.0
            while not future.done() and time.monotonic() < deadline:
                client.spin_for(0.05)
            if future.done():
                return future.result()
            LOST_ANSWERS[name] += 1
        finally:
            client.node.destroy_client(service)
    raise TimeoutError(f'no answer of {name} in {tries} tries of 10 s')


def named_within(client: GraphClient, watch: Watch, kind: str, limit: float = 3.0) -> bool:
    """Whether the fault is named within ``limit`` s (wall): a node reports a wait at its next
    1 Hz diagnostics update, which a loaded host delivers late (a 1 s window missed 6 of 200)."""
    deadline = time.monotonic() + limit
    while not any(word in text for text in watch.texts for word in NAMES[kind]):
        if time.monotonic() >= deadline:
            return False
        client.spin_for(0.1)
    return True


def recover(client: GraphClient, graph: Graph, watch: Watch, limit: float = 60.0) -> bool:
    """Reset latched faults until the plant follows again and the carrier is still."""
    from std_srvs.srv import SetBool, Trigger
    deadline = time.monotonic() + limit
    call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=True))
    while time.monotonic() < deadline:
        client.spin_for(0.3)
        if watch.state == 'following':
            return True
        call(client, graph, Trigger, 'sim_plant/reset_faults', Trigger.Request())
    return False


def inject(kind: str, rng, client: GraphClient, graph: Graph, rogue, rig) -> str:
    """Do one fault; return a description."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool
    from ccpr_ros.ros import conversions, qos
    if kind == 'kill':
        name = str(rng.choice(NODES[:3]))
        graph.kill_node(name)
        client.spin_for(float(rng.uniform(0.5, 2.0)))
        graph.start_node(name)
        client.watch_commands()
        client.spin_until(client.loop_closed, 120.0, 'the loop closed again',
                          check=graph.failed)
        return f'kill {name}'
    if kind == 'sigstop':
        name = str(rng.choice(NODES))
        pid = graph.processes[name].pid
        pause = float(rng.uniform(0.5, 2.5))
        os.killpg(pid, signal.SIGSTOP)
        client.spin_for(pause)
        os.killpg(pid, signal.SIGCONT)
        return f'SIGSTOP {name} {pause:.1f} s'
    if kind == 'rogue':
        pub = rogue.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
        deadline = time.monotonic() + 0.8
        k = 0
        while time.monotonic() < deadline:
            pub.publish(conversions.joint_state_msg(
                rig.joints, rogue.get_clock().now().to_msg(),
                effort=np.full(4, (0.0, 1e308, -1e308)[k % 3])))
            k += 1
            client.spin_for(0.01)
        rogue.destroy_publisher(pub)
        return 'rogue motor_commands'
    if kind == 'disturbance':
        pub = client.node.create_publisher(WrenchStamped, 'disturbance', qos.STATE_PUB)
        client.spin_for(0.3)
        for fx in (float(rng.choice([1e6, -1e6, 1e308])), 0.0):
            msg = WrenchStamped()
            msg.header.frame_id = rig.world_frame
            msg.wrench.force.x = fx
            msg.wrench.force.z = float(rng.choice([0.0, 1e5]))
            pub.publish(msg)
            client.spin_for(0.3)
        client.node.destroy_publisher(pub)
        return 'huge disturbance'
    if kind == 'disable':
        call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=False))
        client.spin_for(float(rng.uniform(0.5, 2.0)))
        call(client, graph, SetBool, 'sim_plant/enable', SetBool.Request(data=True))
        return 'disable / enable'
    if kind == 'stale_stamps':
        pub = rogue.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)
        old = conversions.time_msg(max(client.now_ns() * 1e-9 - 5.0, 0.0))
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            pub.publish(conversions.joint_state_msg(rig.joints, old, effort=np.full(4, 5.0)))
            client.spin_for(0.01)
        rogue.destroy_publisher(pub)
        return 'stale stamps'
    raise ValueError(kind)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=200)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--out', default='out/soak')
    args = parser.parse_args()
    import rclpy
    from rclpy.context import Context
    rig = load_rig()
    envelope = Envelope(rig)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    namespace = f'soak{os.getpid()}'
    params = write_params_file(out / 'params.yaml', {},
                               {'sim_plant': {'initial_position': [1.5, 0.6, -0.6]}})
    graph = Graph(namespace, params, 'elastic', ros_environment(), out / 'logs', bringup=False,
                  lockstep=True)
    graph.start()
    client = GraphClient(namespace, use_sim_time=True, name='soak')
    context = Context()
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'], context=context)
    rogue = rclpy.create_node(f'rogue_{os.getpid()}', namespace=namespace, context=context,
                              start_parameter_services=False)
    watch = Watch(client)
    client.watch_commands()
    client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
    totals = collections.Counter()
    rows = []
    started = time.monotonic()
    try:
        for run in range(args.runs):
            kind = FAULTS[run % len(FAULTS)] if run < len(FAULTS) else str(rng.choice(FAULTS))
            goal = random_goal(rig, rng)
            watch.clear()
            client.send_goal(goal, rig.world_frame)
            t0 = client.now_ns()
            delay = float(rng.uniform(0.0, 1.5))
            client.spin_until(lambda: client.now_ns() - t0 >= delay * 1e9, 60.0, 'the instant',
                              check=graph.failed)
            what = inject(kind, rng, client, graph, rogue, rig)
            client.spin_for(1.0)
            named = named_within(client, watch, kind)
            recovered = recover(client, graph, watch)
            p = np.array(watch.positions).reshape(-1, 3)
            breaches = sum(envelope.violation(q) is not None for q in p)
            over = sum(t > rig.rope.tension_max for t in watch.tensions)
            nonfinite = int(np.sum(~np.isfinite(p)))
            row = {'run': run, 'fault': what, 'kind': kind, 'goal': goal.round(3).tolist(),
                   'at': delay, 'samples': len(p), 'breaches': int(breaches),
                   'tension over': int(over), 'peak tension': max(watch.tensions, default=0.0),
                   'non-finite': nonfinite, 'named': named, 'recovered': recovered}
            rows.append(row)
            totals['runs'] += 1
            totals[f'kind {kind}'] += 1
            totals['breaches'] += breaches
            totals['tension over'] += over
            totals['non-finite'] += nonfinite
            totals['not named'] += not named
            totals['not recovered'] += not recovered
            print(f'[{run + 1}/{args.runs}] {what:28s} at {delay:.2f} s: {len(p)} samples, '
                  f'{breaches} breaches, peak {row["peak tension"]:.0f} N, '
                  f'{"named" if named else "NOT NAMED"}, '
                  f'{"recovered" if recovered else "NOT RECOVERED"}', flush=True)
            if not recovered:
                break
    finally:
        (out / 'soak.json').write_text(json.dumps({'totals': totals, 'runs': rows}, indent=1))
        rogue.destroy_node()
        rclpy.try_shutdown(context=context)
        client.close()
        graph.stop()
    print(f'\n{totals["runs"]} runs in {time.monotonic() - started:.0f} s: '
          f'{totals["breaches"]} envelope breaches, {totals["tension over"]} tensions above '
          f'{rig.rope.tension_max:g} N, {totals["non-finite"]} non-finite values, '
          f'{totals["not named"]} faults not named, {totals["not recovered"]} not recovered')
    print('faults: ' + ', '.join(f'{k[5:]} {v}' for k, v in sorted(totals.items())
                                 if k.startswith('kind ')))
    print('service calls asked again (no answer in 10 s): '
          + (', '.join(f'{k} {v}' for k, v in sorted(LOST_ANSWERS.items())) or 'none'))
    bad = totals['breaches'] + totals['tension over'] + totals['non-finite'] \
        + totals['not named'] + totals['not recovered']
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
