# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Build ``diagnostic_msgs`` directly (no diagnostic_updater dependency) and publish them.

``DiagnosticStatus.level`` is a ``byte``: the levels here are the message's own ``bytes``
constants (``DiagnosticStatus.OK`` is ``b'\\x00'``), never ints. Status names follow
diagnostic_updater's ``'<node>: <task>'`` convention so that aggregators group them by node.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Header

from ccpr_ros import qos
from ccpr_ros.core.loop_monitor import LoopStats

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
#: ``/diagnostics`` publication period [s] (diagnostic_updater's default).
PERIOD = 1.0
HARDWARE_ID = 'ccpr'


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, np.ndarray):
        return str(np.round(value, 6).tolist())
    return str(value)


def key_values(values: Mapping[str, Any]) -> list[KeyValue]:
    """``KeyValue`` list of a mapping, numbers formatted compactly."""
    return [KeyValue(key=str(key), value=_text(value)) for key, value in values.items()]


def worst(levels: Iterable[bytes]) -> bytes:
    """The most severe of some levels (``OK`` for none)."""
    return max(levels, default=OK, key=lambda level: level[0])


def status(node_name: str, task: str, level: bytes, message: str,
           values: Mapping[str, Any] | None = None) -> DiagnosticStatus:
    """One ``DiagnosticStatus`` named ``'<node>: <task>'``."""
    return DiagnosticStatus(level=level, name=f'{node_name}: {task}', message=message,
                            hardware_id=HARDWARE_ID, values=key_values(values or {}))


def loop_values(stats: LoopStats, nominal_hz: float) -> dict[str, Any]:
    """Key/values of a loop monitor window."""
    return {'rate [Hz]': stats.rate, 'nominal rate [Hz]': nominal_hz,
            'max interval [s]': stats.max_interval, 'late ticks': stats.late,
            'ticks': stats.count}


class DiagnosticsPublisher:
    """Publish ``/diagnostics`` every :data:`PERIOD` from a node's status callback.

    :param node: the node (its name prefixes every status).
    :param collect: returns the node's statuses as ``(task, level, message, values)`` tuples.
    """

    def __init__(self, node: Node,
                 collect: Callable[[], Iterable[tuple[str, bytes, str, Mapping[str, Any]]]],
                 period: float = PERIOD) -> None:
        self._node = node
        self._name = node.get_name()
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS_PUB)
        self._timer = node.create_timer(period, self.publish)

    def publish(self) -> DiagnosticArray:
        """Collect and publish now (also called by the timer); return the message."""
        msg = DiagnosticArray(
            header=Header(stamp=self._node.get_clock().now().to_msg()),
            status=[status(self._name, task, level, message, values)
                    for task, level, message, values in self._collect()])
        self._pub.publish(msg)
        return msg
