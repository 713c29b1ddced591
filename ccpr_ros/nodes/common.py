# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""What every node's ``main()`` does: init, build the node, spin, shut down cleanly.

A node whose parameters are refused by the core raises :class:`~ccpr_ros.core.rig.errors.CcprError`
from its constructor; :func:`run` then logs one FATAL line naming the key and returns exit code
:data:`EXIT_BAD_CONFIG`, without a traceback. So does a node whose fully-qualified name is
already taken on the graph (:func:`ccpr_ros.ros.name_claim.claim_name`): two plants or two
controllers under one name would each take the other graph's messages.
"""

from __future__ import annotations

import os
import signal
import sys
import textwrap
import threading
import time
import traceback
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ccpr_ros.core.rig.errors import CcprError
from ccpr_ros.ros.name_claim import claim_name, drop_probes
from ccpr_ros.ros.realtime import use_fifo

#: ``CCPR_EXECUTOR=single`` spins with rclpy's SingleThreadedExecutor instead of the default
#: EventsExecutor (rclpy.experimental). Measured on this 2-core host: a 500 Hz timer costs 4x
#: less CPU with EventsExecutor, and the lockstep graph runs the paper's move 5x faster (5.0 s
#: instead of 24.6 s wall) with the same result. Its ``spin()`` ignores signals and callback
#: exceptions, so :func:`spin` loops on ``spin_once`` instead.
EXECUTOR_ENV = 'CCPR_EXECUTOR'
DEFAULT_EXECUTOR = 'events'
_SPIN_TIMEOUT = 0.1  # [s] longest time between two looks at the stop flag
#: exit code of a node that refused its parameters (or found its name taken).
EXIT_BAD_CONFIG = 2
#: the signals that stop a node as Ctrl-C does (SIGHUP: the terminal went away)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: [s] a node that takes longer to shut down kills itself (SIGALRM): with its parent gone
#: nobody else would (measured: rmw's participant teardown can wait forever on a discovery
#: listener under heavy discovery traffic)
CLEANUP_TIMEOUT = 10


class LoopThread:
    """Call ``tick()`` at each deadline of an absolute grid, in a thread of its own.

    For the control-rate loops. An rclpy timer at 500 Hz costs three times the CPU of a thread
    that sleeps to its deadline (measured with EventsExecutor: 6 % against 2 % of a core) and
    fires late (474-480 ticks/s instead of 500); and a deadline grid does not drift. The
    executor thread keeps the subscriptions, services and parameters.

    :param deadline: the monotonic time [s] of the next tick. By default the next point of the
        grid ``start + k period`` after the last tick: deadlines missed while a tick ran late
        are skipped, not made up in a burst (as with an rcl timer), so a tick that must know
        how much time passed measures it.
    """

    def __init__(self, node: Node, name: str, period: float, tick: Callable[[], None],
                 deadline: Callable[[], float] | None = None) -> None:
        self._node, self._period, self._tick = node, period, tick
        self._deadline = deadline or self._next_grid_point
        self.start_time = 0.0
        self._next = 1  # index of the next grid point
        self.error = ''  # why the loop died, for diagnostics; '' while it runs
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)

    def _next_grid_point(self) -> float:
        return self.start_time + self._next * self._period

    def start(self) -> None:
        self.start_time = time.monotonic()
        self._thread.start()

    @property
    def stopped(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        # A woken loop thread waits for the GIL while the executor thread runs Python, at worst
        # a whole switch interval (5 ms by default: 2.5 periods at 500 Hz).
        sys.setswitchinterval(min(sys.getswitchinterval(), self._period / 4.0))
        try:
            while not self._stop.is_set():
                delay = self._deadline() - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                self._tick()
                self._next = max(self._next + 1, int((time.monotonic() - self.start_time)
                                                     / self._period) + 1)
        except Exception as exc:  # noqa: BLE001 (a dead loop must say why, in diagnostics too)
            self.error = f'{type(exc).__name__}: {exc}'
            if not self._stop.is_set():
                self._node.get_logger().fatal(f'{self._thread.name} died: '
                                              f'{traceback.format_exc()}')


def request_realtime(node: Node, priority: int) -> bool:
    """SCHED_FIFO for every thread of the node's process (:func:`ccpr_ros.ros.realtime.use_fifo`),
    logged; a refusal is a warning, not an error. Returns whether it took effect."""
    if priority == 0:
        return False
    ok, message = use_fifo(priority)
    if ok:
        node.get_logger().info(message)
    else:
        node.get_logger().warning(message)
    return ok


def make_executor(kind: str | None = None, context=None):
    """The executor to spin nodes with: ``'events'`` (default) or ``'single'``."""
    kind = kind or os.environ.get(EXECUTOR_ENV, DEFAULT_EXECUTOR)
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind != 'single':
        raise ValueError(f'{EXECUTOR_ENV} must be events or single, got {kind!r}')
    return SingleThreadedExecutor(context=context)


class _StopFlag:
    """Set by SIGINT/SIGTERM/SIGHUP; the spin loop checks it between callbacks."""

    raised = False

    @classmethod
    def set(cls, signum, frame) -> None:
        cls.raised = True


def init(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` with SIGINT, SIGTERM and SIGHUP only setting a flag that :func:`spin`
    checks.

    rclpy's own handler shuts the context down from inside the signal handler, i.e. possibly in
    the middle of a callback, whose next ``publish`` then raises; raising ``KeyboardInterrupt``
    there instead is logged by the executor as a failed callback. A flag lets the callback
    finish, and ``main()`` then destroys the node and shuts down in order: Ctrl-C, SIGTERM
    (ccpr_bringup, launch, the parent-death signal) and SIGHUP exit cleanly with code 0.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _StopFlag.raised = False
    for sig in STOP_SIGNALS:
        signal.signal(sig, _StopFlag.set)


def begin_cleanup() -> None:
    """From here on a second Ctrl-C must not cut the cleanup short, and the process ends within
    :data:`CLEANUP_TIMEOUT` even if the cleanup hangs (SIGALRM's default action)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(CLEANUP_TIMEOUT)


def spin(executor) -> None:
    """Spin until a stop signal (see :func:`init`) or until the context shuts down."""
    while not _StopFlag.raised and rclpy.ok():
        executor.spin_once(timeout_sec=_SPIN_TIMEOUT)


#: nodes that declare the ``can.*`` keys of ``config/can_bus.yaml``
CAN_NODES = ('can_driver', 'sim_can')
#: nodes that declare no rig parameter
RIGLESS_NODES = ('teleop_joy',)
HELP_FLAGS = ('-h', '--help')


def node_help(name: str, factory: Callable[[], Node]) -> str:
    """The ``--help`` text of the node ``name``: its purpose (the first paragraph of its
    module's docstring), its parameters and the ROS arguments it takes."""
    from ccpr_ros.core.rig.config import SPEC_BY_KEY
    from ccpr_ros.ros.node_settings import NODE_PARAMETERS, rig_keys

    module = sys.modules.get(getattr(factory, '__module__', ''), None)
    doc = (getattr(module, '__doc__', None) or '').strip()
    purpose = ' '.join(doc.split('\n\n', 1)[0].split()) if doc else f'The {name} node.'
    lines = [f'usage: {name} [-h] [--ros-args ROS_ARGUMENTS ...]', '',
             textwrap.fill(purpose, 99), '',
             'parameters (ROS parameters; defaults from the shipped config/ccpr.yaml; set with',
             '--params-file FILE or -p KEY:=VALUE; ros2 param list shows them on a running node):']
    settings = NODE_PARAMETERS.get(name, ())
    if settings:
        lines.append(f'  node settings (section /**/{name}):')
        width = max(len(spec.key) for spec in settings)
        lines += [textwrap.fill(f'{spec.kind}: {spec.description}', 99,
                                initial_indent=f'    {spec.key:<{width}}  ',
                                subsequent_indent=' ' * (width + 6)) for spec in settings]
    if name not in RIGLESS_NODES:
        keys = rig_keys(name, SPEC_BY_KEY)
        which = ('every rig key' if len(keys) == len(SPEC_BY_KEY)
                 else 'the rig keys it uses')
        lines.append(f'  rig parameters (section /**): {which}, {len(keys)} of them '
                     '(doc/design.md, config/ccpr.yaml)')
    if name in CAN_NODES:
        lines.append('  CAN bus: the can.* keys of the shipped config/can_bus.yaml (interface, '
                     'channel, node ids, scales)')
    lines += ['', 'ROS arguments (after --ros-args):',
              '  -r __ns:=/NAMESPACE    the graph\'s namespace (ccpr_bringup and the launch '
              'file use /ccpr)',
              f'  -r __node:=NAME        another node name (default {name})',
              '  --params-file FILE     a ROS parameter file (e.g. config/ccpr.yaml)',
              '  -p KEY:=VALUE          one parameter',
              '  --log-level LEVEL      debug, info, warn, error or fatal', '',
              f'example: ros2 run ccpr_ros {name} --ros-args -r __ns:=/ccpr --params-file '
              'config/ccpr.yaml', '',
              f'exit codes: 0 stopped (Ctrl-C, SIGTERM, SIGHUP); {EXIT_BAD_CONFIG} a bad '
              'argument or parameter, or the node name is taken']
    return '\n'.join(lines)


def command_line(name: str, factory: Callable[[], Node],
                 args: Sequence[str] | None = None) -> int | None:
    """What a node's command line asks for before anything starts: ``--help`` (printed, 0), a
    bad argument (one line on stderr, :data:`EXIT_BAD_CONFIG`), or ``None``: run the node.
    Arguments before ``--ros-args`` are the node's own; it has none but ``-h``/``--help``."""
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if args is None else args)
    try:
        plain = remove_ros_args(argv)[1:]
    except Exception as exc:  # noqa: BLE001 (rclpy's RCLInvalidROSArgsError and kin)
        reason = str(exc).split(', at ', 1)[0]
        print(f'{name}: error: bad ROS arguments {argv[1:]}: {reason}', file=sys.stderr)
        return EXIT_BAD_CONFIG
    if any(item in HELP_FLAGS for item in plain):
        print(node_help(name, factory))
        return 0
    if plain:
        print(f'{name}: error: unrecognized arguments: {" ".join(plain)} (the node takes only '
              f'-h/--help and ROS arguments after --ros-args; see {name} --help)',
              file=sys.stderr)
        return EXIT_BAD_CONFIG
    return None


def run(name: str, factory: Callable[[], Node], args: Sequence[str] | None = None,
        parse_command_line: bool = True) -> int:
    """Run one node until Ctrl-C, SIGTERM, SIGHUP or shutdown; return the process exit code.

    :param args: the process's arguments (``sys.argv`` by default, program name first).
    :param parse_command_line: answer ``--help`` and refuse other non-ROS arguments
        (:func:`command_line`) before anything starts; ``False`` for a caller that parsed its
        own arguments.
    """
    if parse_command_line:
        code = command_line(name, factory, args)
        if code is not None:
            return code
    init(args)
    try:
        taken = claim_name(name)
    except CcprError as exc:
        taken = str(exc)
    if taken is not None or _StopFlag.raised:
        drop_probes()
        if taken is not None:
            rclpy.logging.get_logger(name).fatal(f'refusing to start: {taken}')
        rclpy.try_shutdown()
        return EXIT_BAD_CONFIG if taken is not None else 0
    try:
        node = factory()
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
    except CcprError as exc:
        rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
        rclpy.try_shutdown()
        return EXIT_BAD_CONFIG
    finally:
        drop_probes()
    # A loop node in a process of its own asks for SCHED_FIFO (its realtime_priority setting);
    # nodes built elsewhere (tests, --single-process) keep the scheduling of their host process.
    request_realtime(node, getattr(node, 'realtime_priority', 0))
    executor = make_executor()
    executor.add_node(node)
    try:
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        begin_cleanup()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
