# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""LifecycleWatch: a managed node that leaves active is named with its state, one that stays
active is not."""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import LifecycleNode  # noqa: E402

from ccpr_ros.ros.lifecycle import LifecycleWatch  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def managed():
    """An active lifecycle node ``/lifecycle_test/driver`` spun in a thread."""
    context = Context()
    rclpy.init(context=context)
    node = LifecycleNode('driver', namespace='lifecycle_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    node.trigger_configure()
    node.trigger_activate()
    yield node
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    thread.join(5.0)


def _poll(watch: LifecycleWatch, seconds: float) -> str | None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        problem = watch.poll(0.05)
        if problem:
            return problem
    return None


@pytest.mark.parametrize('transition, state', [('shutdown', 'finalized'),
                                               ('deactivate', 'inactive')])
def test_a_node_that_leaves_active_is_named_with_its_state(managed, transition, state):
    watch = LifecycleWatch('driver', 'lifecycle_test')
    try:
        assert _poll(watch, 3.0) is None  # active: its get_state says so, nothing to report
        getattr(managed, f'trigger_{transition}')()
        problem = _poll(watch, 10.0)
        assert problem is not None and problem.startswith(
            f'/lifecycle_test/driver left active, it is {state} ('), problem
        assert problem.endswith('it no longer drives the plant')
    finally:
        watch.close()
