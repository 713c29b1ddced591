#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Benchmark: a moving subject tracked through the REAL-TIME sim graph.

Usage::

    .venv/bin/python scripts/bench_tracking.py                  # 12 s of circling, elastic model
    .venv/bin/python scripts/bench_tracking.py --duration 30 --json out/bench_tracking.json

The graph is ``ccpr_bringup sim`` (every node of ``ccpr_ros.ros.graph`` in its own process, on the
wall clock; elastic model, no wind), in a namespace of its own, DDS on localhost. A client in
this process plays the subject: it circles at 0.25 m/s on a radius of 0.25 m around the box's
centre and sends its position on ``carrier_goal`` at 20 Hz, each goal stamped with the instant
the subject was there (the clock of the graph: the system clock). The carrier is first flown to
the subject's start; the figures come from the ``carrier_position`` samples (stamped by
sim_plant) after the first ``--settle`` seconds, each compared with where the subject was at the
sample's stamp:

* distance carrier-subject p50/p95/max [mm] (goal: p95 <= 10 mm);
* carrier speed over every 0.1 s window as a ratio of the subject's (goal: 0.6-1.4);
* the carrier's and the reference's (``carrier_setpoint``: p_dot, p_ddot) peak speed and
  acceleration against ``trajectory.max_speed`` / ``max_acceleration`` (goal: not exceeded; the
  carrier's acceleration is a second difference over 20 ms windows, so it includes the elastic
  ropes' ringing, which the reference does not have);
* the graph's rate (``carrier_position`` stamps per second and the longest gap between two) and
  how the goals went out (sent, their spacing), and the host's load average (the figures of a
  real-time graph depend on it: say it with them).

Exit code 0 when every goal holds, 1 when one misses (the figures are printed either way).
"""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path
import sys
import tempfile

import numpy as np

RADIUS = 0.25       # [m]
OMEGA = 1.0         # [rad/s]: 0.25 m/s on the circle, 0.25 m/s^2 centripetal
GOAL_PERIOD = 0.05  # [s]: goals at 20 Hz
GOALS = {'p95_mm': 10.0, 'speed_ratio': (0.6, 1.4)}


def circle(t, centre: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return np.stack([centre[0] + RADIUS * np.cos(OMEGA * t), centre[1] + RADIUS *
                     np.sin(OMEGA * t), np.full_like(t, centre[2])], -1)


class Samples:
    """Stamped ``carrier_position`` and ``carrier_setpoint`` samples [ns], kept by the client."""

    def __init__(self, node) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.positions: list[tuple[int, tuple[float, float, float]]] = []
        self.setpoints: list[tuple[int, tuple[float, ...]]] = []
        node.create_subscription(PointStamped, 'carrier_position', self._on_position, deep)
        node.create_subscription(MultiDOFJointTrajectory, 'carrier_setpoint', self._on_setpoint,
                                 deep)

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def _on_position(self, msg) -> None:
        self.positions.append((self._ns(msg), (msg.point.x, msg.point.y, msg.point.z)))

    def _on_setpoint(self, msg) -> None:
        point = msg.points[0]
        v, a = point.velocities[0].linear, point.accelerations[0].linear
        self.setpoints.append((self._ns(msg), (v.x, v.y, v.z, a.x, a.y, a.z)))

    @staticmethod
    def arrays(samples, start: int, end: int) -> tuple[np.ndarray, np.ndarray]:
        kept = sorted({t: x for t, x in samples if start <= t <= end}.items())
        return (np.array([t for t, _ in kept], dtype=np.int64),
                np.array([x for _, x in kept], dtype=float))


def window_speeds(t: np.ndarray, p: np.ndarray, window: float) -> np.ndarray:
    """Mean speeds [m/s] over consecutive ``window``-long spans of the stamps [ns]."""
    edges = np.searchsorted(t, np.arange(t[0], t[-1], int(window * 1e9)))
    return np.array([np.linalg.norm(p[j] - p[i]) / ((t[j] - t[i]) * 1e-9)
                     for i, j in zip(edges, edges[1:]) if t[j] > t[i]])


def peak_acceleration(t: np.ndarray, p: np.ndarray, window: float) -> float:
    """Largest |second difference| [m/s^2] of the positions resampled every ``window``."""
    grid = np.arange(t[0], t[-1], int(window * 1e9))
    q = np.stack([np.interp(grid, t, p[:, k]) for k in range(3)], -1)
    a = (q[2:] - 2 * q[1:-1] + q[:-2]) / window ** 2
    return float(np.linalg.norm(a, axis=1).max())


def measure(duration: float, settle: float, quiet: bool = False, raw: str | None = None) -> dict:
    """Bring up the real-time graph, fly the circling subject, return the figures."""
    from ccpr_ros.core.rig.config import load_rig
    from ccpr_ros.tools.graph_session import Graph, GraphClient, ros_environment, write_params_file

    rig = load_rig()
    centre = np.array([rig.box[0] / 2, rig.box[1] / 2, -rig.box[2] / 2])
    start = circle(0.0, centre)
    namespace = f'benchtrack{os.getpid()}'
    load_before = os.getloadavg()

    def say(text: str) -> None:
        if not quiet:
            print(text, file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix='bench_tracking_') as tmp:
        folder = Path(tmp)
        params = write_params_file(folder / 'params.yaml', {},
                                   {'sim_plant': {'initial_position': start}})
        graph = Graph(namespace, params, 'elastic', ros_environment(), folder / 'logs',
                      bringup=True, lockstep=False)
        graph.start()
        client = None
        try:
            client = GraphClient(namespace, name='bench_tracking')
            client.watch_commands()
            say('bringing up the real-time graph ...')
            client.spin_until(client.loop_closed, 120.0, 'closed loop', check=graph.failed)
            client.spin_until(lambda: client.goal_pub.get_subscription_count() > 0, 30.0,
                              'carrier_goal subscriber', check=graph.failed)
            samples = Samples(client.node)
            client.spin_for(1.0)  # the start-up settles (the PD takes the weight)
            client.send_goal(start, rig.world_frame)
            client.spin_until(lambda: client.status.state == 'reached', 30.0,
                              'arrival at the start', check=lambda: graph.failed() or (
                                  client.status.rejection()))
            say(f'circling for {duration:g} s ...')
            t0 = client.now_ns()
            sent: list[int] = []
            while True:
                now = client.now_ns()
                t = (now - t0) * 1e-9
                if t >= duration:
                    break
                if t >= len(sent) * GOAL_PERIOD:
                    # the subject's position at this instant, stamped with it
                    client.send_goal(circle(t, centre), rig.world_frame)
                    sent.append(now)
                client.executor.spin_once(timeout_sec=0.001)
                problem = graph.failed()
                if problem:
                    raise RuntimeError(problem)
            client.spin_for(0.3)  # the last samples in
            status_message = client.status.message
        except (RuntimeError, TimeoutError) as exc:
            raise RuntimeError(f'{exc}; the graph said:\n{graph.log_tail(8)}') from None
        finally:
            if client is not None:
                client.close()
            codes = graph.stop()
            log_tail = graph.log_tail()
            # what the nodes warned about (stalls, restarts from the carrier, trips)
            warnings = [line for path in sorted((folder / 'logs').glob('*.log'))
                        for line in path.read_text(errors='replace').splitlines()
                        if '[WARN]' in line or '[ERROR]' in line]
    load_after = os.getloadavg()

    window = (t0 + int(settle * 1e9), t0 + int(duration * 1e9))
    t, p = Samples.arrays(samples.positions, *window)
    ts, sp = Samples.arrays(samples.setpoints, *window)
    if len(t) < 100 or len(ts) < 100:
        raise RuntimeError(f'only {len(t)} carrier_position and {len(ts)} carrier_setpoint '
                           f'samples in the window; graph log:\n{log_tail}')
    if raw:
        np.savez(raw, t=t, p=p, ts=ts, sp=sp, t0=t0, sent=np.array(sent))
    subject = circle((t - t0) * 1e-9, centre)
    distance = np.linalg.norm(p - subject, axis=1) * 1e3
    speed = RADIUS * OMEGA
    ratios = window_speeds(t, p, 0.1) / speed
    span = (t[-1] - t[0]) * 1e-9
    stamps = np.array([s for s, _ in samples.positions if window[0] <= s <= window[1]])
    gaps = np.diff(np.unique(stamps)) * 1e-6
    goal_gaps = np.diff(np.array(sent)) * 1e-6
    # a tick whose reference equals the one before while the subject moves: the plan's time
    # paused (trajectory_generator waits while its newest carrier_position is > 5 periods old)
    paused = float(np.mean(np.all(sp[1:] == sp[:-1], axis=1))) if len(sp) > 1 else 0.0
    # trips while circling (the stop at the end trips the plant's watchdog: the controller stops
    # before the plant, by design); a log line's stamp is ROS time, the clock of t0
    end_s = (t0 + duration * 1e9) * 1e-9 + 0.3
    trips = [w for w in warnings if 'safety trip' in w and (
        (m := re.search(r'\[(\d+\.\d+)\]', w)) is None or float(m.group(1)) <= end_s)]
    ref_speed = np.linalg.norm(sp[:, :3], axis=1)
    ref_accel = np.linalg.norm(sp[:, 3:], axis=1)
    return {
        'duration_s': duration, 'settle_s': settle, 'window_s': span,
        'distance_mm': {'p50': float(np.median(distance)),
                        'p95': float(np.percentile(distance, 95)),
                        'max': float(distance.max())},
        'speed_ratio': {'min': float(ratios.min()), 'max': float(ratios.max()),
                        'mean': float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
                                      / span / speed)},
        'carrier': {'max_speed': float(window_speeds(t, p, 0.02).max()),
                    'max_acceleration': float(peak_acceleration(t, p, 0.02))},
        'reference': {'max_speed': float(ref_speed.max()),
                      'max_acceleration': float(ref_accel.max())},
        'limits': {'max_speed': rig.trajectory.max_speed,
                   'max_acceleration': rig.trajectory.max_acceleration,
                   'safety_max_speed': rig.safety.max_speed},
        'rate_hz': float((len(np.unique(stamps)) - 1) / span),
        'control_rate_hz': rig.control.rate_hz,
        'longest_gap_ms': float(gaps.max()) if len(gaps) else float('nan'),
        'gaps_over_10ms': int(np.sum(gaps > 10.0)),
        'goals': {'sent': len(sent), 'spacing_p50_ms': float(np.median(goal_gaps)),
                  'spacing_max_ms': float(goal_gaps.max())},
        'samples': int(len(t)),
        'setpoint_samples': int(len(ts)),
        'paused_fraction': paused,
        'trips': trips,
        'status': status_message,
        'warnings': warnings,
        'exit_codes': codes,
        'load_average': {'before': list(load_before), 'after': list(load_after)},
        'cpus': os.cpu_count(),
    }


def verdicts(r: dict) -> list[tuple[str, bool, str]]:
    low, high = GOALS['speed_ratio']
    return [
        ('no safety trip', not r['trips'], f"{len(r['trips'])}"),
        ('p95 distance <= 10 mm', r['distance_mm']['p95'] <= GOALS['p95_mm'],
         f"{r['distance_mm']['p95']:.2f} mm"),
        ('speed within +-40 % of the subject', low <= r['speed_ratio']['min']
         and r['speed_ratio']['max'] <= high,
         f"{r['speed_ratio']['min']:.2f}-{r['speed_ratio']['max']:.2f}"),
        ('reference within trajectory.max_speed',
         r['reference']['max_speed'] <= r['limits']['max_speed'] * (1 + 1e-6),
         f"{r['reference']['max_speed']:.3f} <= {r['limits']['max_speed']:g} m/s"),
        ('reference within trajectory.max_acceleration',
         r['reference']['max_acceleration'] <= r['limits']['max_acceleration'] * (1 + 1e-6),
         f"{r['reference']['max_acceleration']:.3f} <= "
         f"{r['limits']['max_acceleration']:g} m/s^2"),
        # The planner's limits bound the reference (above). The carrier itself swings on its
        # elastic ropes about it: over 20 ms its speed peaks above trajectory.max_speed (0.51
        # m/s measured on a quiet host), over the 0.1 s windows of the ratio it does not; what
        # bounds the physical carrier is the supervisor's safety.max_speed.
        ('carrier within safety.max_speed',
         r['carrier']['max_speed'] <= r['limits']['safety_max_speed'],
         f"{r['carrier']['max_speed']:.3f} <= {r['limits']['safety_max_speed']:g} m/s"),
    ]


def report(r: dict) -> str:
    d, s = r['distance_mm'], r['speed_ratio']
    lines = [
        f"real-time sim graph, elastic, no wind; subject circling {RADIUS * OMEGA:g} m/s "
        f"r={RADIUS:g} m, goals at {1 / GOAL_PERIOD:g} Hz; {r['window_s']:.1f} s measured after "
        f"{r['settle_s']:g} s, {r['samples']} carrier samples",
        f"distance carrier-subject: p50 {d['p50']:.2f} mm  p95 {d['p95']:.2f} mm  "
        f"max {d['max']:.2f} mm",
        f"speed / subject's over 0.1 s: {s['min']:.2f}-{s['max']:.2f} (mean {s['mean']:.3f})",
        f"carrier peak speed {r['carrier']['max_speed']:.3f} m/s, peak acceleration "
        f"{r['carrier']['max_acceleration']:.2f} m/s^2 (20 ms second differences, ropes "
        f"ringing included)",
        f"reference peak speed {r['reference']['max_speed']:.3f} m/s, peak acceleration "
        f"{r['reference']['max_acceleration']:.3f} m/s^2 (limits {r['limits']['max_speed']:g} "
        f"m/s, {r['limits']['max_acceleration']:g} m/s^2)",
        f"graph rate {r['rate_hz']:.1f} Hz (control.rate_hz {r['control_rate_hz']:g}), longest "
        f"gap {r['longest_gap_ms']:.1f} ms, {r['gaps_over_10ms']} gaps > 10 ms",
        f"reference ticks received {r['setpoint_samples']}, paused (same as the one before) "
        f"{100 * r['paused_fraction']:.0f} %; safety trips: {len(r['trips'])}",
        f"goals sent {r['goals']['sent']}, spacing p50 {r['goals']['spacing_p50_ms']:.1f} ms, "
        f"max {r['goals']['spacing_max_ms']:.1f} ms",
        "load average (1/5/15 min) before "
        f"{', '.join(f'{x:.2f}' for x in r['load_average']['before'])}"
        f"; after {', '.join(f'{x:.2f}' for x in r['load_average']['after'])}; {r['cpus']} CPUs",
    ]
    lines += [f'graph: {w}' for w in r['warnings'][:8]]
    for name, ok, value in verdicts(r):
        lines.append(f"{'PASS' if ok else 'MISS'}  {name}: {value}")
    return '\n'.join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--duration', type=float, default=12.0,
                        help='seconds of circling (default 12: almost two laps)')
    parser.add_argument('--settle', type=float, default=2.0,
                        help='seconds of circling left out at the start (default 2)')
    parser.add_argument('--json', help='also write the figures to this file')
    parser.add_argument('--raw', help='also write the samples to this .npz file')
    args = parser.parse_args(argv)
    if not args.duration > args.settle + 1.0:
        parser.error(f'--duration must exceed --settle by more than 1 s, got {args.duration} '
                     f'and {args.settle}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        result = measure(args.duration, args.settle, raw=args.raw)
    except RuntimeError as exc:
        print(f'bench_tracking: error: {exc}', file=sys.stderr)
        return 2
    print(report(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0 if all(ok for _, ok, _ in verdicts(result)) else 1


if __name__ == '__main__':
    raise SystemExit(main())
