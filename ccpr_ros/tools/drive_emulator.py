# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_drive_emulator: four emulated CiA 402 drives and the plant on any python-can channel.

::

    ccpr_drive_emulator [--interface udp_multicast] [--channel 239.74.163.2:43113]
                        [--params-file ccpr.yaml] [--can-params can_bus.yaml]
                        [--node-ids 1 2 3 4] [--model elastic] [--set KEY=VALUE ...]
                        [--fault NODE:KIND@SECONDS ...] [--seconds S] [--lockstep]

Answers a can_driver in another process as the real drives would: boot-up, SDO, PDOs on SYNC,
heartbeats, EMCY, the reactions of 0x6007 and 0x1029 to a lost driver. Between processes on one
host without vcan, python-can's ``udp_multicast`` interface carries the frames, joined and sent
on ``lo`` only (:mod:`ccpr_ros.core.drives.bus`; ``GROUP:PORT`` as the channel, an IPv4
group; the emulated drives follow the first master that talks to them and ignore any other
process, until it has been silent for 3 s); on Linux with vcan (``sudo modprobe vcan; sudo ip
link add dev vcan0 type vcan; sudo ip link set up vcan0``) ``--interface socketcan --channel
vcan0``. Give can_driver the same ``can.interface`` and ``can.channel``. The plant runs on the
wall clock, stepped up to each SYNC. ``--lockstep`` (for ``ccpr_bringup hardware --lockstep``)
steps it by exactly one control period per SYNC instead, and every timeout of the drives counts
that clock, so driver and drives stay in step however slow the host is (a driver silent for
``can.lockstep_timeout`` of wall time counts as dead: the emulator then goes on in real time).
``--set rope.tension_max=400`` changes a rig parameter (as ``ccpr_scenario --set``;
``--set disturbance.wind.enabled=true`` blows the configured wind on the carrier).
``--fault 3:drive_fault@5`` injects a drive fault into node 3 five seconds after start (in
lockstep: of simulated time; kinds: drive_fault, heartbeat_stop, emcy, warning, silence,
power_cycle). Prints the drives' states and the carrier position once a second (of wall time);
Ctrl-C or SIGTERM stops.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Sequence

from ccpr_ros.core.drives.emulator import EmulatedRig, Injection
from ccpr_ros.core.drives.bus import LoopbackMulticastBus, open_bus
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig, parse_value
from ccpr_ros.core.model.disturbance import disturbance_from_rig
from ccpr_ros.core.rig.errors import CcprError

_KINDS = {i.name.lower(): i for i in Injection}


def _fault(text: str) -> tuple[int, Injection, float]:
    try:
        node, rest = text.split(':', 1)
        kind, at = rest.split('@', 1)
        return int(node), _KINDS[kind], float(at)
    except (ValueError, KeyError):
        raise argparse.ArgumentTypeError(
            f'--fault takes NODE:KIND@SECONDS with KIND one of {sorted(_KINDS)}, got {text!r}')


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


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
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='rig parameter override, repeatable')
    parser.add_argument('--fault', type=_fault, action='append', default=[],
                        metavar='NODE:KIND@SECONDS', help='inject a fault later, repeatable')
    parser.add_argument('--seconds', type=float, default=0.0,
                        help='stop after this long of wall time (0 = until Ctrl-C)')
    parser.add_argument('--lockstep', action='store_true',
                        help='one control period per SYNC (a driver in lockstep)')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_drive_emulator``."""
    args = parse_args(argv)
    overrides = {k: v for k, v in (('can.interface', args.interface),
                                   ('can.channel', args.channel)) if v is not None}
    try:
        sets = {}
        for item in args.set:
            key, sep, text = item.partition('=')
            if not sep:
                raise CcprError(f'--set takes KEY=VALUE, got {item!r}')
            sets[key] = parse_value(key, text)
        rig = load_rig(args.params_file, sets)
        settings = load_can_settings(args.can_params, overrides)
        profile = load_profile(settings.drive_profile or None)
        ids = tuple(args.node_ids) if args.node_ids else None
        unknown = [n for n in ids or () if n not in settings.node_ids]
        if unknown:
            raise CcprError(f'--node-ids {unknown} are not in can.node_ids '
                            f'{list(settings.node_ids)}')
        bus = open_bus(settings)
        if isinstance(bus, LoopbackMulticastBus):  # a second process cannot drive the drives
            bus.follow_one_master(ids or settings.node_ids)
    except (CcprError, OSError, ValueError) as exc:
        print(f'ccpr_drive_emulator: {exc}', file=sys.stderr)
        return 2
    wind = disturbance_from_rig(rig)  # the configured disturbance on the carrier, as in sim_can
    emulator = EmulatedRig(rig, settings, profile, bus, node_ids=ids, plant_model=args.model,
                           force=wind.force, lockstep=args.lockstep)
    pending = sorted(args.fault, key=lambda f: f[2])
    print(f'emulating drives {sorted(emulator.drives)} on {settings.interface}:'
          f'{settings.channel} ({emulator.plant.name} plant at '
          f'{settings.home_position.tolist()} m'
          f'{", lockstep: one control period per SYNC" if args.lockstep else ""}); '
          f'Ctrl-C stops', flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)  # a clean stop when bringup or a test ends it
    emulator.start()
    start = time.monotonic()
    sim_start = emulator.clock()
    try:
        while not args.seconds or time.monotonic() - start < args.seconds:
            time.sleep(1.0)
            elapsed = time.monotonic() - start
            while pending and pending[0][2] <= emulator.clock() - sim_start:
                node, kind, _ = pending.pop(0)
                emulator.inject(node, kind)
                print(f'{elapsed:7.1f} s  injected {kind.value} into drive {node}', flush=True)
            states = ', '.join(f'{nid}: {d.state.value}' for nid, d in emulator.drives.items())
            p = emulator.position()
            print(f'{elapsed:7.1f} s  syncs {emulator.syncs}  plant time '
                  f'{emulator.plant.time:.3f} s  carrier [{p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}] '
                  f'm  {states}', flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
