# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The checking WebSocket proxy in front of the live view's Foxglove server.

foxglove-sdk 0.30.3 gives a server no hook on the WebSocket handshake (no ``Origin`` header, no
connect callback, no way to refuse or drop a client) and no bound on what one client may
advertise or subscribe. So ``ccpr_foxglove`` starts the SDK's server on a loopback port of its
own, *read-only* (without the ``clientPublish`` capability), and this gate listens on the port
the operator names. For each connection it:

* refuses the handshake (HTTP 403) unless the ``Origin`` header is absent (a desktop app's main
  process, a script) or on the allow-list, and (HTTP 503) when ``max_clients`` are connected.
  A browser sets ``Origin`` itself and a page cannot forge it, so a web page open on the
  operator's computer cannot open the live view;
* reads every client frame (size bounded, fragments joined) and passes on only ``subscribe``
  (at most ``max_subscriptions`` per client) and ``unsubscribe``; every other operation stops
  here. With ``allow_goals`` it answers ``advertise`` itself (the allowed topics only, at most
  ``max_channels`` per client) and hands the data of those channels to ``on_goal``, at most
  ``goals_per_second`` per client; it then adds ``clientPublish`` to the server's
  ``serverInfo`` so the app offers publishing;
* answers a refusal with a status message to that client only (at most ``STATUSES_PER_CLIENT``),
  and drops the client on a protocol error or a frame above ``MAX_MESSAGE``.

Server frames go to the client whole and unread but for the first (``serverInfo``).
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import threading
import time
from typing import Any, Callable, Iterable

HANDSHAKE_LIMIT = 16 * 1024  # [bytes] of an HTTP upgrade request
HANDSHAKE_TIMEOUT = 5.0  # [s] for a client to send its upgrade request
MAX_MESSAGE = 1 << 20  # [bytes] of one client message (a goal is ~60 bytes)
STATUSES_PER_CLIENT = 20  # refusals reported to one client; the rest are dropped silently
#: origins a local desktop app sends (Electron pages load from file://); no header is allowed too
DEFAULT_ORIGINS = ('file://',)
_OPCODE_TEXT, _OPCODE_BINARY, _OPCODE_CLOSE = 0x1, 0x2, 0x8
_CLIENT_MESSAGE_DATA = 0x01  # binary client op: channel id (u32) + payload
_STATUS_WARNING = 1


def normal_origin(origin: str) -> str:
    """An Origin as compared: lower case, without a trailing slash."""
    return origin.strip().rstrip('/').lower()


class ProtocolError(Exception):
    """A client broke the WebSocket protocol or a bound: the connection ends."""


def _unmask(payload: bytes, mask: bytes) -> bytes:
    if not payload:
        return payload
    n = len(payload)
    key = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(payload, 'little') ^ int.from_bytes(key, 'little')).to_bytes(
        n, 'little')


def _frame(opcode: int, payload: bytes, masked: bool) -> bytes:
    """One final frame; masked with the all-zero key (a client's frames must be masked)."""
    n = len(payload)
    head = bytes([0x80 | opcode])
    bit = 0x80 if masked else 0
    if n < 126:
        head += bytes([bit | n])
    elif n < 1 << 16:
        head += bytes([bit | 126]) + struct.pack('>H', n)
    else:
        head += bytes([bit | 127]) + struct.pack('>Q', n)
    return head + (b'\0\0\0\0' if masked else b'') + payload


async def _read_frame(reader: asyncio.StreamReader, masked: bool,
                      limit: int | None) -> tuple[bool, int, bytes, bytes]:
    """``(fin, opcode, payload unmasked, the frame's raw bytes)``."""
    head = await reader.readexactly(2)
    fin, rsv, opcode = head[0] & 0x80, head[0] & 0x70, head[0] & 0x0F
    n = head[1] & 0x7F
    if rsv:
        raise ProtocolError('extension bits set (no extension was negotiated)')
    if bool(head[1] & 0x80) != masked:
        raise ProtocolError('client frames must be masked' if masked else 'masked server frame')
    if n == 126:
        extra = await reader.readexactly(2)
        n = struct.unpack('>H', extra)[0]
    elif n == 127:
        extra = await reader.readexactly(8)
        n = struct.unpack('>Q', extra)[0]
    else:
        extra = b''
    if limit is not None and n > limit:
        raise ProtocolError(f'a frame of {n} bytes (at most {limit})')
    mask = await reader.readexactly(4) if masked else b''
    payload = await reader.readexactly(n)
    raw = head + extra + mask + payload
    return bool(fin), opcode, _unmask(payload, mask) if masked else payload, raw


class _Client:
    """One connection's state."""

    def __init__(self, number: int, writer: asyncio.StreamWriter) -> None:
        self.number = number
        self.writer = writer
        self.channels: dict[int, str] = {}  # accepted client channel id -> topic
        self.subscriptions: set[int] = set()
        self.statuses = 0
        self.goal_times: list[float] = []


class Gate:
    """The proxy (module docstring), serving on its own thread until :meth:`stop`.

    :param upstream_port: the SDK server's loopback port.
    :param client_topics: ``{fully qualified topic: schema name}`` a client may advertise with
        ``allow_goals`` (cdr only).
    :param on_goal: ``(topic, cdr bytes)`` for every message on an accepted channel (on the
        gate's thread).
    :param log: ``(level, text)`` with level ``'info'``, ``'warning'`` or ``'error'``.
    :raises OSError: if ``host:port`` cannot be bound.
    """

    def __init__(self, host: str, port: int, upstream_port: int, *,
                 allow_goals: bool = False, origins: Iterable[str] = DEFAULT_ORIGINS,
                 client_topics: dict[str, str] | None = None,
                 on_goal: Callable[[str, bytes], None] | None = None,
                 log: Callable[[str, str], None] | None = None, max_clients: int = 4,
                 max_channels: int = 8, max_subscriptions: int = 256,
                 goals_per_second: float = 20.0) -> None:
        self.upstream_port = upstream_port
        self.allow_goals = allow_goals
        self.origins = {normal_origin(o) for o in origins}
        self.client_topics = dict(client_topics or {})
        self.on_goal = on_goal or (lambda topic, data: None)
        self.log = log or (lambda level, text: None)
        self.max_clients, self.max_channels = max_clients, max_channels
        self.max_subscriptions, self.goals_per_second = max_subscriptions, goals_per_second
        self.clients = 0
        self.refused: dict[str, int] = {}  # reason -> count, for tests and diagnostics
        self._numbers = 0
        self._socket = socket.create_server((host, port), reuse_port=False)
        self.port = self._socket.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name='live_view_gate', daemon=True)
        self._thread.start()
        self._ready.wait(10.0)

    # -- the thread ------------------------------------------------------------------------------

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def serve() -> None:
            self._server = await asyncio.start_server(self._connection, sock=self._socket,
                                                      limit=HANDSHAKE_LIMIT)
            self._ready.set()
        self._loop.run_until_complete(serve())
        self._loop.run_forever()

    def stop(self) -> None:
        """Close the listening socket and every connection; join the thread."""
        if not self._thread.is_alive():
            return

        async def close() -> None:
            self._server.close()
            for task in asyncio.all_tasks():
                if task is not asyncio.current_task():
                    task.cancel()
        asyncio.run_coroutine_threadsafe(close(), self._loop).result(5.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)

    def _note(self, reason: str, level: str, text: str) -> None:
        """Count a refusal; log the first few of each kind, then every thousandth."""
        count = self.refused[reason] = self.refused.get(reason, 0) + 1
        if count <= 5:
            self.log(level, text)
        elif count % 1000 == 0:
            self.log(level, f'{text} ({count} refusals of this kind so far)')

    # -- one connection --------------------------------------------------------------------------

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        try:
            await self._handle(reader, writer)
        except (ProtocolError, asyncio.IncompleteReadError, asyncio.LimitOverrunError,
                asyncio.TimeoutError, ConnectionError, ValueError, OSError):
            pass
        except asyncio.CancelledError:
            pass  # the gate stops: the connection ends here (asyncio logs a cancelled handler)
        except Exception as exc:  # noqa: BLE001 (no client may end the gate)
            self._note('error', 'error', f'live view gate: {type(exc).__name__}: {exc}')
        finally:
            writer.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        head = await asyncio.wait_for(reader.readuntil(b'\r\n\r\n'), HANDSHAKE_TIMEOUT)
        lines = head.decode('latin-1').split('\r\n')
        headers = {}
        for line in lines[1:]:
            name, sep, value = line.partition(':')
            if sep:
                headers[name.strip().lower()] = value.strip()
        origin = headers.get('origin')
        if origin is not None and normal_origin(origin) not in self.origins:
            self._note('origin', 'warning',
                       f'refused a WebSocket client with Origin {origin!r} (allowed: none, '
                       f'{sorted(self.origins)}; add one with --allow-origin)')
            await self._refuse(writer, 403, 'Forbidden', f'Origin {origin!r} is not allowed')
            return
        if self.clients >= self.max_clients:
            self._note('clients', 'warning', f'refused a WebSocket client: {self.max_clients} '
                       'connected already (--max-clients)')
            await self._refuse(writer, 503, 'Service Unavailable',
                               f'{self.max_clients} clients connected already')
            return
        # no extension (permessage-deflate would hide the frames from this gate)
        forwarded = '\r\n'.join(
            [lines[0]] + [line for line in lines[1:-2]
                          if not line.lower().startswith('sec-websocket-extensions')]) + \
            '\r\n\r\n'
        self.clients += 1
        self._numbers += 1
        client = _Client(self._numbers, writer)
        try:
            up_reader, up_writer = await asyncio.wait_for(
                asyncio.open_connection('127.0.0.1', self.upstream_port), HANDSHAKE_TIMEOUT)
            try:
                up_writer.write(forwarded.encode('latin-1'))
                response = await asyncio.wait_for(up_reader.readuntil(b'\r\n\r\n'),
                                                  HANDSHAKE_TIMEOUT)
                writer.write(response)
                await writer.drain()
                if b' 101 ' not in response.split(b'\r\n', 1)[0] + b' ':
                    return
                await self._relay(client, reader, up_reader, up_writer)
            finally:
                up_writer.close()
        finally:
            self.clients -= 1

    async def _refuse(self, writer: asyncio.StreamWriter, code: int, reason: str,
                      text: str) -> None:
        body = (text + '\n').encode()
        writer.write(f'HTTP/1.1 {code} {reason}\r\nContent-Type: text/plain\r\n'
                     f'Content-Length: {len(body)}\r\nConnection: close\r\n\r\n'.encode() + body)
        await writer.drain()

    async def _relay(self, client: _Client, reader: asyncio.StreamReader,
                     up_reader: asyncio.StreamReader, up_writer: asyncio.StreamWriter) -> None:
        tasks = [asyncio.ensure_future(self._downstream(client, up_reader)),
                 asyncio.ensure_future(self._upstream(client, reader, up_writer))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                try:
                    await task
                except (asyncio.CancelledError, Exception):  # noqa: BLE001 (ended either way)
                    pass

    async def _downstream(self, client: _Client, up_reader: asyncio.StreamReader) -> None:
        """Server frames to the client, whole (so status frames can go in between)."""
        first = True
        while True:
            fin, opcode, payload, raw = await _read_frame(up_reader, masked=False, limit=None)
            if first and opcode == _OPCODE_TEXT and fin:
                first = False
                raw = _frame(_OPCODE_TEXT, self._server_info(payload), masked=False)
            client.writer.write(raw)
            await client.writer.drain()
            if opcode == _OPCODE_CLOSE:
                return

    def _server_info(self, payload: bytes) -> bytes:
        try:
            info = json.loads(payload)
        except ValueError:
            return payload
        if not isinstance(info, dict) or info.get('op') != 'serverInfo':
            return payload
        capabilities = [c for c in info.get('capabilities', []) if c != 'clientPublish']
        if self.allow_goals:
            capabilities.append('clientPublish')
        info['capabilities'] = capabilities
        return json.dumps(info).encode()

    async def _upstream(self, client: _Client, reader: asyncio.StreamReader,
                        up_writer: asyncio.StreamWriter) -> None:
        """Client frames, checked, to the server."""
        parts: list[bytes] = []
        kind = 0
        while True:
            fin, opcode, payload, _ = await _read_frame(reader, masked=True, limit=MAX_MESSAGE)
            if opcode >= 0x8:  # control frames: close, ping, pong pass as they are
                up_writer.write(_frame(opcode, payload, masked=True))
                await up_writer.drain()
                if opcode == _OPCODE_CLOSE:
                    return
                continue
            if opcode != 0:
                if parts:
                    raise ProtocolError('a new message inside a fragmented one')
                kind = opcode
            elif not parts:
                raise ProtocolError('a continuation frame without a message')
            parts.append(payload)
            if sum(len(p) for p in parts) > MAX_MESSAGE:
                raise ProtocolError(f'a message above {MAX_MESSAGE} bytes')
            if not fin:
                continue
            message, parts = b''.join(parts), []
            if kind == _OPCODE_TEXT:
                forward = self._text(client, message)
            elif kind == _OPCODE_BINARY:
                forward = self._binary(client, message)
            else:
                raise ProtocolError(f'unknown opcode {kind}')
            if forward is not None:
                up_writer.write(_frame(_OPCODE_TEXT, forward, masked=True))
                await up_writer.drain()

    def _status(self, client: _Client, text: str) -> None:
        client.statuses += 1
        if client.statuses <= STATUSES_PER_CLIENT:
            client.writer.write(_frame(_OPCODE_TEXT, json.dumps(
                {'op': 'status', 'level': _STATUS_WARNING, 'message': text}).encode(),
                masked=False))

    def _refuse_op(self, client: _Client, reason: str, text: str) -> None:
        self._note(reason, 'warning', text)
        self._status(client, text)

    def _text(self, client: _Client, message: bytes) -> bytes | None:
        """The client's JSON operation: what goes on to the server, or None."""
        try:
            request = json.loads(message)
        except ValueError:
            request = None
        op = request.get('op') if isinstance(request, dict) else None
        if op == 'subscribe':
            wanted = [s for s in request.get('subscriptions', [])
                      if isinstance(s, dict) and isinstance(s.get('id'), int)]
            room = self.max_subscriptions - len(client.subscriptions)
            if len(wanted) > room:
                self._refuse_op(client, 'subscriptions', f'refused {len(wanted) - max(room, 0)}'
                                f' subscriptions: at most {self.max_subscriptions} per client')
                wanted = wanted[:max(room, 0)]
            if not wanted:
                return None
            client.subscriptions.update(s['id'] for s in wanted)
            return json.dumps({'op': 'subscribe', 'subscriptions': wanted}).encode()
        if op == 'unsubscribe':
            ids = [i for i in request.get('subscriptionIds', []) if isinstance(i, int)]
            client.subscriptions.difference_update(ids)
            return json.dumps({'op': 'unsubscribe', 'subscriptionIds': ids}).encode()
        if op == 'advertise':
            channels = request.get('channels', [])
            for channel in channels if isinstance(channels, list) else []:
                self._advertise(client, channel)
            return None
        if op == 'unadvertise':
            for channel_id in request.get('channelIds', []):
                client.channels.pop(channel_id, None) if isinstance(channel_id, int) else None
            return None
        self._refuse_op(client, 'operation', f'refused client operation {str(op)[:40]!r}: the '
                        'live view takes subscribe, unsubscribe' +
                        (', advertise, unadvertise' if self.allow_goals else ''))
        return None

    def _advertise(self, client: _Client, channel: Any) -> None:
        if not isinstance(channel, dict) or not isinstance(channel.get('id'), int):
            self._refuse_op(client, 'channel', 'refused a client channel without an id')
            return
        topic = str(channel.get('topic'))[:200]
        if not self.allow_goals:
            self._refuse_op(client, 'read_only', f'refused client channel {topic}: the live view '
                            'is read-only (start ccpr_foxglove with --allow-goals)')
            return
        schema = self.client_topics.get(topic)
        if schema is None:
            problem = f'only {sorted(self.client_topics)} may be published'
        elif channel.get('encoding') != 'cdr' or channel.get('schemaName') != schema:
            problem = (f"needs {schema} in cdr, got {str(channel.get('schemaName'))[:100]} in "
                       f"{str(channel.get('encoding'))[:20]}")
        elif (channel['id'] not in client.channels
              and len(client.channels) >= self.max_channels):
            problem = f'at most {self.max_channels} channels per client'
        else:
            client.channels[channel['id']] = topic
            return
        self._refuse_op(client, 'channel', f'refused client channel {topic}: {problem}')

    def _binary(self, client: _Client, message: bytes) -> None:
        if len(message) < 5 or message[0] != _CLIENT_MESSAGE_DATA:
            self._refuse_op(client, 'binary', 'refused a binary client message that is not '
                            'message data')
            return None
        topic = client.channels.get(struct.unpack_from('<I', message, 1)[0])
        if topic is None:
            self._refuse_op(client, 'data', 'dropped client data on a channel not advertised '
                            'and accepted')
            return None
        now = time.monotonic()
        client.goal_times = [t for t in client.goal_times if now - t < 1.0]
        if len(client.goal_times) >= self.goals_per_second:
            self._refuse_op(client, 'rate', f'dropped client data on {topic}: more than '
                            f'{self.goals_per_second:g} messages a second')
            return None
        client.goal_times.append(now)
        self.on_goal(topic, message[5:])
        return None
