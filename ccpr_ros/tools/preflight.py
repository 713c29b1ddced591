# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_preflight: are the drives on the CAN bus the ones configured? Reads, never writes.

For every node id of the CAN bus file it prints the drive's identity (0x1018: vendor, product,
revision, serial), device type (0x1000), supported modes (0x6502), heartbeat (0x1017), the
fail-safe objects (0x1016 consumer heartbeat, 0x6007 abort connection option), whether it
matches the EDS of the drive profile (if one is configured) and whether the driver will accept
the configured can.mode; then the nodes heard that are not configured. Only SDO uploads are
sent: no NMT command, no SDO download, so nothing is enabled or changed. Run it with the
driver stopped (a SYNC heard on the bus is reported).

examples:
  ccpr_preflight                                  # the shipped can_bus.yaml (socketcan can0)
  ccpr_preflight --can-bus-file my_can_bus.yaml --eds drive.eds
  ccpr_preflight --interface socketcan --channel can1 --json

exit codes: 0 every configured drive answers and takes the configured mode; 1 a drive is
missing or needs attention (the table says why); 2 bad arguments or configuration; 3 the bus
cannot be opened.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from typing import Sequence

EXIT_OK, EXIT_PROBLEM, EXIT_USAGE, EXIT_NO_BUS = 0, 1, 2, 3


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    first, rest = __doc__.split('\n\n', 1)
    parser = argparse.ArgumentParser(prog='ccpr_preflight', description=first, epilog=rest,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--can-bus-file', metavar='F',
                        help='CAN bus parameter file (default: the shipped can_bus.yaml)')
    parser.add_argument('--interface', help='python-can interface (default: can.interface)')
    parser.add_argument('--channel', help='CAN channel (default: can.channel)')
    parser.add_argument('--drive-profile', metavar='F',
                        help='drive profile YAML (default: can.drive_profile, else the shipped '
                        'drive_profile.yaml)')
    parser.add_argument('--eds', metavar='F',
                        help="the drives' EDS to compare identity and device type with "
                        "(default: the drive profile's eds)")
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='SDO answer timeout per request [s] (default: can.sdo_timeout)')
    parser.add_argument('--listen', type=float, default=0.3, metavar='S',
                        help='listen this long afterwards for nodes that are not configured '
                        '[s] (0.3)')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    args = parser.parse_args(argv)
    for name in ('can_bus_file', 'drive_profile', 'eds'):
        path = getattr(args, name)
        if path is not None and not os.path.isfile(path):
            parser.error(f'--{name.replace("_", "-")} {path!r} is not a file')
    if args.timeout is not None and not 0.0 < args.timeout <= 10.0:
        parser.error(f'--timeout must be in (0, 10] s, got {args.timeout:g}')
    if not 0.0 <= args.listen <= 60.0:
        parser.error(f'--listen must be in [0, 60] s, got {args.listen:g}')
    return args


def _settings_and_profile(args: argparse.Namespace):
    from ccpr_ros.core.drives.profile import load_profile
    from ccpr_ros.core.drives.settings import load_can_settings

    overrides = {key: value for key, value in (
        ('can.interface', args.interface), ('can.channel', args.channel),
        ('can.sdo_timeout', args.timeout)) if value is not None}
    settings = load_can_settings(args.can_bus_file, overrides)
    profile = load_profile(args.drive_profile or settings.drive_profile or None)
    if args.eds is not None:
        profile = dataclasses.replace(profile, eds=args.eds)
    return settings, profile


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``ccpr_preflight``."""
    args = parse_args(argv)
    import logging

    from ccpr_ros.core.drives import preflight
    from ccpr_ros.core.drives.bus import open_bus
    from ccpr_ros.core.rig.errors import CcprError, DriveError

    # canopen warns at each SDO timeout; a missing drive is reported in the table instead
    logging.getLogger('canopen').setLevel(logging.ERROR)

    try:
        settings, profile = _settings_and_profile(args)
        if profile.eds:
            profile.object_dictionary(settings.node_ids[0])  # a bad EDS: refused up front
    except CcprError as exc:
        print(f'ccpr_preflight: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = open_bus(settings)
    except DriveError as exc:
        print(f'ccpr_preflight: {exc}', file=sys.stderr)
        return EXIT_NO_BUS
    try:
        report = preflight.scan(bus, settings, profile, listen=args.listen)
    except KeyboardInterrupt:
        print('ccpr_preflight: interrupted', file=sys.stderr)
        return 130
    finally:
        bus.shutdown()
    print(json.dumps(preflight.report_dict(report), indent=2) if args.json
          else preflight.table(report))
    return EXIT_OK if report.ok else EXIT_PROBLEM


if __name__ == '__main__':
    sys.exit(main())
