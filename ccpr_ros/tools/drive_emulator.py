# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_drive_emulator: four emulated CiA 402 drives and the plant on any python-can channel.

::

    ccpr_drive_emulator [--interface socketcan] [--channel vcan0] [--params-file ccpr.yaml]
                        [--can-params can_bus.yaml] [--node-ids 1 2 3 4] [--model elastic]
                        [--fault NODE:KIND@SECONDS ...] [--seconds S]

Answers a can_driver in another process (e.g. on ``vcan0``: ``sudo modprobe vcan; sudo ip link
add dev vcan0 type vcan; sudo ip link set up vcan0``; then ``can_driver --ros-args -p
can.channel:=vcan0``) as the real drives would: boot-up, SDO, PDOs on SYNC, heartbeats, EMCY.
The plant moves one control period per SYNC. ``--fault 3:drive_fault@5`` injects a drive fault
into node 3 five seconds after start (kinds: drive_fault, heartbeat_stop, emcy, silence).
Prints the drives' states and the carrier position once a second; Ctrl-C stops.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

import can

from ccpr_ros.core.can.emulator import EmulatedRig, Injection
from ccpr_ros.core.can.profile import load_profile
from ccpr_ros.core.can.settings import load_can_settings
from ccpr_ros.core.config import load_rig
from ccpr_ros.core.errors import CcprError

_KINDS = {i.name.lower(): i for i in Injection}


def _fault(text: str) -> tuple[int, Injection, float]:
    try:
        node, rest = text.split(':', 1)
        kind, at = rest.split('@', 1)
        return int(node), _KINDS[kind], float(at)
    except (ValueError, KeyError):
        raise argparse.ArgumentTypeError(
            f'--fault takes NODE:KIND@SECONDS with KIND one of {sorted(_KINDS)}, got {text!r}')


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='ccpr_drive_emulator',
                                     description=__doc__.split('\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--interface', help='python-can interface (default: can_bus.yaml)')
    parser.add_argument('--channel', help='channel (default: can_bus.yaml)')
    parser.add_argument('--params-file', help='rig parameter file (default: shipped ccpr.yaml)')
    parser.add_argument('--can-params', help='CAN parameter file (default: shipped can_bus.yaml)')
    parser.add_argument('--node-ids', type=int, nargs='+',
                        help='emulate only these drives (default: all of can.node_ids)')
    parser.add_argument('--model', choices=('elastic', 'paper'), help='plant model')
    parser.add_argument('--fault', type=_fault, action='append', default=[],
                        metavar='NODE:KIND@SECONDS', help='inject a fault later, repeatable')
    parser.add_argument('--seconds', type=float, default=0.0,
                        help='stop after this long (0 = until Ctrl-C)')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_drive_emulator``."""
    args = parse_args(argv)
    overrides = {k: v for k, v in (('can.interface', args.interface),
                                   ('can.channel', args.channel)) if v is not None}
    try:
        rig = load_rig(args.params_file)
        settings = load_can_settings(args.can_params, overrides)
        profile = load_profile(settings.drive_profile or None)
        ids = tuple(args.node_ids) if args.node_ids else None
        unknown = [n for n in ids or () if n not in settings.node_ids]
        if unknown:
            raise CcprError(f'--node-ids {unknown} are not in can.node_ids '
                            f'{list(settings.node_ids)}')
        bus = can.Bus(interface=settings.interface, channel=settings.channel,
                      bitrate=settings.bitrate)
    except (CcprError, can.CanError, OSError, ValueError) as exc:
        print(f'ccpr_drive_emulator: {exc}', file=sys.stderr)
        return 2
    emulator = EmulatedRig(rig, settings, profile, bus, node_ids=ids, plant_model=args.model)
    pending = sorted(args.fault, key=lambda f: f[2])
    print(f'emulating drives {sorted(emulator.drives)} on {settings.interface}:'
          f'{settings.channel} ({emulator.plant.name} plant at '
          f'{settings.home_position.tolist()} m); Ctrl-C stops', flush=True)
    emulator.start()
    start = time.monotonic()
    try:
        while not args.seconds or time.monotonic() - start < args.seconds:
            time.sleep(1.0)
            elapsed = time.monotonic() - start
            while pending and pending[0][2] <= elapsed:
                node, kind, _ = pending.pop(0)
                emulator.inject(node, kind)
                print(f'{elapsed:7.1f} s  injected {kind.value} into drive {node}', flush=True)
            states = ', '.join(f'{nid}: {d.state.value}' for nid, d in emulator.drives.items())
            p = emulator.position()
            print(f'{elapsed:7.1f} s  syncs {emulator.syncs}  carrier [{p[0]:.4f}, {p[1]:.4f}, '
                  f'{p[2]:.4f}] m  {states}', flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
