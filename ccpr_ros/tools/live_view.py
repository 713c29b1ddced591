# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_foxglove``: the running graph, live in the Foxglove app (Foxglove WebSocket protocol).

::

    ccpr_foxglove [--namespace ccpr] [--host 127.0.0.1] [--port 8765]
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
* what a client publishes on ``<ns>/carrier_goal`` (passed on as it is) and on
  ``<ns>/clicked_point`` (``geometry_msgs/PointStamped``, cdr). A clicked point becomes a goal at
  the clicked x, y and the carrier's current depth: the 3D panel's *Publish point* and RViz's
  *Publish Point* tool land on the plane z = 0 of the anchors, where no goal is valid. Any other
  topic a client advertises is refused (the live view must not command the motors).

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
from foxglove.websocket import Capability
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ccpr_ros.ros import qos, wire
from ccpr_ros.core.rig.errors import CcprError
from ccpr_ros.ros.bag.recorder import subscription_qos
from ccpr_ros.ros.bag.schema import message_class, message_definition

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

    def __init__(self, host: str = '127.0.0.1', port: int = 8765, **kwargs: Any) -> None:
        # one server per port: two may watch the same graph (different ports, different names)
        super().__init__(node_name(port), **kwargs)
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
        self._client_channels: dict[tuple[int, int], str] = {}  # (client, channel) -> name
        self._position: bytes | None = None  # the latest carrier_position, undecoded
        self._references = _Stamps()
        self._tracking_topic = ns + '/tracking_error'
        self._tracking = foxglove.Channel(self._tracking_topic, schema=TRACKING_SCHEMA)
        self._channel_topics[self._tracking.id()] = self._tracking_topic
        self._goal_pubs = {name: self.create_publisher(PointStamped, name, qos.COMMAND_PUB)
                            for name in CLIENT_TOPICS}
        self.create_subscription(PointStamped, 'carrier_position', self._on_position,
                                 qos.LOOP_SUB, raw=True)
        self.create_subscription(PointStamped, 'clicked_point', self._on_clicked_point,
                                 qos.STATE_SUB)
        try:
            self.server = foxglove.start_server(
                name=f'ccpr_ros {ns or "/"}', host=host, port=port,
                capabilities=[Capability.ClientPublish], supported_encodings=['cdr'],
                server_listener=self)
        except RuntimeError as exc:  # the SDK's error for a port in use or a bad address
            raise CcprError(f'cannot serve on {host}:{port}: {exc} (choose --port, or 0 for '
                            'any free port)') from None
        self.create_timer(_DISCOVERY_PERIOD, self.discover)
        self.create_timer(_REQUEST_PERIOD, self._serve_requests)
        self.get_logger().info(
            f'Foxglove WebSocket server on ws://{host}:{self.server.port} for {ns or "/"} '
            '(Foxglove app: Open connection -> Foxglove WebSocket; layout: '
            'config/foxglove_layout.json)')

    # -- ROS -> Foxglove -------------------------------------------------------------------------

    def served(self, topic: str) -> bool:
        """Whether ``topic`` is offered to clients: the namespace's topics and /diagnostics."""
        return topic.startswith(self._prefix) or topic == '/diagnostics'

    def discover(self) -> None:
        """Advertise every served topic that has a publisher (other than this node)."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._channels or topic in self._refused or not self.served(topic):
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
                    self._subscribe(topic)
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
        msg = wire.read_multi_dof_joint_trajectory(data)
        t = msg.points[0].transforms[0].translation
        self._references.add(_stamp_ns(msg.header), (t.x, t.y, t.z))

    def _on_position(self, data: bytes) -> None:
        self._position = data
        if self._tracking_topic not in self._ros_subs:
            return
        msg = wire.read_point_stamped(data)
        reference = self._references.at(_stamp_ns(msg.header))
        if reference is None:
            return
        e = (msg.point.x - reference[0], msg.point.y - reference[1], msg.point.z - reference[2])
        self._tracking.log({
            'timestamp': {'sec': msg.header.stamp.sec, 'nsec': msg.header.stamp.nanosec},
            'x': e[0], 'y': e[1], 'z': e[2], 'norm': math.sqrt(e[0]**2 + e[1]**2 + e[2]**2)},
            log_time=time.time_ns())

    # -- clicked points -> goals -----------------------------------------------------------------

    def _on_clicked_point(self, msg: PointStamped) -> None:
        if self._position is None:
            self.get_logger().warning('clicked point ignored: no carrier_position yet')
            return
        msg.point.z = wire.read_point_stamped(self._position).point.z
        self._goal_pubs['carrier_goal'].publish(msg)
        self.get_logger().info(
            f'clicked point -> carrier_goal [{msg.point.x:.3f}, {msg.point.y:.3f}, '
            f'{msg.point.z:.3f}] (the carrier keeps its depth)')

    # -- Foxglove server listener (called on the server's threads) -------------------------------

    def on_subscribe(self, client, channel) -> None:
        self._requests.put(('subscribe', self._channel_topics.get(channel.id, channel.topic)))

    def on_unsubscribe(self, client, channel) -> None:
        self._requests.put(('unsubscribe', self._channel_topics.get(channel.id, channel.topic)))

    def on_client_advertise(self, client, channel) -> None:
        name = (channel.topic[len(self._prefix):] if channel.topic.startswith(self._prefix)
                else None)
        if name not in CLIENT_TOPICS:
            problem = f'only {[self._prefix + t for t in CLIENT_TOPICS]} may be published'
        elif channel.encoding != 'cdr' or channel.schema_name != GOAL_TYPE:
            problem = f'needs {GOAL_TYPE} in cdr, got {channel.schema_name} in {channel.encoding}'
        else:
            self._client_channels[(client.id, channel.id)] = name
            return
        text = f'refused client channel {channel.topic}: {problem}'
        self.get_logger().warning(text)
        self.server.publish_status(text, foxglove.StatusLevel.Warning)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self._client_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        name = self._client_channels.get((client.id, client_channel_id))
        if name is None:
            return
        try:  # check the bytes before they reach the graph, then pass them on as they came
            deserialize_message(data, PointStamped)
        except Exception as exc:  # noqa: BLE001 (whatever is wrong with the payload: drop it)
            self.server.publish_status(f'dropped a bad {name} message: {exc}',
                                       foxglove.StatusLevel.Warning)
            return
        self._goal_pubs[name].publish(data)

    def destroy_node(self) -> None:
        """Stop the WebSocket server with the node."""
        self.server.stop()
        super().destroy_node()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='ccpr_foxglove', description=__doc__.split('\n')[0])
    parser.add_argument('--namespace', default='ccpr', help='namespace of the graph (ccpr)')
    parser.add_argument('--host', default='127.0.0.1',
                        help='address the WebSocket server listens on (127.0.0.1)')
    parser.add_argument('--port', type=int, default=8765, help='WebSocket port (8765; 0: any)')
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
    return run(node_name(args.port), lambda: LiveViewNode(args.host, args.port,
                                                     namespace=args.namespace), argv,
               parse_command_line=False)


if __name__ == '__main__':
    sys.exit(main())
