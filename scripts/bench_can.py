# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Bench the CAN driver's SYNC cycle: the old executor timer against the new loop thread.

::

    .venv/bin/python scripts/bench_can.py [--seconds 60] [--mode cst|csv|csp] [--no-udp]

Runs the real master (boot by SDO, CiA 402, the safety supervisor) against four emulated
drives, in the same run:

* ``timer``: the master's cycle from an rclpy timer on the executor (what can_driver did);
* ``loop``: the master's cycle from :class:`~ccpr_ros.nodes.common.LoopThread` (a thread
  sleeping to an absolute deadline grid, what can_driver does now), with the executor spinning
  beside it;
* ``udp``: the loop with the drives in another process (``ccpr_drive_emulator`` over
  python-can's ``udp_multicast``, loopback only).

In the first two the emulated drives answer inside the cycle on the in-process virtual bus
(their cost is timed apart). Prints per row: SYNC period error |T_k - T| p50/p99/max [us], the
driver's cycle cost p50/p99 [us] (wall, emulator excluded), lost and late TPDOs, and what else
ran: the host's load average at the row's end and its CPU steal during the row (the share of
time the hypervisor gave this VM's CPUs to others, from /proc/stat). Goal (issue 9): SYNC
period error p99 <= 200 us on an otherwise idle machine, 0 lost TPDOs in 60 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import can
import numpy as np

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 120))

import rclpy  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402

from ccpr_ros.core.drives.emulator import EmulatedRig  # noqa: E402
from ccpr_ros.core.drives.master import CanMaster  # noqa: E402
from ccpr_ros.core.drives.profile import load_profile  # noqa: E402
from ccpr_ros.core.drives.settings import load_can_settings  # noqa: E402
from ccpr_ros.core.rig.config import load_rig  # noqa: E402
from ccpr_ros.nodes.common import LoopThread, make_executor  # noqa: E402


def _cpu_times() -> tuple[int, int]:
    """``(steal, total)`` jiffies of all CPUs (/proc/stat), or zeros where there is none."""
    try:
        with open('/proc/stat') as stat:
            fields = [int(v) for v in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else float('nan')


def _master(rig, mode: str, interface: str, channel: str):
    settings = load_can_settings(overrides={
        'can.interface': interface, 'can.channel': channel, 'can.mode': mode,
        'can.homing.file': os.path.join(tempfile.mkdtemp(), 'home.yaml')})
    profile = load_profile()
    emulator = None
    if interface == 'virtual':
        emulator = EmulatedRig(rig, settings, profile, can.Bus(interface='virtual',
                                                               channel=channel))
        bus = can.Bus(interface='virtual', channel=channel)
        master = CanMaster(rig, settings, profile, bus=bus, after_sync=emulator.service)
    else:
        master = CanMaster(rig, settings, profile)
    master.boot()
    for _ in range(5):
        master.cycle()
        time.sleep(rig.control.period)
    ok, message = master.set_home()
    assert ok, message
    return master, emulator


def _row(name: str, rig, master, emulator, seconds: float, driver) -> dict:
    """Cycle ``seconds`` with ``driver(tick)`` calling ``tick`` once per period."""
    period = rig.control.period
    hold = master.feedback.theta.copy()
    emulator_time = [0.0]
    if emulator is not None:
        serve = emulator.service

        def timed() -> None:
            t = time.perf_counter()
            serve()
            emulator_time[0] += time.perf_counter() - t

        master.after_sync = timed
    ok, message = master.request_enable(True)
    assert ok, message
    syncs, costs = [], []
    lost0 = sum(d.lost_tpdo for d in master.drives)
    late0 = sum(d.late_tpdo for d in master.drives)
    u0 = emulator.plant.hold_voltage if emulator is not None else np.zeros(4)

    def tick() -> None:
        emulator_time[0] = 0.0
        master.set_voltage_command(u0)
        master.set_setpoint(hold, np.zeros(4))
        t0 = time.perf_counter()
        master.cycle()
        costs.append(time.perf_counter() - t0 - emulator_time[0])
        syncs.append(master.out.last_sync_send)

    steal0, total0 = _cpu_times()
    driver(tick, seconds)
    steal1, total1 = _cpu_times()
    error = np.abs(np.diff(np.asarray(syncs[50:])) - period)
    lost = sum(d.lost_tpdo for d in master.drives) - lost0
    late = sum(d.late_tpdo for d in master.drives) - late0
    return {'name': name, 'cycles': len(syncs), 'p50': 1e6 * _pct(error, 50),
            'p99': 1e6 * _pct(error, 99), 'max': 1e6 * float(error.max()),
            'cost50': 1e6 * _pct(costs, 50), 'cost99': 1e6 * _pct(costs, 99), 'lost': lost,
            'late': late, 'tpdos': 4 * len(syncs), 'load': os.getloadavg()[0],
            'steal': 100.0 * (steal1 - steal0) / max(total1 - total0, 1),
            'faults': (f'{len(master.faults)}, first: {master.faults[0].describe()}'
                       if master.faults else 'none')}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0, help='per row [s]')
    parser.add_argument('--mode', choices=('cst', 'csv', 'csp'), default='csp',
                        help='drive mode (csp by default: the drives hold with no controller)')
    parser.add_argument('--no-udp', action='store_true', help='skip the cross-process row')
    args = parser.parse_args()
    rig = load_rig()
    period = rig.control.period
    rclpy.init()
    node = rclpy.create_node('bench_can')
    executor = make_executor()
    executor.add_node(node)
    rows = []

    def with_timer(tick, seconds):  # the old way: an executor timer
        timer = node.create_timer(period, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_timer(timer)

    def with_loop(tick, seconds):  # the new way: a thread on a deadline grid
        loop = LoopThread(node, 'bench SYNC loop', period, tick)
        loop.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        loop.stop()

    for name, driver in (('timer (old)', with_timer), ('loop (new)', with_loop)):
        master, emulator = _master(rig, args.mode, 'virtual', f'bench_{os.getpid()}_{len(rows)}')
        rows.append(_row(name, rig, master, emulator, args.seconds, driver))
        master.shutdown()
        emulator.close()
    if not args.no_udp:
        channel = f'239.74.163.2:{30000 + os.getpid() % 30000}'
        drives = subprocess.Popen(
            [sys.executable, '-m', 'ccpr_ros.tools.drive_emulator', '--interface',
             'udp_multicast', '--channel', channel, '--seconds', str(args.seconds + 30)],
            stdout=subprocess.DEVNULL)
        try:
            time.sleep(3.0)  # the emulator loads its plant
            master, _ = _master(rig, args.mode, 'udp_multicast', channel)
            rows.append(_row('loop, drives over udp_multicast', rig, master, None,
                             args.seconds, with_loop))
            master.shutdown()
        finally:
            drives.terminate()
            drives.wait(timeout=10)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    print(f'{args.seconds:g} s per row at {rig.control.rate_hz:g} Hz, mode {args.mode}, '
          f'{os.cpu_count()} CPUs')
    print(f'{"row":34s} {"cycles":>7s} {"SYNC err p50/p99/max [us]":>27s} '
          f'{"cost p50/p99 [us]":>18s} {"lost/late TPDO":>15s} {"load":>5s} {"steal":>6s}')
    for r in rows:
        print(f'{r["name"]:34s} {r["cycles"]:7d} {r["p50"]:8.0f} {r["p99"]:8.0f} {r["max"]:9.0f} '
              f'{r["cost50"]:8.0f} {r["cost99"]:9.0f} {r["lost"]:7d}/{r["late"]:<7d} '
              f'{r["load"]:5.2f} {r["steal"]:5.1f}% faults: {r["faults"]}')
    if len(rows) >= 2:
        print(f'p99 SYNC error, loop / timer: {rows[1]["p99"] / rows[0]["p99"]:.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
