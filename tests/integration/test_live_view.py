# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_foxglove`` against a running graph, through a plain WebSocket client speaking the
Foxglove protocol (``foxglove.sdk.v1``) as the Foxglove app does:

* it subscribes to ``carrier_position``, ``markers`` and ``tracking_error`` and decodes what
  arrives (CDR with the advertised ``ros2msg`` definition; JSON);
* it publishes a clicked point, which the graph takes as a goal at the carrier's depth
  (goal_status accepted, the carrier moves towards it), and a topic it may not publish
  (``motor_commands``) is refused (the live view runs with ``--allow-goals``).

The graph runs in lockstep (sim time), so what it does does not depend on the host's load.
"""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)  # as tests/conftest.py

import asyncio  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip('rclpy')
pytest.importorskip('foxglove')
websockets = pytest.importorskip('websockets')

from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ccpr_ros.tools.graph_session import executable, ros_environment, stop_process  # noqa: E402
from ccpr_ros.tools.live_view import layout_json  # noqa: E402
from tests.support.graph import lockstep_graph  # noqa: E402
from tests.test_live_view_config import layout_topics  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NAMESPACE = 'live'
START = np.array([1.8, 0.3, -0.3])
SUBPROTOCOL = 'foxglove.sdk.v1'
MESSAGE_DATA = 0x01  # binary opcode of a message, server -> client and client -> server
SUBSCRIBED = [f'/{NAMESPACE}/carrier_position', f'/{NAMESPACE}/markers',
              f'/{NAMESPACE}/tracking_error']


class LiveView:
    """``ccpr_foxglove`` as a child process; its port is read from its log."""

    def __init__(self) -> None:
        self.process = subprocess.Popen(
            [executable('ccpr_foxglove'), '--namespace', NAMESPACE, '--port', '0',
             '--allow-goals'],  # the test publishes a clicked point
            env=ros_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True, start_new_session=True)
        self.log: list[str] = []
        self._port = threading.Event()
        self.port = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stderr:
            self.log.append(line)
            found = re.search(r'ws://127\.0\.0\.1:(\d+)', line)
            if found and not self.port:
                self.port = int(found.group(1))
                self._port.set()

    def wait(self, timeout: float = 60.0) -> int:
        assert self._port.wait(timeout), f'no server port logged:\n{"".join(self.log)}'
        return self.port


@pytest.fixture(scope='module')
def live(tmp_path_factory):
    with lockstep_graph(tmp_path_factory.mktemp('live'), NAMESPACE, START, bringup=True,
                        client_name='live_view_test') as (graph, client):
        view = LiveView()
        try:
            view.wait()
            # Wait until the server has found the topics the tests subscribe to. foxglove-sdk
            # 0.30.3 can refuse a subscription that follows an advertisement within a few ms
            # ('Unknown channel ID', 3 connections of 30 beside two CPU hogs); the channels a
            # server already has are advertised when a client connects, before its first
            # request is read, so a client that connects after this never meets that race.
            asyncio.run(_channels(view.port, SUBSCRIBED))
            yield graph, client, view
        finally:
            stop_process(view.process)


async def _connect(port: int):
    # close_timeout: a server still flushing a subscription's backlog answers the close
    # handshake late, and the default (10 s) would wait for it
    return await websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL],
                                    max_size=None, close_timeout=1.0)


async def _advertised(ws, topics, timeout: float = 30.0) -> tuple[dict, dict]:
    """Read until every topic in ``topics`` is advertised; ``(serverInfo, {topic: channel})``."""
    info, channels = {}, {}
    deadline = time.monotonic() + timeout
    while not set(topics) <= set(channels):
        left = deadline - time.monotonic()
        assert left > 0, f'not advertised: {set(topics) - set(channels)}'
        message = await asyncio.wait_for(ws.recv(), left)
        if isinstance(message, str):
            op = json.loads(message)
            if op['op'] == 'serverInfo':
                info = op
            elif op['op'] == 'advertise':
                channels.update({c['topic']: c for c in op['channels']})
    return info, channels


async def _first_messages(port: int, topics: list[str], timeout: float = 30.0):
    """Subscribe to ``topics``; return the channels and the first payload of each."""
    ws = await _connect(port)
    try:
        info, channels = await _advertised(ws, topics)
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': k, 'channelId': channels[t]['id']} for k, t in enumerate(topics)]}))
        payloads: dict[str, bytes] = {}
        counts = {t: 0 for t in topics}
        deadline = time.monotonic() + timeout
        while len(payloads) < len(topics):
            left = deadline - time.monotonic()
            try:
                message = await asyncio.wait_for(ws.recv(), max(left, 0.0))
            except asyncio.TimeoutError:
                raise AssertionError(f'no message on {set(topics) - set(payloads)} within '
                                     f'{timeout} s; messages received: {counts}') from None
            if isinstance(message, bytes) and message[0] == MESSAGE_DATA:
                subscription, _log_time = struct.unpack_from('<IQ', message, 1)
                payloads.setdefault(topics[subscription], message[13:])
                counts[topics[subscription]] += 1
        return info, channels, payloads
    finally:
        await ws.close()


def test_a_client_subscribes_and_decodes_the_graph(live):
    _, _, view = live
    topics = SUBSCRIBED
    info, channels, payloads = asyncio.run(_first_messages(view.port, topics))
    assert 'clientPublish' in info['capabilities'] and 'cdr' in info['supportedEncodings']
    position_channel = channels[topics[0]]
    assert (position_channel['encoding'], position_channel['schemaEncoding'],
            position_channel['schemaName']) == ('cdr', 'ros2msg', 'geometry_msgs/msg/PointStamped')
    assert 'MSG: std_msgs/Header' in position_channel['schema']  # full definition, as bags have
    # The carrier rests at the start point (the elastic ropes sag it by 0.24 mm).
    position = deserialize_message(payloads[topics[0]], PointStamped)
    assert position.header.frame_id == 'world'
    p = np.array([position.point.x, position.point.y, position.point.z])
    assert np.linalg.norm(p - START) < 1e-3, p
    markers = deserialize_message(payloads[topics[1]], MarkerArray)
    namespaces = {m.ns for m in markers.markers}
    assert {'ropes', 'carrier', 'anchors'} <= namespaces, namespaces
    # Every topic the shipped layout reads is one the running graph offers.
    wanted = layout_topics(json.loads(layout_json(NAMESPACE)))['read']
    assert wanted <= set(asyncio.run(_channels(view.port, wanted))), wanted
    ropes = next(m for m in markers.markers if m.ns == 'ropes')
    assert len(ropes.points) == 8  # four ropes, anchor to carrier
    error = json.loads(payloads[topics[2]])
    assert set(error) == {'timestamp', 'x', 'y', 'z', 'norm'}
    assert error['norm'] == pytest.approx(np.linalg.norm([error['x'], error['y'], error['z']]))
    assert error['norm'] < 0.02  # m: at rest, the reference holds where the carrier started


async def _channels(port: int, topics) -> dict:
    ws = await _connect(port)
    try:
        return (await _advertised(ws, topics))[1]
    finally:
        await ws.close()


async def _publish(port: int, channels: list[tuple[int, str, str]], data: dict[int, bytes],
                   linger: float = 1.0) -> list[dict]:
    """Advertise client channels ``(id, topic, schemaName)`` in cdr, send ``data`` by channel
    id, and return the server's status messages seen meanwhile."""
    ws = await _connect(port)
    statuses = []
    try:
        await ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': cid, 'topic': topic, 'encoding': 'cdr', 'schemaName': schema}
            for cid, topic, schema in channels]}))
        await asyncio.sleep(0.5)
        for cid, payload in data.items():
            await ws.send(bytes([MESSAGE_DATA]) + struct.pack('<I', cid) + payload)
        deadline = time.monotonic() + linger
        while (left := deadline - time.monotonic()) > 0:
            try:
                message = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                break
            if isinstance(message, str) and json.loads(message)['op'] == 'status':
                statuses.append(json.loads(message))
    finally:
        await ws.close()
    return statuses


def test_a_clicked_point_becomes_a_goal_the_graph_takes(live):
    graph, client, view = live
    # The live view's publishers must be matched before a volatile goal is sent.
    client.spin_until(lambda: client.node.count_publishers(f'/{NAMESPACE}/carrier_goal') >= 2,
                      30.0, 'ccpr_foxglove carrier_goal publisher', check=graph.failed)
    client.spin_until(lambda: client.position is not None, 30.0, 'carrier_position')
    start = client.position.copy()
    click = PointStamped()
    click.header.frame_id = 'world'
    click.header.stamp = client.node.get_clock().now().to_msg()
    click.point.x, click.point.y, click.point.z = 1.2, 0.9, 0.0  # the 3D panel's ground plane
    client.status.expect(click)
    joint_state = bytes(40)  # what a rogue client would send; never forwarded
    statuses = asyncio.run(_publish(view.port, [
        (7, f'/{NAMESPACE}/clicked_point', 'geometry_msgs/msg/PointStamped'),
        (8, f'/{NAMESPACE}/motor_commands', 'sensor_msgs/msg/JointState')],
        {7: serialize_message(click), 8: joint_state}))
    assert any('refused client channel' in s['message'] and 'motor_commands' in s['message']
               for s in statuses), statuses
    client.spin_until(lambda: client.status.state is not None, 30.0, 'goal status',
                      check=graph.failed)
    assert client.status.accepted, (client.status.state, client.status.message)
    # The goal keeps the carrier's depth: 'moving to [1.2, 0.9, <z of the carrier>]'.
    target = np.array([1.2, 0.9, start[2]])
    numbers = [float(v) for v in re.findall(r'-?\d+\.\d+', client.status.message)]
    np.testing.assert_allclose(numbers[-3:], target, atol=1e-3)
    # The carrier moves towards it: 0.2 m of the 0.85 m closer, its depth within 2 cm.
    client.spin_until(
        lambda: np.linalg.norm(client.position - target) < np.linalg.norm(start - target) - 0.2,
        60.0, 'the carrier moving to the clicked point', check=graph.failed)
    assert abs(client.position[2] - start[2]) < 0.02
    assert client.node.count_publishers(f'/{NAMESPACE}/motor_commands') == 1  # pd_controller


def test_a_port_in_use_is_refused_by_name():
    import foxglove
    taken = foxglove.start_server(port=0)
    port = taken.port
    try:
        result = subprocess.run([executable('ccpr_foxglove'), '--port', str(port)],
                                env=ros_environment(), capture_output=True, text=True,
                                timeout=60)
    finally:
        taken.stop()
    assert result.returncode == 2, result.stderr
    assert f'cannot serve on 127.0.0.1:{port}' in result.stderr
    assert 'Traceback' not in result.stderr
