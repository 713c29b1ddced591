# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_foxglove``: the running graph, live in the Foxglove app (Foxglove WebSocket protocol).

::

    ccpr_foxglove [--namespace ccpr] [--host 127.0.0.1] [--port 8765] [--allow-goals]
                  [--allow-origin ORIGIN ...] [--max-clients 4]
    ccpr_foxglove --write-layout config/foxglove_layout.json

In the Foxglove app: *Open connection* -> *Foxglove WebSocket* -> ``ws://127.0.0.1:8765``, then
import ``config/foxglove_layout.json`` (3D view of the ropes, carrier, workspace and planned
path; plots of the tracking error, the four voltages and the four rope tensions; diagnostics; a
goal publisher). What it serves:

* every topic of the graph's namespace and ``/diagnostics``, as ROS 2 messages (``cdr`` bytes
  with their ``ros2msg`` definitions, as foxglove_bridge does). A topic is subscribed on the ROS
  side only while a Foxglove client subscribes to it, and the bytes are passed on undecoded, so
  an idle live view costs the graph nothing;
* ``<ns>/tracking_error`` (JSON: ``x``, ``y``, ``z``, ``norm`` [m]): ``carrier_position`` minus
  the ``carrier_setpoint`` reference of the same or the latest earlier stamp;
* only with ``--allow-goals``: what a client publishes on ``<ns>/carrier_goal`` (passed on as it
  is) and on ``<ns>/clicked_point`` (``geometry_msgs/PointStamped``, cdr). A clicked point becomes
  a goal at the clicked x, y and the carrier's current depth: the 3D panel's *Publish point* and
  RViz's *Publish Point* tool land on the plane z = 0 of the anchors, where no goal is valid. Any
  other topic a client advertises is refused (the live view must not command the motors).
  Without the option the live view is read-only: no client can move the rig.

Who gets in (:mod:`ccpr_ros.tools.live_view_gate`, a checking proxy, as the SDK has no hook on
the handshake): a client whose WebSocket ``Origin`` header is absent (the desktop app's main
process, a script) or ``file://`` (the Foxglove and Lichtblick desktop apps' pages), or one named
with ``--allow-origin`` (e.g. ``https://app.foxglove.dev`` for the web app); a web page from
anywhere else is refused, so a page open on the operator's computer cannot drive the rig. At most
``--max-clients`` (4) at once, 8 channels advertised and 256 subscriptions per client, 20 goals a
second per client. A malformed client or DDS message is dropped and named, never ends the server.

The WebSocket server listens on ``--host`` (loopback by default). DDS stays as configured by the
environment (``ROS_AUTOMATIC_DISCOVERY_RANGE``, ``ROS_DOMAIN_ID``).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
from pathlib import Path
import queue
import sys
import time
from typing import Any, Sequence

import foxglove
import foxglove.layouts as fl
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ccpr_ros.ros import qos, wire
from ccpr_ros.core.rig.errors import CcprError
from ccpr_ros.ros.bag.recorder import subscription_qos
from ccpr_ros.ros.bag.schema import message_class, message_definition
from ccpr_ros.ros.graph import namespace_argument
from ccpr_ros.tools.live_view_gate import DEFAULT_ORIGINS, Gate

#: topics a Foxglove client may publish, relative to the namespace
CLIENT_TOPICS = ('carrier_goal', 'clicked_point')
GOAL_TYPE = 'geometry_msgs/msg/PointStamped'
TRACKING_SCHEMA = {
    'title': 'ccpr_ros tracking error', 'type': 'object',
    'properties': {
        'timestamp': {'type': 'object', 'properties': {
            'sec': {'type': 'integer'}, 'nsec': {'type': 'integer'}}},
        'x': {'type': 'number', 'description': 'carrier_position - reference, x [m]'},
        'y': {'type': 'number', 'description': 'carrier_position - reference, y [m]'},
        'z': {'type': 'number', 'description': 'carrier_position - reference, z [m]'},
        'norm': {'type': 'number', 'description': 'distance to the reference [m]'}}}
_DISCOVERY_PERIOD = 0.5  # [s] between two looks for new topics
_REQUEST_PERIOD = 0.05  # [s] between two looks at the clients' subscribe requests
_SETPOINTS_KEPT = 64  # references kept to pair with positions by stamp (0.13 s at 500 Hz)
MAX_SERVED_TOPICS = 512  # channels offered at most (the graph has ~30 topics)


def layout(namespace: str = 'ccpr') -> fl.Layout:
    """The shipped Foxglove layout for a graph in ``namespace`` (foxglove.layouts types)."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''

    def series(path: str, label: str) -> Any:
        return fl.PlotSeries(value=path, label=label, enabled=True)

    def plot(title: str, paths: list[Any], unit: str) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=paths, show_legend=True, y_axis_label=unit, following_view_width=10.0))

    three_d = fl.ThreeDeePanel(title='Rig', config=fl.ThreeDeeConfig(
        follow_tf='world',
        camera_state=fl.ThreeDeeCameraState(
            distance=5.5, perspective=True, phi=55.0, theta_offset=-35.0,
            target_offset=(1.5, 0.6, -0.6)),
        topics={
            f'{ns}/markers': fl.BaseRendererRosMarkerTopicSettings(visible=True),
            f'{ns}/planned_path': fl.BaseRendererPosesTopicSettings(
                visible=True, type='line', line_width=0.01),
        },
        layers={'grid': fl.BaseRendererGridLayerSettings(
            visible=True, frame_id='world', size=4.0, divisions=8, position=(1.5, 0.6, 0.0))},
        publish=fl.ThreeDeePublishSettings(type='point', point_topic=f'{ns}/clicked_point')))
    error = plot('Tracking error', [
        series(f'{ns}/tracking_error.norm', '|p - p_ref|'),
        series(f'{ns}/tracking_error.x', 'x'), series(f'{ns}/tracking_error.y', 'y'),
        series(f'{ns}/tracking_error.z', 'z')], 'm')
    voltages = plot('Control signals u_i (eq. 20)', [
        series(f'{ns}/motor_commands.effort[{i}]', f'u_{i + 1}') for i in range(4)], 'V')
    tensions = plot('Rope tensions', [
        series(f'{ns}/cable_states.effort[{i}]', f'T_{i + 1}') for i in range(4)], 'N')
    goal = fl.PublishPanel(title='Goal', config=fl.PublishConfig(
        topic_name=f'{ns}/carrier_goal', datatype=GOAL_TYPE, button_text='Send goal',
        advanced_view=True, value=json.dumps(
            {'header': {'frame_id': 'world'}, 'point': {'x': 1.2, 'y': 0.9, 'z': -0.9}},
            indent=2)))
    diagnostics = fl.DiagnosticsSummaryPanel(
        title='Diagnostics',
        config=fl.DiagnosticsSummaryConfig(topic_to_render='/diagnostics', sort_by_level=True))

    def split(direction: str, *items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    return fl.Layout(content=split(
        'row',
        (3.0, split('column', (3.0, three_d), (1.0, split('row', (1.0, goal),
                                                          (2.0, diagnostics))))),
        (2.0, split('column', (1.0, error), (1.0, voltages), (1.0, tensions)))))


def layout_json(namespace: str = 'ccpr') -> str:
    """:func:`layout` as the JSON the app imports (indented, stable key order)."""
    return json.dumps(json.loads(layout(namespace).to_json()), indent=2) + '\n'


class _Stamps:
    """Recent references by stamp, to pair a carrier position with the reference of its tick."""

    def __init__(self) -> None:
        self._items: collections.deque[tuple[int, tuple[float, float, float]]] = \
            collections.deque(maxlen=_SETPOINTS_KEPT)

    def add(self, stamp: int, position: tuple[float, float, float]) -> None:
        self._items.append((stamp, position))

    def at(self, stamp: int) -> tuple[float, float, float] | None:
        """The reference of ``stamp`` or the latest earlier one (None if there is none)."""
        for item_stamp, position in reversed(self._items):
            if item_stamp <= stamp:
                return position
        return None


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def node_name(port: int) -> str:
    """The node name of the server on ``port``."""
    return f'ccpr_foxglove_{port}'


class LiveViewNode(Node):
    """The live-view node and its Foxglove WebSocket server (see the module docstring)."""

    def __init__(self, host: str = '127.0.0.1', port: int = 8765, allow_goals: bool = False,
                 origins: Sequence[str] = DEFAULT_ORIGINS, max_clients: int = 4,
                 **kwargs: Any) -> None:
        # one server per port: two may watch the same graph (different ports, different names)
        super().__init__(node_name(port), **kwargs)
        self.allow_goals = allow_goals
        self.dropped: collections.Counter[str] = collections.Counter()  # malformed, by topic
        ns = self.get_namespace().rstrip('/')
        self._prefix = ns + '/'
        self._channels: dict[str, foxglove.Channel] = {}  # ROS topic -> channel
        self._types: dict[str, str] = {}
        self._refused: set[str] = set()
        self._channel_topics: dict[int, str] = {}  # channel id -> ROS topic
        self._watchers: collections.Counter[str] = collections.Counter()
        self._ros_subs: dict[str, Any] = {}
        self._requests: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        # Written and read on the server's threads and the executor's: plain dict operations,
        # atomic under the GIL.
        self._position: Any = None  # the latest carrier_position read (ros.wire)
        self._references = _Stamps()
        self._tracking_topic = ns + '/tracking_error'
        self._tracking = foxglove.Channel(self._tracking_topic, schema=TRACKING_SCHEMA)
        self._channel_topics[self._tracking.id()] = self._tracking_topic
        self._goal_pubs = ({name: self.create_publisher(PointStamped, name, qos.COMMAND_PUB)
                            for name in CLIENT_TOPICS} if allow_goals else {})
        self.create_subscription(PointStamped, 'carrier_position', self._on_position,
                                 qos.LOOP_SUB, raw=True)
        if allow_goals:
            self.create_subscription(PointStamped, 'clicked_point', self._on_clicked_point,
                                     qos.STATE_SUB, raw=True)
        # The SDK's server is read-only (no clientPublish) and serves the gate only, on a
        # loopback port of its own; the gate checks every client (live_view_gate).
        try:
            self.server = foxglove.start_server(
                name=f'ccpr_ros {ns or "/"}', host='127.0.0.1', port=0, capabilities=[],
                supported_encodings=['cdr'], server_listener=self)
        except RuntimeError as exc:  # the SDK's error for a port in use or a bad address
            raise CcprError(f'cannot start the Foxglove server: {exc}') from None
        try:
            self.gate = Gate(
                host, port, self.server.port, allow_goals=allow_goals, origins=origins,
                client_topics={self._prefix + name: GOAL_TYPE for name in CLIENT_TOPICS},
                on_goal=self._on_client_goal, log=self._log, max_clients=max_clients)
        except OSError as exc:  # a port in use or a bad address
            self.server.stop()
            raise CcprError(f'cannot serve on {host}:{port}: {exc} (choose --port, or 0 for '
                            'any free port)') from None
        self.create_timer(_DISCOVERY_PERIOD, self.discover)
        self.create_timer(_REQUEST_PERIOD, self._serve_requests)
        self.get_logger().info(
            f'Foxglove WebSocket server on ws://{host}:{self.gate.port} for {ns or "/"} '
            f'({"goals allowed" if allow_goals else "read-only"}; origins: none, '
            f'{", ".join(origins)}; Foxglove app: Open connection -> Foxglove WebSocket; '
            'layout: config/foxglove_layout.json)')

    def _log(self, level: str, text: str) -> None:
        getattr(self.get_logger(), level)(text)

    def _malformed(self, topic: str, exc: Exception) -> None:
        """A message that cannot be read is dropped; named on its first time and every 1000th."""
        self.dropped[topic] += 1
        if self.dropped[topic] == 1 or self.dropped[topic] % 1000 == 0:
            self.get_logger().error(f'dropped a malformed {topic} message ({self.dropped[topic]}'
                                    f' so far): {exc}')

    # -- ROS -> Foxglove -------------------------------------------------------------------------

    def served(self, topic: str) -> bool:
        """Whether ``topic`` is offered to clients: the namespace's topics and /diagnostics."""
        return topic.startswith(self._prefix) or topic == '/diagnostics'

    def discover(self) -> None:
        """Advertise every served topic that has a publisher (other than this node)."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._channels or topic in self._refused or not self.served(topic):
                continue
            if len(self._channels) >= MAX_SERVED_TOPICS:
                self.get_logger().warning(f'not serving {topic}: {MAX_SERVED_TOPICS} topics '
                                          'served already')
                self._refused.add(topic)
                continue
            if not [p for p in self.get_publishers_info_by_topic(topic)
                    if p.node_name != self.get_name()]:
                continue
            try:
                schema = foxglove.Schema(name=types[0], encoding='ros2msg',
                                         data=message_definition(types[0]).encode())
            except (FileNotFoundError, ValueError) as exc:
                self.get_logger().warning(f'not serving {topic} ({types[0]}): {exc}')
                self._refused.add(topic)
                continue
            channel = foxglove.Channel(topic, message_encoding='cdr', schema=schema)
            self._channels[topic], self._types[topic] = channel, types[0]
            self._channel_topics[channel.id()] = topic

    def _serve_requests(self) -> None:
        """Subscribe or unsubscribe on the ROS side as clients (un)subscribe. The server calls
        back on its own threads; ROS entities are made here, on the executor's."""
        while True:
            try:
                action, topic = self._requests.get_nowait()
            except queue.Empty:
                return
            if action == 'subscribe':
                self._watchers[topic] += 1
                if topic not in self._ros_subs:
                    try:
                        self._subscribe(topic)
                    except Exception as exc:  # noqa: BLE001 (a topic that cannot be taken)
                        self.get_logger().error(f'cannot subscribe to {topic}: {exc}')
            else:
                self._watchers[topic] -= 1
                if self._watchers[topic] <= 0 and topic in self._ros_subs:
                    self.destroy_subscription(self._ros_subs.pop(topic))

    def _subscribe(self, topic: str) -> None:
        if topic == self._tracking_topic:  # derived: needs the references too
            self._ros_subs[topic] = self.create_subscription(
                MultiDOFJointTrajectory, 'carrier_setpoint', self._on_setpoint, qos.LOOP_SUB,
                raw=True)
            return
        if topic not in self._channels:
            return
        profiles = [p.qos_profile for p in self.get_publishers_info_by_topic(topic)]
        log = self._channels[topic].log

        def forward(data: bytes) -> None:
            log(data, log_time=time.time_ns())
        self._ros_subs[topic] = self.create_subscription(
            message_class(self._types[topic]), topic, forward, subscription_qos(profiles),
            raw=True)

    def _on_setpoint(self, data: bytes) -> None:
        try:
            msg = wire.read_multi_dof_joint_trajectory(data)
            t = msg.points[0].transforms[0].translation
        except (CcprError, IndexError, ValueError) as exc:
            self._malformed('carrier_setpoint', exc)
            return
        self._references.add(_stamp_ns(msg.header), (t.x, t.y, t.z))

    def _on_position(self, data: bytes) -> None:
        try:
            msg = wire.read_point_stamped(data)
        except (CcprError, ValueError) as exc:
            self._malformed('carrier_position', exc)
            return
        self._position = msg  # only a position that could be read
        if self._tracking_topic not in self._ros_subs:
            return
        reference = self._references.at(_stamp_ns(msg.header))
        if reference is None:
            return
        e = (msg.point.x - reference[0], msg.point.y - reference[1], msg.point.z - reference[2])
        self._tracking.log({
            'timestamp': {'sec': msg.header.stamp.sec, 'nsec': msg.header.stamp.nanosec},
            'x': e[0], 'y': e[1], 'z': e[2], 'norm': math.sqrt(e[0]**2 + e[1]**2 + e[2]**2)},
            log_time=time.time_ns())

    # -- clicked points -> goals -----------------------------------------------------------------

    def _on_clicked_point(self, data: bytes) -> None:
        try:
            msg = deserialize_message(data, PointStamped)
        except Exception as exc:  # noqa: BLE001 (whatever is wrong with the bytes: drop them)
            self._malformed('clicked_point', exc)
            return
        if self._position is None:
            self.get_logger().warning('clicked point ignored: no carrier_position yet')
            return
        if not all(map(math.isfinite, (msg.point.x, msg.point.y))):
            self.get_logger().warning('clicked point ignored: not finite')
            return
        msg.point.z = self._position.point.z
        self._goal_pubs['carrier_goal'].publish(msg)
        self.get_logger().info(
            f'clicked point -> carrier_goal [{msg.point.x:.3f}, {msg.point.y:.3f}, '
            f'{msg.point.z:.3f}] (the carrier keeps its depth)')

    # -- Foxglove server listener (called on the server's threads) -------------------------------

    def on_subscribe(self, client, channel) -> None:
        self._requests.put(('subscribe', self._channel_topics.get(channel.id, channel.topic)))

    def on_unsubscribe(self, client, channel) -> None:
        self._requests.put(('unsubscribe', self._channel_topics.get(channel.id, channel.topic)))

    # -- client goals (the gate's thread; only with allow_goals) ---------------------------------

    def _on_client_goal(self, topic: str, data: bytes) -> None:
        name = topic[len(self._prefix):]
        if name not in self._goal_pubs:
            return
        try:  # check the bytes before they reach the graph, then pass them on as they came
            deserialize_message(data, PointStamped)
        except Exception as exc:  # noqa: BLE001 (whatever is wrong with the payload: drop it)
            self._malformed(f'client {name}', exc)
            return
        self._goal_pubs[name].publish(data)

    def destroy_node(self) -> None:
        """Stop the WebSocket servers with the node (the SDK's first: its close frames reach the
        clients through the gate)."""
        self.server.stop()
        self.gate.stop()
        super().destroy_node()


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be at least 1, got {value}')
    return value


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='ccpr_foxglove', description=__doc__.split('\n')[0])
    parser.add_argument('--namespace', default='ccpr', type=namespace_argument,
                        help='namespace of the graph (ccpr)')
    parser.add_argument('--host', default='127.0.0.1',
                        help='address the WebSocket server listens on (127.0.0.1)')
    parser.add_argument('--port', type=int, default=8765, help='WebSocket port (8765; 0: any)')
    parser.add_argument('--allow-goals', action='store_true',
                        help='let clients publish carrier_goal and clicked_point (default: '
                        'read-only; any client let in can then move the rig)')
    parser.add_argument('--allow-origin', action='append', default=[], metavar='ORIGIN',
                        help='also let in WebSocket clients with this Origin header, e.g. '
                        'https://app.foxglove.dev (default: none but no header and file://)')
    parser.add_argument('--max-clients', type=_positive, default=4,
                        help='clients connected at once (4)')
    parser.add_argument('--write-layout', metavar='PATH', type=Path,
                        help='write the Foxglove layout for --namespace to PATH and exit')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_foxglove``."""
    from rclpy.utilities import remove_ros_args

    from ccpr_ros.nodes.common import run

    argv = list(sys.argv if argv is None else argv)
    args = parse_args(remove_ros_args(argv)[1:])
    if args.write_layout is not None:
        args.write_layout.write_text(layout_json(args.namespace))
        print(f'wrote {args.write_layout}')
        return 0
    origins = list(DEFAULT_ORIGINS) + args.allow_origin
    return run(node_name(args.port), lambda: LiveViewNode(
        args.host, args.port, args.allow_goals, origins, args.max_clients,
        namespace=args.namespace), argv, parse_command_line=False)


if __name__ == '__main__':
    sys.exit(main())
