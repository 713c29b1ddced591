# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The source guard: a guarded subscription takes its legitimate publisher's messages only."""

from __future__ import annotations

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from std_msgs.msg import String

from ccpr_ros.nodes.common import make_executor
from ccpr_ros.ros import diagnostics, qos
from ccpr_ros.ros.source_guard import SourceGuard


def _guarded(ros, sources, raw=False):
    node = ros.add(Node('listener', namespace='/g', context=ros.context))
    guard = SourceGuard(node, sources)
    got: list = []
    guard.subscribe(String, 'chatter', got.append, qos.STATE_SUB, raw=raw)
    return node, guard, got


def test_only_the_legitimate_publisher_is_heard_and_the_intruder_is_named_once(ros, caplog):
    node, guard, got = _guarded(ros, {'chatter': 'talker'})
    talker = ros.add(Node('talker', namespace='/g', context=ros.context))
    rogue = ros.add(Node('rogue', namespace='/g', context=ros.context))
    good = talker.create_publisher(String, 'chatter', qos.STATE_PUB)
    bad = rogue.create_publisher(String, 'chatter', qos.STATE_PUB)
    assert ros.spin_until(lambda: node.count_publishers('/g/chatter') == 2)
    for i in range(20):
        good.publish(String(data=f'good {i}'))
        bad.publish(String(data=f'bad {i}'))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: len(got) == 20 and guard.ignored('chatter') == 20)
    assert [m.data for m in got] == [f'good {i}' for i in range(20)]
    assert guard.intruders('chatter') and guard.intruders()[0].startswith('/g/rogue (GID ')
    assert len(guard.intruders()) == 1
    (task, level, message, values), = guard.statuses()
    assert level == diagnostics.ERROR and '/g/rogue' in message
    assert values['ignored on /g/chatter'] == 20


def test_raw_subscriptions_get_bytes(ros):
    node, guard, got = _guarded(ros, {'chatter': ('talker',)}, raw=True)
    talker = ros.add(Node('talker', namespace='/g', context=ros.context))
    pub = talker.create_publisher(String, 'chatter', qos.STATE_PUB)
    assert ros.spin_until(lambda: node.count_publishers('/g/chatter') == 1)
    pub.publish(String(data='x'))
    assert ros.spin_until(lambda: len(got) == 1)
    assert isinstance(got[0], bytes)
    assert next(iter(guard.statuses()))[1] == diagnostics.OK


def test_an_impostor_in_another_participant_is_not_trusted(ros):
    node, guard, got = _guarded(ros, {'chatter': 'talker'})
    talker = ros.add(Node('talker', namespace='/g', context=ros.context))
    good = talker.create_publisher(String, 'chatter', qos.STATE_PUB)
    assert ros.spin_until(lambda: node.count_publishers('/g/chatter') == 1)
    good.publish(String(data='first'))
    assert ros.spin_until(lambda: len(got) == 1)
    other = Context()
    rclpy.init(context=other)
    try:
        impostor = Node('talker', namespace='/g', context=other)
        executor = make_executor(context=other)
        executor.add_node(impostor)
        bad = impostor.create_publisher(String, 'chatter', qos.STATE_PUB)
        assert ros.spin_until(lambda: node.count_publishers('/g/chatter') == 2)
        for i in range(10):
            bad.publish(String(data='impostor'))
            good.publish(String(data='real'))
            executor.spin_once(timeout_sec=0.0)
            ros.spin_for(0.01)
        # (the first may go out before the listener has matched the impostor's writer)
        assert ros.spin_until(lambda: guard.ignored('chatter') >= 1 and len(got) == 11)
        assert {m.data for m in got} == {'first', 'real'}
        # (named once discovery has matched the impostor's endpoint to its node name)
        assert ros.spin_until(lambda: '2 DDS participants' in next(iter(guard.statuses()))[2])
        impostor.destroy_node()
        executor.shutdown()
    finally:
        rclpy.try_shutdown(context=other)


def test_a_topic_without_a_named_publisher_is_refused(ros):
    node = ros.add(Node('listener', context=ros.context))
    guard = SourceGuard(node)
    try:
        guard.subscribe(String, 'chatter', print, qos.STATE_SUB)
    except ValueError as exc:
        assert "'chatter'" in str(exc) and 'carrier_position' in str(exc)
    else:
        raise AssertionError('no error')


def test_a_flood_does_not_push_the_legitimate_sample_out_of_a_keep_last_1_history(ros):
    node = ros.add(Node('listener', namespace='/g', context=ros.context))
    guard = SourceGuard(node, {'chatter': 'talker'})
    got: list = []
    guard.subscribe(String, 'chatter', got.append, qos.LOOP_SUB)
    talker = ros.add(Node('talker', namespace='/g', context=ros.context))
    rogue = ros.add(Node('rogue', namespace='/g', context=ros.context))
    good = talker.create_publisher(String, 'chatter', qos.STATE_PUB)
    bad = rogue.create_publisher(String, 'chatter', qos.STATE_PUB)
    assert ros.spin_until(lambda: node.count_publishers('/g/chatter') == 2)
    bad.publish(String(data='warm-up'))  # the rogue named before the burst
    assert ros.spin_until(lambda: guard.ignored('chatter') == 1)
    good.publish(String(data='real'))
    for _ in range(20):  # before the listener runs: a plain keep-last-1 reader keeps only these
        bad.publish(String(data='flood'))
    assert ros.spin_until(lambda: guard.ignored('chatter') == 21)
    assert [m.data for m in got] == ['real']
