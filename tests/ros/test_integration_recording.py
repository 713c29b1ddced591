# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The MCAP recorder against a publisher in another process, and the time-series reader.

A scripted publisher sends the six topics of the control loop with values that are known
functions of the sample index, plus a best-effort topic and a latched (transient-local) one;
``python -m ccpr_ros.recording`` records the graph. The bag must hold every message as the
publisher serialized it, carry self-contained ``ros2msg`` schemas, and rebuild the time series
the publisher encoded.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/ros/conftest.py

from pathlib import Path  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros import recording  # noqa: E402
from ccpr_ros.core import report  # noqa: E402
from ccpr_ros.core.config import load_rig  # noqa: E402
from ccpr_ros.tools.demo import ros_environment, stop_process  # noqa: E402

pytestmark = [pytest.mark.ros]

RATE = 100.0  # [Hz]
PUBLISHER = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from geometry_msgs.msg import PointStamped, Transform
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import (JointTrajectory, JointTrajectoryPoint,
                                 MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint)

rate, t0, u_max = float(sys.argv[1]), int(sys.argv[2]), float(sys.argv[4])
rclpy.init()
node = rclpy.create_node('fake_graph', namespace=sys.argv[3])
pubs = {name: node.create_publisher(kind, name, 10) for name, kind in [
    ('joint_states', JointState), ('motor_commands', JointState), ('cable_states', JointState),
    ('carrier_position', PointStamped), ('carrier_setpoint', MultiDOFJointTrajectory),
    ('winch_setpoint', JointTrajectory)]}
latched = node.create_publisher(String, 'description', QoSProfile(
    depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
latched.publish(String(data='latched once'))
sensor = node.create_publisher(String, 'chatter', QoSProfile(
    depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
joints = ['winch_1', 'winch_2', 'winch_3', 'winch_4']
k = 0

def tick():
    global k
    stamp_ns = t0 + int(k * 1e9 / rate)
    sec, nsec = divmod(stamp_ns, 10**9)
    t = k / rate
    def js(names, **fields):
        m = JointState(name=names, **fields)
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        return m
    # Names deliberately out of order: the reader must sort by name.
    pubs['joint_states'].publish(js(joints[::-1], position=[4 + t, 3 + t, 2 + t, 1 + t]))
    pubs['motor_commands'].publish(js(joints, effort=[u_max, -u_max, 5.0, u_max - 1e-3]))
    pubs['cable_states'].publish(js(['cable_1', 'cable_2', 'cable_3', 'cable_4'],
                                    effort=[10.0 + t, 0.0, -1.0, 20.0]))
    p = PointStamped()
    p.header.stamp.sec, p.header.stamp.nanosec = sec, nsec
    p.header.frame_id = 'world'
    p.point.x, p.point.y, p.point.z = 1.0 + t, 0.5, -0.5 - t
    pubs['carrier_position'].publish(p)
    sp = MultiDOFJointTrajectory(joint_names=['carrier'])
    sp.header = p.header
    tr = Transform()
    tr.translation.x, tr.translation.y, tr.translation.z = 1.01 + t, 0.5, -0.5 - t
    sp.points = [MultiDOFJointTrajectoryPoint(transforms=[tr])]
    pubs['carrier_setpoint'].publish(sp)
    ws = JointTrajectory(joint_names=joints)
    ws.header = p.header
    ws.points = [JointTrajectoryPoint(positions=[1.5 + t, 2.5 + t, 3.5 + t, 4.5 + t])]
    pubs['winch_setpoint'].publish(ws)
    sensor.publish(String(data=str(k)))
    k += 1

node.create_timer(1.0 / rate, tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
print(k, flush=True)
'''


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp('rec')
    namespace = f'rec{os.getpid()}'
    env = ros_environment()
    t0 = 1_700_000_000 * 10**9
    u_max = load_rig().motor.voltage_limit
    publisher = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(RATE), str(t0), namespace,
                                  repr(u_max)],
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True)
    ready = folder / 'ready'
    recorder = None
    try:
        time.sleep(1.0)  # the latched message is out before the recorder exists
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'ccpr_ros.recording', str(folder / 'bag'), '--ready-file',
             str(ready)], env=env, stderr=subprocess.PIPE, text=True, start_new_session=True)
        deadline = time.monotonic() + 60.0
        while not ready.exists():
            assert time.monotonic() < deadline, 'the recorder did not start'
            assert recorder.poll() is None, recorder.stderr.read()
            time.sleep(0.05)
        time.sleep(3.0)
        os.killpg(recorder.pid, signal.SIGINT)
        assert recorder.wait(timeout=20) == 0, recorder.stderr.read()
    finally:
        if recorder is not None:
            stop_process(recorder)
        stop_process(publisher)
    return folder / 'bag', namespace, t0


def test_bag_layout_and_metadata(bag):
    folder, namespace, _ = bag
    assert sorted(p.name for p in folder.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['bag_0.mcap']
    summary = recording.topic_summary(folder)
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {topic: n for topic, (_, n) in summary.items()}
    assert info['message_count'] == sum(counts.values())
    ns = f'/{namespace}'
    assert summary[f'{ns}/joint_states'][0] == 'sensor_msgs/msg/JointState'
    assert summary[f'{ns}/carrier_setpoint'][0] == 'trajectory_msgs/msg/MultiDOFJointTrajectory'
    # 3 s at 100 Hz, less discovery (slow on a loaded host): samples, and about as many on each
    # loop topic (each is subscribed at its own discovery round).
    loop = [summary[f'{ns}/{t}'][1] for t in ('joint_states', 'motor_commands', 'cable_states',
                                               'carrier_position', 'carrier_setpoint',
                                               'winch_setpoint')]
    assert min(loop) >= 50 and max(loop) - min(loop) <= 0.15 * max(loop), loop
    assert summary[f'{ns}/description'][1] == 1          # latched: delivered late, once
    assert summary[f'{ns}/chatter'][1] >= 50            # best-effort publisher: still recorded
    qos = yaml.safe_load(next(t['topic_metadata']['offered_qos_profiles']
                              for t in info['topics_with_message_count']
                              if t['topic_metadata']['name'] == f'{ns}/description'))
    assert qos[0]['durability'] == 1  # transient local, as rosbag2 writes it


def test_messages_are_the_publishers_bytes(bag):
    """Raw CDR went in untouched: rclpy deserializes it to what the schema decoder reads."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    folder, namespace, _ = bag
    with recording.bag_file(folder).open('rb') as stream:
        reader = make_reader(stream)
        checked = 0
        for _, channel, message in reader.iter_messages(topics=[f'/{namespace}/joint_states']):
            msg = deserialize_message(message.data, JointState)
            assert list(msg.name) == ['winch_4', 'winch_3', 'winch_2', 'winch_1']
            checked += 1
    decoded = [m for _, _, m in recording.read_messages(folder, [f'/{namespace}/joint_states'])]
    assert checked == len(decoded) > 0
    assert list(decoded[0].name) == ['winch_4', 'winch_3', 'winch_2', 'winch_1']


def test_schemas_are_self_contained():
    text = recording.message_definition('trajectory_msgs/msg/MultiDOFJointTrajectory')
    sections = text.split(recording.DELIMITER + '\n')
    names = [s.splitlines()[0] for s in sections[1:]]
    assert names[0].startswith('MSG: ')
    for dep in ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Transform',
                'geometry_msgs/Vector3', 'geometry_msgs/Quaternion', 'geometry_msgs/Twist',
                'builtin_interfaces/Duration',
                'trajectory_msgs/MultiDOFJointTrajectoryPoint'):
        assert f'MSG: {dep}' in names, (dep, names)
    assert len(names) == len(set(names))  # each dependency once


def test_timeseries_from_the_recording(bag):
    folder, namespace, t0 = bag
    rig = load_rig()
    ts = recording.read_timeseries(folder, rig, namespace)
    assert list(ts) == list(report.COLUMNS)
    t = ts['t']
    assert np.allclose(np.diff(t), 1.0 / RATE, atol=1e-9)
    first = ts['x'][0] - 1.0  # the publisher's t of the first joint_states recorded
    tt = t + first
    np.testing.assert_allclose(ts['x'], 1.0 + tt, atol=1e-9)
    np.testing.assert_allclose(ts['z'], -0.5 - tt, atol=1e-9)
    np.testing.assert_allclose(ts['x_ref'], 1.01 + tt, atol=1e-9)
    for i in range(1, 5):
        np.testing.assert_allclose(ts[f'theta_{i}'], i + tt, atol=1e-9)
        np.testing.assert_allclose(ts[f'theta_ref_{i}'], i + 0.5 + tt, atol=1e-9)
    # |u| >= voltage_limit saturates; 1 mV below does not.
    assert ts['sat_1'].all() and ts['sat_2'].all()
    assert not ts['sat_3'].any() and not ts['sat_4'].any()
    np.testing.assert_allclose(ts['force_1'], 10.0 + tt, atol=1e-9)
    # A rope is slack when its tension is <= 0.
    assert not ts['slack_1'].any() and ts['slack_2'].all() and ts['slack_3'].all()
    assert not ts['slack_4'].any()
    # For the paper model force_i is its F_i = -tension, as ccpr_scenario writes it.
    paper = recording.read_timeseries(folder, rig.replace({'plant.model': 'paper'}), namespace)
    np.testing.assert_allclose(paper['force_1'], -(10.0 + tt), atol=1e-9)
    np.testing.assert_array_equal(paper['slack_2'], ts['slack_2'])
    # A window in header-stamp time: t = 0 at start_ns.
    start = t0 + round((first + 0.1) * RATE) * int(1e9 / RATE)  # a publication stamp
    window = recording.read_timeseries(folder, rig, namespace, start_ns=start,
                                       end_ns=start + int(0.3e9) + 1000)
    assert window['t'][0] == pytest.approx(0.0, abs=1e-9)
    assert window['t'][-1] == pytest.approx(0.3, abs=1e-9)


def test_missing_topics_are_named(bag, tmp_path):
    folder, _, _ = bag
    with pytest.raises(ValueError, match='no messages on'):
        recording.read_timeseries(folder, load_rig(), 'elsewhere')
    with pytest.raises(FileNotFoundError):
        recording.bag_file(tmp_path)


def test_recording_folder_must_be_new(bag):
    folder, _, _ = bag
    with pytest.raises(FileExistsError):
        recording.BagWriter(folder)
    assert Path(folder / 'bag_0.mcap').stat().st_size > 0
