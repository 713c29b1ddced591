#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The cost of the source check per message (ccpr_ros/ros/source_guard.py).

    .venv/bin/python scripts/bench_source_guard.py [--messages 3000] [--executor events]

One process, one publisher node (the legitimate one) and two subscriber nodes, each on a topic
of its own with a ``joint_states`` message: one with a plain raw subscription, one with a
guarded raw subscription. Messages go out one at a time, alternating between the two (ping:
the next once its callback has run), so each callback's cost is measured on its own. Prints,
in the same run, the median cost of the callback as the executor calls it (the guarded one
includes the twin reader's take and the GID lookup) and the median round trip publish ->
callback of each, and their ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=3000)
    parser.add_argument('--executor', choices=('events', 'single'), default='events')
    args = parser.parse_args()
    os.environ['CCPR_EXECUTOR'] = args.executor

    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ccpr_ros.nodes.common import make_executor
    from ccpr_ros.ros import qos
    from ccpr_ros.ros.source_guard import SourceGuard

    rclpy.init()
    executor = make_executor()
    talker = Node('sim_plant', namespace='/bench')
    plain_node = Node('plain', namespace='/bench')
    guarded_node = Node('guarded', namespace='/bench')
    for node in (talker, plain_node, guarded_node):
        executor.add_node(node)
    received = {'plain': [], 'guarded': []}
    callback_cost = {'plain': [], 'guarded': []}

    def on_plain(data: bytes) -> None:
        received['plain'].append(time.perf_counter())

    def on_guarded(data: bytes) -> None:
        received['guarded'].append(time.perf_counter())

    # two topics, so that each message wakes one callback only; the messages alternate
    plain = plain_node.create_subscription(JointState, 'plain', on_plain, qos.LOOP_SUB,
                                           raw=True)
    guard = SourceGuard(guarded_node, {'guarded': 'sim_plant'})
    guarded = guard.subscribe(JointState, 'guarded', on_guarded, qos.LOOP_SUB, raw=True)

    def timed(name: str, inner):
        def call(data: bytes) -> None:
            t0 = time.perf_counter()
            inner(data)
            callback_cost[name].append(time.perf_counter() - t0)
        return call

    plain.callback = timed('plain', plain.callback)
    guarded.subscription.callback = timed('guarded', guarded.subscription.callback)
    pubs = {'plain': talker.create_publisher(JointState, 'plain', qos.STATE_PUB),
            'guarded': talker.create_publisher(JointState, 'guarded', qos.STATE_PUB)}
    msg = JointState(name=['winch_1', 'winch_2', 'winch_3', 'winch_4'],
                     position=[0.1] * 4, velocity=[0.0] * 4, effort=[0.5] * 4)
    deadline = time.monotonic() + 10.0
    while (plain.get_publisher_count() < 1 or guarded.get_publisher_count() < 1) \
            and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    trips = {'plain': [], 'guarded': []}
    for i in range(args.messages + 50):  # the first 50: discovery settles, the guard learns
        for name, pub in pubs.items():
            count = len(received[name])
            t0 = time.perf_counter()
            pub.publish(msg)
            stop = time.monotonic() + 1.0
            while len(received[name]) == count and time.monotonic() < stop:
                executor.spin_once(timeout_sec=0.01)
            if len(received[name]) > count and i >= 50:
                trips[name].append(received[name][-1] - t0)
        if i == 49:
            for values in callback_cost.values():
                values.clear()
    rclpy.shutdown()
    us = 1e6
    cost = {name: statistics.median(values) * us for name, values in callback_cost.items()}
    trip = {name: statistics.median(values) * us for name, values in trips.items()}
    print(f'{args.messages} messages each (sensor_msgs/JointState, 4 joints, alternating), '
          f'executor {args.executor}; timed plain {len(trips["plain"])}, guarded '
          f'{len(trips["guarded"])}, ignored {guard.ignored("guarded")}')
    print(f'callback as the executor calls it: plain {cost["plain"]:.1f} us, guarded '
          f'{cost["guarded"]:.1f} us (ratio {cost["guarded"] / cost["plain"]:.2f}); the source '
          f'check costs {cost["guarded"] - cost["plain"]:.1f} us per message')
    print(f'publish -> callback: plain {trip["plain"]:.1f} us, guarded {trip["guarded"]:.1f} us '
          f'(ratio {trip["guarded"] / trip["plain"]:.2f})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
