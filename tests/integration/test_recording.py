# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The MCAP recorder against publishers in other processes, and the time-series reader.

A scripted publisher sends the six topics of the control loop with values that are known
functions of the sample index, plus a best-effort topic, a latched (transient-local) one and one
stamped at the instant of sending; ``python -m ccpr_ros.ros.bag.recorder`` records the graph. The
bag must hold every message as the publisher serialized it, be a rosbag2 (Jazzy, metadata
version 9) bag that the ``mcap`` library and ``rosbags`` both read, carry the installed type
hashes and the publishers' QoS, time stamp as ``ros2 bag record`` does (on wall and on sim time),
and rebuild (:mod:`ccpr_ros.core.studies.timeseries` of :mod:`ccpr_ros.ros.bag.reader`'s
messages) the time series the publisher encoded. A recorder killed with SIGKILL must leave a
bag of everything but its last flush; ``ccpr_demo`` must say so when its recorder dies and keep
what it recorded.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/conftest.py

import json  # noqa: E402
from pathlib import Path  # noqa: E402
import random  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

pytest.importorskip('rclpy')

from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.core.studies import report, timeseries  # noqa: E402
from ccpr_ros.ros.bag.reader import read_messages, topic_summary  # noqa: E402
from ccpr_ros.ros.bag.rosbag2 import bag_file, BagWriter  # noqa: E402
from ccpr_ros.ros.bag.schema import DELIMITER, message_definition  # noqa: E402
from ccpr_ros.tools.graph_session import ros_environment, stop_process  # noqa: E402

pytestmark = [pytest.mark.ros]


def read_timeseries(folder, *args, **kwargs) -> dict:
    """The report's time series from a bag, as ``ccpr_demo`` builds it."""
    return timeseries.from_messages(read_messages(folder), *args,
                                    source=f'recording {folder}', **kwargs)


RATE = 100.0  # [Hz]
PUBLISHER = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from geometry_msgs.msg import PointStamped, Transform
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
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
sent = node.create_publisher(Header, 'sent', 10)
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
    stamped = Header(frame_id=str(k))
    stamped.stamp.sec, stamped.stamp.nanosec = divmod(time.time_ns(), 10**9)
    sent.publish(stamped)  # stamped at the instant of sending, on the host's clock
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
            [sys.executable, '-m', 'ccpr_ros.ros.bag.recorder', str(folder / 'bag'),
             '--ready-file', str(ready)], env=env, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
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


def _info(folder: Path) -> dict:
    return yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def _topics(info: dict) -> dict:
    return {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}


def _installed_hash(type_name: str) -> str:
    """The RIHS01 hash rosidl wrote into the installed package (share/pkg/msg/Type.json)."""
    package, _, name = type_name.split('/')
    doc = json.loads((Path(sys.prefix) / 'share' / package / 'msg' / f'{name}.json').read_text())
    return next(h['hash_string'] for h in doc['type_hashes'] if h['type_name'] == type_name)


INFINITE = {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE as rosbag2 writes it


def test_bag_layout_and_metadata(bag):
    folder, namespace, _ = bag
    assert sorted(p.name for p in folder.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    info = _info(folder)
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['bag_0.mcap']
    assert info['ros_distro'] == 'jazzy'
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']  # rosbag2's order
    summary = topic_summary(folder)
    counts = {name: t['message_count'] for name, t in _topics(info).items()}
    assert counts == {topic: n for topic, (_, n) in summary.items()}
    assert info['message_count'] == sum(counts.values()) == info['files'][0]['message_count']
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


def test_qos_and_type_hashes_as_jazzy_writes_them(bag):
    """Per topic: the publisher's QoS in version-9 form and the installed RIHS01 type hash."""
    folder, namespace, _ = bag
    topics = _topics(_info(folder))
    ns = f'/{namespace}'
    # What the graph reports of a remote publisher (history unknown, depth 0), the policies by
    # their rmw names, the default infinite durations as rosbag2 writes rmw_time_t.
    default = {'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
               'durability': 'volatile', 'deadline': INFINITE, 'lifespan': INFINITE,
               'liveliness': 'automatic', 'liveliness_lease_duration': INFINITE,
               'avoid_ros_namespace_conventions': False}
    offered = {name: t['topic_metadata']['offered_qos_profiles'] for name, t in topics.items()}
    assert offered[f'{ns}/joint_states'] == [default]
    assert offered[f'{ns}/description'] == [{**default, 'durability': 'transient_local'}]
    assert offered[f'{ns}/chatter'] == [{**default, 'reliability': 'best_effort'}]
    for name, topic in topics.items():
        meta = topic['topic_metadata']
        assert list(meta) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                              'type_description_hash']
        assert meta['serialization_format'] == 'cdr'
        assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', meta['type_description_hash']), name
        assert meta['type_description_hash'] == _installed_hash(meta['type']), name


def test_channels_and_schemas_as_rosbag2_writes_them(bag):
    from mcap.reader import make_reader

    folder, namespace, _ = bag
    topics = _topics(_info(folder))
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        distro = [m.metadata for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert distro == [{'ROS_DISTRO': 'jazzy'}]
    assert {c.topic for c in summary.channels.values()} == set(topics)
    for channel in summary.channels.values():
        meta = topics[channel.topic]['topic_metadata']
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == 'cdr'
        assert (schema.name, schema.encoding) == (meta['type'], 'ros2msg')
        assert schema.data.decode() == message_definition(meta['type'])
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'] == meta['type_description_hash']
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == \
            meta['offered_qos_profiles']


def _summary_statistics(folder: Path):
    """The statistics of the MCAP file's summary, after checking the footer and the summary's
    CRC on the raw bytes."""
    from mcap.reader import make_reader

    data = bag_file(folder).read_bytes()
    assert data[-8:] == b'\x89MCAP0\r\n' and data[-37] == 0x02  # footer, magic
    summary_start, _, crc = struct.unpack('<QQI', data[-28:-8])
    assert 0 < summary_start and crc == zlib.crc32(data[summary_start:-12])
    with bag_file(folder).open('rb') as stream:
        return make_reader(stream).get_summary().statistics


def test_clean_stop_writes_the_summary(bag):
    """SIGINT: the file ends in a footer whose summary (CRC checked) counts every message."""
    folder, _, _ = bag
    stats = _summary_statistics(folder)
    info = _info(folder)
    assert stats.message_count == info['message_count']
    assert stats.message_start_time == info['starting_time']['nanoseconds_since_epoch']
    assert stats.message_end_time - stats.message_start_time == info['duration']['nanoseconds']
    # Flushed every 0.5 s for the 3 s it ran: a chunk per flush.
    assert stats.chunk_count >= 5


def test_log_and_publish_time(bag):
    """Publish time: the publisher's sending instant; log time: the receipt, later (one host
    clock). The publisher stamps the message just before ``publish``, which takes microseconds:
    a median of 10 ms leaves room for a loaded machine."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    folder, namespace, _ = bag
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        rows = [(msg.stamp.sec * 10**9 + msg.stamp.nanosec, m.publish_time, m.log_time)
                for _, _, m, msg in reader.iter_decoded_messages(topics=[f'/{namespace}/sent'])]
    stamp, publish, log = (np.array(c, dtype=np.int64) for c in zip(*rows))
    assert len(rows) >= 50
    assert np.all(stamp <= publish) and np.all(publish <= log)
    assert np.median(publish - stamp) < 10e6
    assert np.mean(publish != log) > 0.99  # not the receipt time written twice


def test_rosbags_reads_the_bag(bag):
    """An independent reader (rosbags, metadata.yaml and MCAP) decodes every message, the same
    values the mcap reader decodes."""
    from rosbags.highlevel import AnyReader

    folder, namespace, _ = bag
    positions = []
    with AnyReader([folder]) as reader:
        assert reader.message_count == _info(folder)['message_count']
        decoded = 0
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            decoded += 1
            if connection.topic == f'/{namespace}/joint_states':
                positions.append(list(msg.position))
    assert decoded == _info(folder)['message_count']
    ours = [list(m.position) for _, _, m in
            read_messages(folder, [f'/{namespace}/joint_states'])]
    assert positions == ours and len(ours) >= 50


def test_messages_are_the_publishers_bytes(bag):
    """Raw CDR went in untouched: rclpy deserializes it to what the schema decoder reads."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    folder, namespace, _ = bag
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream)
        checked = 0
        for _, channel, message in reader.iter_messages(topics=[f'/{namespace}/joint_states']):
            msg = deserialize_message(message.data, JointState)
            assert list(msg.name) == ['winch_4', 'winch_3', 'winch_2', 'winch_1']
            checked += 1
    decoded = [m for _, _, m in read_messages(folder, [f'/{namespace}/joint_states'])]
    assert checked == len(decoded) > 0
    assert list(decoded[0].name) == ['winch_4', 'winch_3', 'winch_2', 'winch_1']


def test_schemas_are_self_contained():
    text = message_definition('trajectory_msgs/msg/MultiDOFJointTrajectory')
    sections = text.split(DELIMITER + '\n')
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
    ts = read_timeseries(folder, rig, namespace)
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
    paper = read_timeseries(folder, rig.replace({'plant.model': 'paper'}), namespace)
    np.testing.assert_allclose(paper['force_1'], -(10.0 + tt), atol=1e-9)
    np.testing.assert_array_equal(paper['slack_2'], ts['slack_2'])
    # A window in header-stamp time: t = 0 at start_ns.
    start = t0 + round((first + 0.1) * RATE) * int(1e9 / RATE)  # a publication stamp
    window = read_timeseries(folder, rig, namespace, start_ns=start,
                             end_ns=start + int(0.3e9) + 1000)
    assert window['t'][0] == pytest.approx(0.0, abs=1e-9)
    assert window['t'][-1] == pytest.approx(0.3, abs=1e-9)


def test_missing_topics_are_named(bag, tmp_path):
    folder, _, _ = bag
    with pytest.raises(ValueError, match='no messages on'):
        read_timeseries(folder, load_rig(), 'elsewhere')
    with pytest.raises(FileNotFoundError):
        bag_file(tmp_path)


def test_recording_folder_must_be_new(bag):
    folder, _, _ = bag
    with pytest.raises(FileExistsError):
        BagWriter(folder)
    assert Path(folder / 'bag_0.mcap').stat().st_size > 0


def test_message_definition_is_rosbag2s_layout():
    """rosbag2_storage_mcap's layout: the .msg file, then each dependency (sorted, depth first,
    once) after a newline, the 80-'=' delimiter and ``MSG: pkg/Type``."""
    share = Path(sys.prefix) / 'share'

    def msg(package: str, name: str) -> str:
        return (share / package / 'msg' / f'{name}.msg').read_text()

    line = '\n' + '=' * 80 + '\n'
    expected = (msg('sensor_msgs', 'JointState') + line + 'MSG: std_msgs/Header\n'
                + msg('std_msgs', 'Header') + line + 'MSG: builtin_interfaces/Time\n'
                + msg('builtin_interfaces', 'Time'))
    assert message_definition('sensor_msgs/msg/JointState') == expected


# --- sim time ------------------------------------------------------------------------------------

SIM_RATE = 50.0  # [Hz]
SIM_T0 = 1000 * 10**9  # [ns] the graph's sim time at the first tick
SIM_PUBLISHER = r'''
import sys, time
import rclpy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

rate, t0 = float(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node('sim_graph', namespace=sys.argv[3])
clock = node.create_publisher(Clock, 'clock', 10)           # the graph's clock, namespaced
decoy = node.create_publisher(Clock, '/clock', 10)          # another graph's clock
stamped = node.create_publisher(Header, 'stamped', 10)
k = 0

def tick():
    global k
    now = t0 + int(k * 1e9 / rate)
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(now, 10**9)
    clock.publish(msg)
    other = Clock()
    other.clock.sec = 5_000_000
    decoy.publish(other)
    header = Header(frame_id=str(k))
    header.stamp = msg.clock
    stamped.publish(header)
    k += 1

node.create_timer(1.0 / rate, tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
'''


def _record_for(folder: Path, publisher_args: list[str], recorder_args: list[str],
                seconds: float, stop_signal: int = signal.SIGINT) -> tuple[int, int, int]:
    """Run a publisher script and a recorder; send the recorder ``stop_signal`` after
    ``seconds`` [s] of recording; return the wall times [ns] of that signal and of the
    recorder's exit, and its exit code."""
    env = ros_environment()
    publisher = subprocess.Popen([sys.executable, '-c'] + publisher_args, env=env,
                                 stdout=(folder / 'publisher.txt').open('w'),
                                 stderr=subprocess.DEVNULL, start_new_session=True)
    ready = folder / 'ready'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.ros.bag.recorder', str(folder / 'bag'), '--ready-file',
         str(ready)] + recorder_args, env=env, stderr=(folder / 'recorder.log').open('w'),
        start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while not ready.exists():
            assert time.monotonic() < deadline, 'the recorder did not start'
            assert recorder.poll() is None, (folder / 'recorder.log').read_text()
            time.sleep(0.02)
        time.sleep(seconds)
        stopped = time.time_ns()
        os.kill(recorder.pid, stop_signal)
        code = recorder.wait(timeout=20)
        ended = time.time_ns()
    finally:
        stop_process(recorder)
        stop_process(publisher)
    return stopped, ended, code


@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp('sim')
    namespace = f'sim{os.getpid()}'
    start = time.time_ns()
    _, ended, code = _record_for(
        folder, [SIM_PUBLISHER, str(SIM_RATE), str(SIM_T0), namespace],
        ['--use-sim-time', '--clock-topic', f'/{namespace}/clock', '--topics',
         f'/{namespace}/stamped'], 3.0, signal.SIGTERM)
    assert code == 0, (folder / 'recorder.log').read_text()
    return folder / 'bag', namespace, start, ended


def test_sim_time_log_time_is_the_graphs_clock(sim_bag):
    """``--use-sim-time``: a message is logged at the sim time of the last clock message
    received (the publisher sends clock k, then the message stamped k; 20 ms apart; at 0 before
    the first, as rosbag2), the configured clock topic is recorded too, and publish time stays
    the sender's wall clock."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    folder, namespace, wall_start, wall_end = sim_bag
    rows = {'clock': [], 'stamped': []}
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            name = channel.topic.rsplit('/', 1)[-1]
            stamp = msg.clock if name == 'clock' else msg.stamp
            rows[name].append((stamp.sec * 10**9 + stamp.nanosec, message.log_time,
                               message.publish_time))
    assert set(topic_summary(folder)) == {f'/{namespace}/clock',
                                                    f'/{namespace}/stamped'}
    clock = np.array(rows['clock'], dtype=np.int64)
    stamped = np.array(rows['stamped'], dtype=np.int64)
    assert len(clock) >= 50 and len(stamped) >= 50
    np.testing.assert_array_equal(clock[:, 1], clock[:, 0])  # a clock message logs its own time
    period = int(1e9 / SIM_RATE)
    before_clock = stamped[:, 1] == 0  # matched before the clock subscription had a message
    assert before_clock.sum() <= 5 and not before_clock[before_clock.argmin():].any()
    stamped = stamped[~before_clock]
    lag = stamped[:, 0] - stamped[:, 1]
    assert np.all(np.abs(lag) <= period), lag  # never a tick away from the clock it followed
    assert np.mean(lag == 0) >= 0.95
    assert stamped[:, 1].max() < SIM_T0 + 100 * 10**9  # sim time, not the wall clock (~1.8e18)
    assert np.all((wall_start <= stamped[:, 2]) & (stamped[:, 2] <= wall_end))
    info = _info(folder)  # SIGTERM: a clean stop too
    assert _summary_statistics(folder).message_count == info['message_count']
    assert info['starting_time']['nanoseconds_since_epoch'] == (
        0 if before_clock.any() else min(clock[:, 1].min(), stamped[:, 1].min()))


# --- a recorder killed mid-run -------------------------------------------------------------------

CRASH_RATE = 100.0  # [Hz] ticks, each a message on each of CRASH_TOPICS topics
CRASH_TOPICS = 6
CRASH_PUBLISHER = r'''
import sys, time
import rclpy
from sensor_msgs.msg import JointState

rate, topics = float(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node('crash_graph', namespace=sys.argv[3])
pubs = [node.create_publisher(JointState, f'topic_{i}', 10) for i in range(topics)]
k = 0

def tick():
    global k
    now = time.time_ns()
    msg = JointState(name=['winch_1'], position=[float(k)])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10**9)
    for pub in pubs:
        pub.publish(msg)
    print(k, now)  # tick k went out at wall time `now`
    k += 1

node.create_timer(1.0 / rate, tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
sys.stdout.flush()
'''


@pytest.fixture(scope='module')
def killed_bag(tmp_path_factory):
    """SIGKILL of the recorder at a random instant 3-5 s into the recording."""
    folder = tmp_path_factory.mktemp('killed')
    namespace = f'crash{os.getpid()}'
    after = random.Random(os.getpid()).uniform(3.0, 5.0)
    killed, _, code = _record_for(
        folder, [CRASH_PUBLISHER, str(CRASH_RATE), str(CRASH_TOPICS), namespace], [], after,
        signal.SIGKILL)
    assert code == -signal.SIGKILL
    sent = dict(tuple(map(int, line.split()))
                for line in (folder / 'publisher.txt').read_text().splitlines() if line.strip())
    return folder / 'bag', namespace, killed, sent


def test_killed_recorder_leaves_a_bag_both_readers_decode(killed_bag):
    """The mcap library's reader and rosbags decode every message of the killed recorder's bag
    (0 errors), and metadata.yaml matches it: version 9, the count of every topic."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    folder, namespace, _, _ = killed_bag
    ours = [f'/{namespace}/topic_{i}' for i in range(CRASH_TOPICS)]
    by_mcap: dict[str, list[int]] = {}
    total = 0
    with bag_file(folder).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _, channel, _, msg in reader.iter_decoded_messages():
            total += 1
            if channel.topic in ours:
                by_mcap.setdefault(channel.topic, []).append(int(msg.position[0]))
    by_rosbags: dict[str, list[int]] = {}
    with AnyReader([folder]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic in ours:
                by_rosbags.setdefault(connection.topic, []).append(int(msg.position[0]))
    info = _info(folder)
    assert info['version'] == 9 and info['message_count'] == total
    counts = {name: t['message_count'] for name, t in _topics(info).items()}
    assert {t: counts[t] for t in ours} == {t: len(ticks) for t, ticks in by_mcap.items()}
    assert {t: sorted(v) for t, v in by_rosbags.items()} == {t: sorted(v)
                                                            for t, v in by_mcap.items()}


def test_killed_recorder_loses_at_most_the_last_flush(killed_bag):
    """Every tick sent more than 1.5 s before the kill is in the bag, on every topic, without a
    gap (flushes are 0.5 s apart; 1 s is left for what the executor had not taken yet)."""
    folder, namespace, killed, sent = killed_bag
    ticks: dict[str, set[int]] = {}
    for topic, _, msg in read_messages(folder):
        if topic.startswith(f'/{namespace}/topic_'):
            ticks.setdefault(topic, set()).add(int(msg.position[0]))
    assert len(ticks) == CRASH_TOPICS
    first = max(min(t) for t in ticks.values())  # every topic subscribed from here on
    due = [k for k, at in sent.items() if k >= first and at < killed - 1.5e9]
    assert len(due) >= CRASH_RATE * 0.5  # the kill came 3-5 s in
    for topic, got in ticks.items():
        assert sorted(got) == list(range(min(got), max(got) + 1)), f'{topic}: a gap'
        assert max(got) >= max(due), (topic, max(got), max(due))
    newest = min(max(t) for t in ticks.values())
    print(f'killed {(killed - sent[newest]) * 1e-9:.3f} s after the newest tick in the bag')


def test_a_write_cut_short_keeps_the_flushes_before(tmp_path):
    """If the recorder dies inside a flush's write, the file is the previous complete file with
    a prefix of the new bytes over it: reading stops at the torn record and yields every message
    of the flushes before (any cut point)."""
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types['std_msgs/msg/String']
    writer = BagWriter(tmp_path / 'bag')
    writer.add_topic('/chatter', 'std_msgs/msg/String', [], '')
    path = bag_file(tmp_path / 'bag')
    snapshots = []
    for flush in range(3):
        for k in range(200 * flush, 200 * flush + 200):
            data = bytes(store.serialize_cdr(String(data=f'message {k}'), 'std_msgs/msg/String'))
            writer.write('/chatter', data, 10**9 + k, 10**9 + k)
        writer.flush()
        snapshots.append(path.read_bytes())
    writer.close()
    before, after = snapshots[1], snapshots[2]
    new_from = next(i for i, (a, b) in enumerate(zip(before, after)) if a != b)
    rng = random.Random(0)
    for cut in [new_from + 1, new_from + 9, len(before) - 1, len(before) + 10,
                len(after) - 1] + [rng.randrange(new_from, len(after)) for _ in range(20)]:
        path.write_bytes(after[:cut] + before[cut:])
        got = [msg.data for _, _, msg in read_messages(tmp_path / 'bag')]
        assert got[:400] == [f'message {k}' for k in range(400)], cut
        assert len(got) in (400, 600), (cut, len(got))
        assert sum(n for _, n in topic_summary(path).values()) == len(got)


# --- ccpr_demo with a dead recorder --------------------------------------------------------------

def _processes_with(text: str) -> list[int]:
    """Pids of processes whose command line contains ``text``."""
    found = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode():
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


def _newest_log_time(folder: Path, topic: str) -> int | None:
    """Log time of the newest message on ``topic`` in a bag being recorded (None if none yet;
    retried while a flush rewrites the summary under the read)."""
    import io

    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    for _ in range(10):
        try:
            data = io.BytesIO(bag_file(folder).read_bytes())
            for _, _, message in make_reader(data).iter_messages(topics=[topic], reverse=True):
                return message.log_time
            return None
        except (FileNotFoundError, McapError, EOFError, struct.error, ValueError, KeyError):
            time.sleep(0.05)
    return None


@pytest.mark.slow
def test_demo_reports_a_dead_recorder_and_keeps_its_recording(tmp_path):
    """SIGKILL of ccpr_demo's recorder during the move: the demo says so (how it died, the
    log), stops the graph, writes the time series and figures from the partial recording, exits
    1, no traceback."""
    out = tmp_path / 'demo'
    namespace = f'deadrec{os.getpid()}'
    demo = subprocess.Popen(
        [sys.executable, '-m', 'ccpr_ros.tools.demo', '--out', str(out), '--namespace',
         namespace, '--settle', '0.5'], env=ros_environment(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        lines = []
        for line in demo.stdout:
            lines.append(line)
            if '[3/5]' in line:  # the move starts
                break
        assert lines and '[3/5]' in lines[-1], ''.join(lines) + demo.stderr.read()
        # Kill once the bag on disk holds joint_states of 0.5 s of graph time after the goal (log
        # time is sim time), whatever the pace of a loaded machine; the run is 3.2 s long.
        deadline = time.monotonic() + 90.0
        while True:
            assert time.monotonic() < deadline and demo.poll() is None, 'no move recorded'
            goal = _newest_log_time(out / 'recording', f'/{namespace}/carrier_goal')
            states = _newest_log_time(out / 'recording', f'/{namespace}/joint_states')
            if goal is not None and states is not None and states >= goal + 0.5e9:
                break
            time.sleep(0.1)
        recorders = _processes_with(f'ccpr_ros.ros.bag.recorder {out / "recording"}')
        assert len(recorders) == 1, recorders
        os.kill(recorders[0], signal.SIGKILL)
        stdout, stderr = demo.communicate(timeout=240)  # as the full demo test allows
    finally:
        stop_process(demo)
    stdout = ''.join(lines) + stdout
    assert demo.returncode == 1, stdout[-3000:] + stderr[-3000:]
    assert 'Traceback' not in stdout + stderr
    log = out / 'logs' / 'recorder.log'
    # During the run, or, when a loaded machine left the recorder more than the rest of the run
    # behind, while it wrote its backlog at the stop.
    assert re.search(r'the recorder died (during the run|when it was stopped) \(killed by '
                     rf'SIGKILL; log {re.escape(str(log))}\)', stderr), stderr
    assert (out / 'timeseries.csv').is_file(), stderr
    ts = report.read_csv(out / 'timeseries.csv')
    assert len(ts['t']) >= 100  # 0.5 s of the move or more was on disk at the kill
    assert (f'the time series and figures in {out}/ are from the partial recording (up to '
            f't = {ts["t"][-1]:.2f} s)') in stderr, stderr
    assert (out / 'summary.txt').read_text().startswith('PARTIAL RECORDING: the recorder died')
    for name in ('fig6_tracking.png', 'fig7_deviation.png', 'fig8_forces_controls.png'):
        assert (out / name).is_file(), name
    assert _processes_with(namespace) == []  # the graph was stopped
