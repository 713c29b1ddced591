# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_record and ccpr_replay through DDS: a flight (goals with stamps, a stick) is recorded
by the real recorder in a process of its own, replayed by ccpr_replay, and the subscriber gets
the same commands with the same spacing and stamps moved by one offset."""

import os
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, TwistStamped  # noqa: E402

from ccpr_ros.ros import conversions, qos  # noqa: E402
from ccpr_ros.tools import replay  # noqa: E402
from ccpr_ros.tools.record import topics  # noqa: E402


def test_topics_are_those_of_the_namespace():
    assert topics('ccpr') == ['/ccpr/carrier_goal', '/ccpr/carrier_path', '/ccpr/cmd_vel',
                              '/ccpr/camera_target', '/ccpr/carrier_position',
                              '/ccpr/carrier_setpoint']
    assert topics('', results=False)[0] == '/carrier_goal'


def test_a_recorded_flight_is_replayed_with_its_spacing_and_stamps(ros, tmp_path):
    folder = tmp_path / 'flight'
    ready = tmp_path / 'ready'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.tools.record', str(folder), '--namespace', 'ccpr',
         '--commands-only', '--ready-file', str(ready)], env=dict(os.environ),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        goals = ros.probe.create_publisher(PointStamped, '/ccpr/carrier_goal', qos.COMMAND_PUB)
        sticks = ros.probe.create_publisher(TwistStamped, '/ccpr/cmd_vel', qos.COMMAND_PUB)
        assert ros.spin_until(lambda: goals.get_subscription_count() and
                              sticks.get_subscription_count(), timeout=30.0)
        # A writer may match the recorder's reader before that reader matches it, and what it
        # sends meanwhile reaches nobody (on a loaded host the first 3 goals were lost): the
        # stick goes out until the recorder has one, then the goals.
        stick = TwistStamped()
        stick.header.frame_id = 'world'
        stick.twist.linear.x = 0.2
        deadline = time.monotonic() + 30.0
        while not ready.exists():
            assert time.monotonic() < deadline, 'the recorder recorded nothing in 30 s'
            sticks.publish(stick)
            ros.spin_for(0.1)
        ros.spin_for(0.5)
        sent = []
        for k in range(10):  # a subject at 20 Hz, stamped
            msg = conversions.point_stamped([1.5, 0.6 + 0.01 * k, -0.6], 'world',
                                            conversions.time_msg(100.0 + 0.05 * k))
            goals.publish(msg)
            sent.append(('goal', msg.point.y, 100.0 + 0.05 * k))
            ros.spin_for(0.05)
        ros.spin_for(0.3)
    finally:
        recorder.terminate()
        recorder.wait(timeout=20)
    assert recorder.returncode == 0, recorder.stderr.read()
    got_goals = ros.listen(PointStamped, '/ccpr/carrier_goal', qos.GOAL_SUB)
    got_sticks = ros.listen(TwistStamped, '/ccpr/cmd_vel', qos.GOAL_SUB)
    result = {}
    thread = threading.Thread(target=lambda: result.update(code=replay.replay(
        str(folder), 'ccpr', wait=5.0, quiet=True)))  # no trajectory generator: 5 s for it
    arrivals = []
    got_goals_len = 0
    thread.start()
    deadline = time.monotonic() + 30
    while thread.is_alive() and time.monotonic() < deadline:
        ros.executor.spin_once(timeout_sec=0.002)
        if len(got_goals) > got_goals_len:
            got_goals_len = len(got_goals)
            arrivals.append(time.monotonic())
    thread.join(timeout=5)
    ros.spin_for(0.2)
    assert result.get('code') == 0
    assert [m.point.y for m in got_goals] == pytest.approx([s[1] for s in sent])
    stamps = [conversions.seconds(m.header.stamp) for m in got_goals]
    # the stamps keep their 50 ms spacing exactly, moved by one offset
    assert [b - a for a, b in zip(stamps, stamps[1:])] == pytest.approx([0.05] * 9, abs=1e-6)
    assert abs(stamps[0] - 100.0) > 1.0
    # the spacing of the replay follows the recording (within the host's scheduling)
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    assert 0.03 < sum(gaps) / len(gaps) < 0.12
    assert got_sticks and all(m.twist.linear.x == 0.2 for m in got_sticks)
    # sent without a stamp: replayed without
    assert all(m.header.stamp.sec == m.header.stamp.nanosec == 0 for m in got_sticks)


def test_replay_without_a_graph_or_commands_says_so(tmp_path, capsys):
    assert replay.main([str(tmp_path / 'none')]) == 2
    assert 'ccpr_replay: error' in capsys.readouterr().err
    assert replay.main([str(tmp_path), '--speed', '0']) == 2


def test_the_trajectory_generator_reports_the_publishers_it_has_matched(ros, tmp_path):
    """The handshake ccpr_replay, ccpr_goto and ccpr_demo send their first command on: the
    trajectory generator (a process of its own) counts the publishers each command subscription
    has matched on /diagnostics, and a command sent once it counts a new one reaches it."""
    from rclpy.node import Node

    from ccpr_ros.ros.diagnostics import ConsumerMatch
    namespace = f'match{os.getpid()}'
    log = tmp_path / 'trajectory_generator.log'
    with log.open('w') as out:
        node = subprocess.Popen([sys.executable, '-m', 'ccpr_ros.nodes.trajectory_generator',
                                 '--ros-args', '-r', f'__ns:=/{namespace}'],
                                env=dict(os.environ), stdout=out, stderr=subprocess.STDOUT)
    try:
        sender = ros.add(Node('sender', namespace=namespace, context=ros.context))
        match = ConsumerMatch(sender, 'trajectory_generator')
        assert ros.spin_until(match.heard, 30.0), log.read_text()
        assert match.counts == {'carrier_goal': 0, 'cmd_vel': 0, 'carrier_path': 0}
        # a status of that name whose value is no count changes nothing (and raises nothing)
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        rogue = sender.create_publisher(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS_PUB)
        assert ros.spin_until(lambda: rogue.get_subscription_count() >= 1, 10.0)  # ours
        rogue.publish(DiagnosticArray(status=[DiagnosticStatus(
            name=f'{namespace}/trajectory_generator: goals',
            values=[KeyValue(key='publishers on carrier_goal', value='-1e9')])]))
        ros.spin_for(0.5)
        assert match.counts['carrier_goal'] == 0
        publishers = []
        for msg_type, topic in ((PointStamped, 'carrier_goal'), (PointStamped, 'carrier_goal'),
                                (TwistStamped, 'cmd_vel')):
            match.expect(topic)
            publishers.append(sender.create_publisher(msg_type, topic, qos.COMMAND_PUB))
        assert not match.matched() and match.unmatched() == ['carrier_goal', 'cmd_vel']
        assert ros.spin_until(match.matched, 30.0), match.counts
        assert match.counts == {'carrier_goal': 2, 'cmd_vel': 1, 'carrier_path': 0}
        # the first goal sent now reaches it (no carrier yet: it says it waits)
        publishers[0].publish(conversions.point_stamped([1.5, 0.6, -0.6], 'world',
                                                        conversions.time_msg(0.0)))
        assert ros.spin_until(lambda: 'goal [1.5, 0.6, -0.6] waits until the carrier position '
                              'is known' in log.read_text(), 10.0), log.read_text()
        # and a publisher that leaves is counted out
        sender.destroy_publisher(publishers.pop(1))
        assert ros.spin_until(lambda: match.counts['carrier_goal'] == 1, 30.0), match.counts
    finally:
        node.terminate()
        node.wait(timeout=20)
