# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Bench the CAN driver: four emulated drives on the virtual bus at the control rate.

::

    .venv/bin/python scripts/bench_can.py [--seconds 60] [--mode cst|csv|csp]

Runs the real master (canopen, CiA 402, safety) against :class:`EmulatedRig` in one thread,
clocked by absolute-deadline sleeps, with ``motor_commands`` arriving from a second thread at
the control rate with an unrelated phase (as DDS delivers them). Prints: driver cost per cycle
(the master's own work, the emulator's SYNC handling timed apart), SYNC period jitter, frames
per cycle, the computed bus load, lost and late TPDOs (goal: zero), and the delay from a
command's arrival to the RPDO that carries it (at most one period by construction: the driver
sends the newest command at its next SYNC).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time

import can
import numpy as np

from ccpr_ros.core.can.emulator import EmulatedRig
from ccpr_ros.core.can.master import CanMaster
from ccpr_ros.core.can.profile import load_profile
from ccpr_ros.core.can.settings import load_can_settings
from ccpr_ros.core.config import load_rig

def _pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else float('nan')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0, help='bench duration [s]')
    parser.add_argument('--mode', choices=('cst', 'csv', 'csp'), default='cst')
    args = parser.parse_args()

    rig = load_rig()
    period = rig.control.period
    channel = f'ccpr_bench_{os.getpid()}'
    settings = load_can_settings(overrides={
        'can.interface': 'virtual', 'can.channel': channel, 'can.mode': args.mode,
        'can.homing.file': os.path.join(tempfile.mkdtemp(), 'home.yaml')})
    profile = load_profile()
    emulator = EmulatedRig(rig, settings, profile, can.Bus(interface='virtual', channel=channel))
    emulator_time = [0.0, 0.0]  # wall, CPU of this thread

    def serve() -> None:
        t, c = time.perf_counter(), time.thread_time()
        emulator.service()
        emulator_time[0] += time.perf_counter() - t
        emulator_time[1] += time.thread_time() - c

    master_bus = can.Bus(interface='virtual', channel=channel)
    master = CanMaster(rig, settings, profile, bus=master_bus, after_sync=serve)
    print(master.bus_load.describe())
    emulator.start()
    t = time.perf_counter()
    master.boot()
    emulator.stop()
    print(f'boot (NMT reset, checks, PDO mapping and heartbeats by SDO, read back): '
          f'{time.perf_counter() - t:.3f} s')
    for _ in range(5):
        master.cycle()
    ok, message = master.set_home()
    assert ok, message
    hold_theta = master.feedback.theta.copy()
    master.set_setpoint(hold_theta, np.zeros(4))
    master.set_voltage_command(emulator.plant.hold_voltage)
    ok, message = master.request_enable(True)
    assert ok, message

    stop = threading.Event()

    def commands() -> None:
        # a command stream at the control rate with its own phase, like DDS deliveries
        next_t = time.monotonic() + 0.37 * period
        while not stop.is_set():
            master.set_voltage_command(emulator.plant.hold_voltage)
            master.set_setpoint(hold_theta, np.zeros(4))
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    feeder = threading.Thread(target=commands, daemon=True)
    feeder.start()
    n = int(args.seconds / period)
    costs, cpu, syncs, latency = [], [], [], []
    frames_before = master.counters
    lost_before = [d.lost_tpdo for d in master.drives]
    next_t = time.monotonic()
    for _ in range(n):
        next_t += period
        # sleep (releasing the GIL for the command thread) to the absolute deadline
        time.sleep(max(0.0, next_t - time.monotonic()))
        emulator_time[:] = [0.0, 0.0]
        t0, c0 = time.perf_counter(), time.thread_time()
        master.cycle()
        costs.append(time.perf_counter() - t0 - emulator_time[0])
        cpu.append(time.thread_time() - c0 - emulator_time[1])
        syncs.append(master.last_sync_send)
        if master.last_rpdo_command_time is not None:
            latency.append(master.last_rpdo_send - master.last_rpdo_command_time)
    stop.set()
    feeder.join()
    counters = master.counters
    cycles = counters.cycles - frames_before.cycles
    frames = (counters.frames_out - frames_before.frames_out
              + counters.frames_in - frames_before.frames_in) / cycles
    jitter = np.abs(np.diff(np.asarray(syncs)) - period)
    lost = sum(d.lost_tpdo for d in master.drives) - sum(lost_before)
    late = sum(d.late_tpdo for d in master.drives)
    print(f'{cycles} cycles at {rig.control.rate_hz:g} Hz ({args.seconds:g} s), mode '
          f'{args.mode}; faults: {[f.describe() for f in master.faults] or "none"}')
    print(f'driver cost per cycle (wall): p50 {1e6 * _pct(costs, 50):.0f} us, '
          f'p99 {1e6 * _pct(costs, 99):.0f} us, max {1e6 * max(costs):.0f} us')
    print(f'driver cost per cycle (CPU of the loop thread): p50 {1e6 * _pct(cpu, 50):.0f} us, '
          f'p99 {1e6 * _pct(cpu, 99):.0f} us')
    print(f'emulated drives + plant per SYNC (not the driver): '
          f'{1e6 * emulator_time[1]:.0f} us CPU in the last cycle')
    print(f'host load average (1 min): {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs '
          f'(timing figures are only meaningful on a quiet host)')
    print(f'SYNC period error: p50 {1e6 * _pct(jitter, 50):.0f} us, '
          f'p99 {1e6 * _pct(jitter, 99):.0f} us, max {1e6 * jitter.max():.0f} us; '
          f'periods > 1.5 T: {int(np.sum(np.diff(syncs) > 1.5 * period))}')
    print(f'frames per cycle on the bus: {frames:.2f} (SYNC + RPDOs + TPDOs + heartbeats)')
    print(master.bus_load.describe())
    print(f'lost TPDOs: {lost}, late TPDOs: {late} (of {4 * cycles})')
    print(f'motor_commands -> RPDO delay: p50 {1e3 * _pct(latency, 50):.2f} ms, '
          f'p99 {1e3 * _pct(latency, 99):.2f} ms, max {1e3 * max(latency):.2f} ms')
    master.shutdown()
    master_bus.shutdown()
    emulator.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
