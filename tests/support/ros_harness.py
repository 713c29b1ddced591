# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The ``ros`` fixture of in-process node tests: one rclpy context, bounded spinning.

The private DDS domain of the test process is set by ``tests/conftest.py``.
"""

from __future__ import annotations

import time
from typing import Callable

import pytest

import rclpy
from rclpy.context import Context
from rclpy.node import Node

from ccpr_ros.nodes.common import make_executor


class Harness:
    """One rclpy context, one executor and a probe node that tests publish and listen with."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        # the executor the nodes run with (CCPR_EXECUTOR, default events)
        self.executor = make_executor(context=self.context)
        self.probe = Node('probe', context=self.context)
        self.executor.add_node(self.probe)
        self.nodes: list[Node] = [self.probe]

    def add(self, node: Node) -> Node:
        """Spin ``node`` with the probe."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, condition: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Spin until ``condition()`` holds or ``timeout`` [s] passes; return whether it held."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def spin_for(self, duration: float) -> None:
        """Spin for ``duration`` [s] of wall time."""
        deadline = time.monotonic() + duration
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.005)

    def listen(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe the probe to ``topic``; messages are appended to the list returned."""
        received: list = []
        self.probe.create_subscription(msg_type, topic, received.append, qos)
        return received

    def call(self, srv_type, name: str, request):
        """Call the service ``name`` from the probe, spinning until it answers."""
        client = self.probe.create_client(srv_type, name)
        assert self.spin_until(client.service_is_ready)
        future = client.call_async(request)
        assert self.spin_until(future.done)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    """A :class:`Harness` for one test."""
    harness = Harness()
    yield harness
    harness.close()
