# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Who gets into ``ccpr_foxglove``, attacked with a real WebSocket client (``websockets``,
``foxglove.sdk.v1``) and watched with a DDS probe, no graph needed:

* a page of another origin is refused at the handshake (HTTP 403), a desktop app (no Origin,
  ``file://``) is let in;
* without ``--allow-goals`` nothing a client sends reaches ``carrier_goal`` (the live view has no
  publisher there); with it, only a client of an allowed origin publishes;
* 20,000 advertised channels are refused at 8, the client is told at most 20 times, and a new
  client still connects within seconds; clients beyond ``--max-clients`` are refused (503);
* a malformed ``carrier_position`` on DDS, then a ``clicked_point``, leave the server serving and
  the clicked point becomes a goal at the last good depth.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import struct
import subprocess
import threading
import time

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('foxglove')
websockets = pytest.importorskip('websockets')

from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from ccpr_ros.ros import qos  # noqa: E402
from ccpr_ros.tools.graph_session import executable, ros_environment, stop_process  # noqa: E402

pytestmark = pytest.mark.ros

NAMESPACE = 'sec'
SUBPROTOCOL = 'foxglove.sdk.v1'
MESSAGE_DATA = 0x01
GOAL = f'/{NAMESPACE}/carrier_goal'
CLICKED = f'/{NAMESPACE}/clicked_point'
POINT = 'geometry_msgs/msg/PointStamped'


class LiveView:
    """``ccpr_foxglove`` as a child process; its port is read from its log."""

    def __init__(self, *options: str) -> None:
        # a port of its own: the node's name is made of it, and two run at once here
        with socket.socket() as probe:
            probe.bind(('127.0.0.1', 0))
            port = probe.getsockname()[1]
        self.process = subprocess.Popen(
            [executable('ccpr_foxglove'), '--namespace', NAMESPACE, '--port', str(port),
             *options],
            env=ros_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True, start_new_session=True)
        self.log: list[str] = []
        self._port = threading.Event()
        self.port = 0
        threading.Thread(target=self._read, daemon=True).start()
        assert self._port.wait(60.0), f'no server port logged:\n{"".join(self.log)}'

    def _read(self) -> None:
        for line in self.process.stderr:
            self.log.append(line)
            found = re.search(r'ws://127\.0\.0\.1:(\d+)', line)
            if found and not self.port:
                self.port = int(found.group(1))
                self._port.set()

    def text(self) -> str:
        return ''.join(self.log)


@pytest.fixture(scope='module')
def read_only():
    view = LiveView()
    yield view
    assert stop_process(view.process) in (0, -2), view.text()


@pytest.fixture(scope='module')
def with_goals():
    view = LiveView('--allow-goals', '--max-clients', '3')
    yield view
    stop_process(view.process)


async def _connect(port: int, origin: str | None = None):
    return await websockets.connect(
        f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL], max_size=None, close_timeout=1.0,
        origin=origin, open_timeout=10.0)


async def _server_info(port: int, origin: str | None = None) -> dict:
    ws = await _connect(port, origin)
    try:
        while True:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            if message['op'] == 'serverInfo':
                return message
    finally:
        await ws.close()


def _status_code(port: int, origin: str | None) -> int:
    """The HTTP status of the handshake (101 when let in)."""
    try:
        asyncio.run(_server_info(port, origin))
    except websockets.exceptions.InvalidStatus as exc:
        return exc.response.status_code
    return 101


async def _send_goals(port: int, origin: str | None, payload: bytes,
                      linger: float = 1.0) -> list[str]:
    """Advertise carrier_goal and clicked_point, send ``payload`` on both; the statuses seen."""
    ws = await _connect(port, origin)
    statuses = []
    try:
        await ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': 1, 'topic': GOAL, 'encoding': 'cdr', 'schemaName': POINT},
            {'id': 2, 'topic': CLICKED, 'encoding': 'cdr', 'schemaName': POINT}]}))
        for cid in (1, 2):
            await ws.send(bytes([MESSAGE_DATA]) + struct.pack('<I', cid) + payload)
        statuses += await _statuses(ws, linger)
    finally:
        await ws.close()
    return statuses


async def _statuses(ws, linger: float) -> list[str]:
    found = []
    deadline = time.monotonic() + linger
    while (left := deadline - time.monotonic()) > 0:
        try:
            message = await asyncio.wait_for(ws.recv(), left)
        except asyncio.TimeoutError:
            break
        if isinstance(message, str) and json.loads(message)['op'] == 'status':
            found.append(json.loads(message)['message'])
    return found


def _goal(x: float = 1.2) -> PointStamped:
    msg = PointStamped()
    msg.header.frame_id = 'world'
    msg.point.x, msg.point.y, msg.point.z = x, 0.9, -0.9
    return msg


def test_a_page_of_another_origin_is_refused_and_the_desktop_app_let_in(read_only):
    assert _status_code(read_only.port, 'http://evil.example.com') == 403
    assert _status_code(read_only.port, 'null') == 403  # a sandboxed frame of any page
    assert _status_code(read_only.port, 'https://app.foxglove.dev') == 403  # not by default
    assert _status_code(read_only.port, None) == 101
    assert _status_code(read_only.port, 'file://') == 101
    assert "Origin 'http://evil.example.com'" in read_only.text()


def test_read_only_by_default_nothing_reaches_carrier_goal(ros, read_only):
    received = ros.listen(PointStamped, GOAL, qos.STATE_SUB)
    info = asyncio.run(_server_info(read_only.port))
    assert 'clientPublish' not in info['capabilities']
    statuses = asyncio.run(_send_goals(read_only.port, None, serialize_message(_goal())))
    assert sum('read-only' in s for s in statuses) == 2, statuses
    ros.spin_for(1.0)
    assert received == []
    # the live view has no publisher on carrier_goal at all
    assert all(not p.node_name.startswith('ccpr_foxglove')
               for p in ros.probe.get_publishers_info_by_topic(GOAL))


def test_with_allow_goals_only_an_allowed_origin_publishes(ros, with_goals):
    received = ros.listen(PointStamped, GOAL, qos.STATE_SUB)
    assert ros.spin_until(lambda: ros.probe.count_publishers(GOAL) >= 1, 30.0)
    ros.spin_for(1.0)  # the probe's reader matched by the live view's writer
    assert 'clientPublish' in asyncio.run(_server_info(with_goals.port))['capabilities']
    assert _status_code(with_goals.port, 'http://evil.example.com') == 403
    asyncio.run(_send_goals(with_goals.port, None, serialize_message(_goal(1.25)), linger=0.5))
    assert ros.spin_until(lambda: len(received) >= 1, 10.0)
    ros.spin_for(0.5)
    # carrier_goal passes as sent; the clicked point waits for a carrier_position (none here)
    assert [m.point.x for m in received] == [1.25]


def test_twenty_thousand_channels_are_bounded_and_others_still_connect(with_goals):
    async def flood() -> tuple[list[str], float]:
        ws = await _connect(with_goals.port)
        try:
            for start in range(0, 20_000, 1000):
                await ws.send(json.dumps({'op': 'advertise', 'channels': [
                    {'id': k, 'topic': f'/{NAMESPACE}/t{k}', 'encoding': 'cdr',
                     'schemaName': POINT} for k in range(start, start + 1000)]}))
            t0 = time.monotonic()
            await _server_info(with_goals.port)  # a new client meanwhile
            connected = time.monotonic() - t0
            return await _statuses(ws, 2.0), connected
        finally:
            await ws.close()
    statuses, connected = asyncio.run(flood())
    assert connected < 3.0, connected
    assert 1 <= len(statuses) <= 20, len(statuses)  # the client is told, boundedly
    assert 'Already mutably borrowed' not in with_goals.text()
    assert with_goals.text().count('refused client channel') <= 30  # the log is bounded too
    assert _status_code(with_goals.port, None) == 101


def test_clients_beyond_the_limit_are_refused(with_goals):
    async def crowd() -> list[int]:
        held = [await _connect(with_goals.port) for _ in range(3)]
        try:
            codes = []
            try:
                await _server_info(with_goals.port)
                codes.append(101)
            except websockets.exceptions.InvalidStatus as exc:
                codes.append(exc.response.status_code)
            return codes
        finally:
            for ws in held:
                await ws.close()
    assert asyncio.run(crowd()) == [503]
    time.sleep(0.5)
    assert _status_code(with_goals.port, None) == 101  # a place again once they left


def test_bad_client_frames_end_only_that_client(with_goals):
    async def garbage() -> tuple[list[str], bool]:
        ws = await _connect(with_goals.port)
        await ws.send('not json {')
        await ws.send(json.dumps({'op': 'callService', 'serviceId': 1}))
        await ws.send(bytes([0x02, 1, 2]))  # a service call opcode
        await ws.send(bytes([MESSAGE_DATA]) + struct.pack('<I', 1) + b'\x00' * 3)
        statuses = await _statuses(ws, 1.0)
        dropped = False
        try:
            await ws.send(b'x' * (2 << 20))  # above the 1 MiB bound: the client is dropped
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
        except websockets.exceptions.ConnectionClosed:
            dropped = True
        except asyncio.TimeoutError:
            pass
        await ws.close()
        return statuses, dropped
    statuses, dropped = asyncio.run(garbage())
    assert len(statuses) == 4, statuses  # each refused, by name
    assert dropped
    assert _status_code(with_goals.port, None) == 101
    assert with_goals.process.poll() is None


def test_a_malformed_carrier_position_leaves_the_server_serving(ros, with_goals):
    positions = ros.probe.create_publisher(PointStamped, f'/{NAMESPACE}/carrier_position',
                                           qos.STATE_PUB)
    clicks = ros.probe.create_publisher(PointStamped, CLICKED, qos.COMMAND_PUB)
    received = ros.listen(PointStamped, GOAL, qos.STATE_SUB)
    assert ros.spin_until(lambda: positions.get_subscription_count() >= 1
                          and clicks.get_subscription_count() >= 1, 30.0)
    ros.spin_for(1.0)
    good = _goal()
    good.point.z = -0.7
    positions.publish(good)
    ros.spin_for(0.3)
    positions.publish(b'\x00\x01\x00\x00' + b'\xff' * 7)  # CDR header, then a torn point
    ros.spin_for(0.3)
    click = _goal(1.1)
    click.point.z = 0.0
    clicks.publish(click)
    assert ros.spin_until(lambda: any(m.point.x == 1.1 for m in received), 10.0), \
        with_goals.text()
    goal = next(m for m in received if m.point.x == 1.1)
    assert goal.point.z == -0.7  # the last position that could be read
    assert 'dropped a malformed carrier_position' in with_goals.text()
    assert with_goals.process.poll() is None
    assert _status_code(with_goals.port, None) == 101
