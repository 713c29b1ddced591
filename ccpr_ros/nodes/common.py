# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What every node's ``main()`` does: init, build the node, spin, shut down cleanly.

A node whose parameters are refused by the core raises :class:`~ccpr_ros.core.errors.CcprError`
from its constructor; :func:`run` then logs one FATAL line naming the key and returns exit code
1, without a traceback.
"""

from __future__ import annotations

import os
import signal
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ccpr_ros.core.errors import CcprError

#: ``CCPR_EXECUTOR=events`` spins with rclpy's experimental EventsExecutor. Not the default: in
#: the rclpy 7.1.5 wheel its timers never fired (measured), which stops every timer-driven node.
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


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def init(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` with SIGINT and SIGTERM turned into ``KeyboardInterrupt``.

    rclpy's own handler shuts the context down from inside the signal handler, i.e. possibly in
    the middle of a callback, whose next ``publish`` then raises. Raising
    ``KeyboardInterrupt`` instead unwinds to ``main()``, which destroys the node and shuts down
    in order: Ctrl-C and SIGTERM (ccpr_bringup, launch) exit cleanly with code 0.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def run(name: str, factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Run one node until Ctrl-C, SIGTERM or shutdown; return the process exit code."""
    init(args)
    try:
        node = factory()
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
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
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the cleanup
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
