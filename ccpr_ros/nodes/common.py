# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What every node's ``main()`` does: init, build the node, spin, shut down cleanly.

A node whose parameters are refused by the core raises :class:`~ccpr_ros.core.errors.CcprError`
from its constructor; :func:`run` then logs one FATAL line naming the key and returns exit code
1, without a traceback.
"""

from __future__ import annotations

import os
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ccpr_ros.core.errors import CcprError

#: ``CCPR_EXECUTOR=events`` spins with rclpy's experimental EventsExecutor.
EXECUTOR_ENV = 'CCPR_EXECUTOR'
#: exit code of a node that refused its parameters.
EXIT_BAD_CONFIG = 2


def make_executor(kind: str | None = None):
    """The executor to spin nodes with: ``'single'`` (default) or ``'events'``."""
    kind = kind or os.environ.get(EXECUTOR_ENV, 'single')
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind != 'single':
        raise ValueError(f'{EXECUTOR_ENV} must be single or events, got {kind!r}')
    return SingleThreadedExecutor()


def run(name: str, factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Run one node until Ctrl-C or shutdown; return the process exit code."""
    rclpy.init(args=args)
    try:
        node = factory()
    except CcprError as exc:
        rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
        rclpy.try_shutdown()
        return EXIT_BAD_CONFIG
    executor = make_executor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
