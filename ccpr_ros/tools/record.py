# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_record FOLDER``: record what is flown, to replay it later with ``ccpr_replay``.

Records the commands (``carrier_goal``, ``carrier_path``, ``cmd_vel``, ``camera_target``) with
their stamps and the carrier they moved (``carrier_position``, ``carrier_setpoint``) to a ROS 2
bag in MCAP format (:mod:`ccpr_ros.ros.bag.recorder`: ``ros2 bag``, Foxglove and PlotJuggler open
it), until Ctrl-C. A graph on sim time (``ccpr_bringup --lockstep`` or another real-time factor) is
recorded with ``--use-sim-time``: the log times are then the graph's clock
(``/<namespace>/clock``), and ``ccpr_replay --use-sim-time`` replays on that clock, so the
commands keep their spacing in the graph's time however fast the lockstep graph runs.

Free space is checked before the first write and after every flush (``--min-free``, 100 MB). When
the disk fills or turns read-only, or less than that is left, the recording stops at once with one
line, and the bag holds, whole and indexed, what was written before. Exit codes: 0 recorded,
1 cannot write there (a read-only folder, too little free space at the start), 2 bad arguments (an
existing, non-empty folder), 3 stopped early by the disk (the bag is whole).

Examples::

    ccpr_record out/flight1                 # fly with ccpr_goto, a gamepad, a tracker ...
    ccpr_replay out/flight1                 # ... and fly it again
    ccpr_record out/f2 --use-sim-time       # a lockstep graph: its clock, /ccpr/clock
    ccpr_replay out/f2 --use-sim-time
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from ccpr_ros.ros.graph import namespace_argument

#: Topics of the commands, relative to the namespace.
COMMAND_TOPICS = ('carrier_goal', 'carrier_path', 'cmd_vel', 'camera_target')
#: Topics of what the commands did, recorded alongside for comparison.
RESULT_TOPICS = ('carrier_position', 'carrier_setpoint')


def topics(namespace: str, results: bool = True) -> list[str]:
    """The fully qualified topics to record."""
    prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
    names = COMMAND_TOPICS + (RESULT_TOPICS if results else ())
    return [f'{prefix}/{name}' for name in names]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ccpr_record``."""
    parser = argparse.ArgumentParser(prog='ccpr_record', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split('\n\n', 1)[1])
    parser.add_argument('folder', help='bag folder to create (must not exist or be empty)')
    parser.add_argument('--namespace', default='ccpr', type=namespace_argument,
                        help='graph namespace (default: ccpr)')
    parser.add_argument('--commands-only', action='store_true',
                        help='leave out carrier_position and carrier_setpoint')
    parser.add_argument('--ready-file', help='write the pid here once the first message is in')
    parser.add_argument('--use-sim-time', action='store_true',
                        help="log on the graph's clock /<namespace>/clock (a lockstep graph, or "
                        'one at another real-time factor)')
    parser.add_argument('--min-free', type=float, default=100.0, metavar='MB',
                        help='stop recording when less is free on the disk (default: 100 MB)')
    args = parser.parse_args(argv)
    from ccpr_ros.ros.graph import clock_topic
    from ccpr_ros.ros.bag.recorder import EXIT_STOPPED, record, RecordingStopped
    if not args.min_free >= 0:
        print(f'ccpr_record: error: --min-free must be >= 0 MB, got {args.min_free}',
              file=sys.stderr)
        return 2
    try:
        folder = record(args.folder, topics(args.namespace, not args.commands_only),
                        ready_file=args.ready_file, use_sim_time=args.use_sim_time,
                        clock_topic=clock_topic(args.namespace),
                        min_free=int(args.min_free * 2**20))
    except FileExistsError as exc:
        print(f'ccpr_record: error: {exc}', file=sys.stderr)
        return 2
    except RecordingStopped as exc:
        print(f'ccpr_record: {exc}', file=sys.stderr)
        return EXIT_STOPPED
    except OSError as exc:
        print(f'ccpr_record: error: cannot record to {args.folder}: {exc}', file=sys.stderr)
        return 1
    print(f'recorded {folder}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
