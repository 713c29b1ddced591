#!/usr/bin/env python3
# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Benchmark the sim graph's control loop against a bare rclpy ping-pong in the same run.

Usage::

    .venv/bin/python scripts/bench_graph.py                 # 500 Hz and 1 kHz, 8 s each
    .venv/bin/python scripts/bench_graph.py --duration 20 --json out/bench_graph.json

Baseline: two processes exchange a ``JointState`` at the control rate, ``joint_states`` out
(stamped with the send time) and ``motor_commands`` back with the same stamp, the loop shape of
sim_plant <-> pd_controller with the project's QoS profiles and executor. Graph: the nodes of
``ccpr_ros.ros.graph`` (the four of the loop and look_at), each in its own process with the arguments
``ccpr_bringup sim`` gives them; sim_plant runs with its ``motor_commands`` callback wrapped to
time the round trip where it happens (receive time minus the stamp of the ``joint_states`` it
answers, which pd_controller copies). A probe process also records the same round trip from
outside, for both.

Reported: achieved control rate (``joint_states`` stamps per second), round trip p50/p99,
the host's CPU steal over the window (a VM whose neighbours take its CPUs measures them),
timer lateness against the ideal grid (p50/p99, from the stamps), CPU [% of one core] and
resident memory per process (``/proc/<pid>/stat`` and ``status``), and the same at 1 kHz.
``--single-process`` adds the graph as ``ccpr_bringup sim --single-process`` runs it (one
process, one executor; round trip from the probe). Goals (for the per-process graph): loop
>= 99 % of 500 Hz; round trip within 1.3x the ping-pong at p50 and p99; graph <= 1 core;
<= 150 MB per node. The numbers are noisy on a shared 2-core VM: rerun before using
them as gates.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf('SC_CLK_TCK')
PAGE = os.sysconf('SC_PAGE_SIZE')
GOALS = {'rate_fraction': 0.99, 'rtt_factor': 1.3, 'graph_cores': 1.0, 'rss_mb': 150.0}


# --- /proc ---------------------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s] (``/proc/<pid>/stat`` fields 14 and 15)."""
    text = Path(f'/proc/{pid}/stat').read_text()
    fields = text[text.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    """Resident set size [MB] (``VmRSS`` of ``/proc/<pid>/status``)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def children(pid: int) -> list[int]:
    """Every descendant of ``pid``."""
    parents: dict[int, list[int]] = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            text = (entry / 'stat').read_text()
        except OSError:
            continue
        ppid = int(text[text.rindex(')') + 2:].split()[1])
        parents.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def process_label(pid: int) -> str:
    try:
        argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return str(pid)
    words = [Path(a.decode()).name for a in argv if a]
    words = [w.rsplit('.', 1)[-1] if w.startswith('ccpr_ros.nodes.') else w for w in words]
    for w in words:
        if w in ('trajectory_generator', 'inverse_kinematics', 'pd_controller', 'sim_plant',
                 'can_driver', 'look_at', 'teleop_joy', 'ccpr_bringup',
                 'ccpr_ros.tools.bringup'):
            return w
    if '--role' in words:
        return words[words.index('--role') + 1]
    return ' '.join(words[:3])


def host_cpu_jiffies() -> tuple[int, int]:
    """(all, steal) CPU time of the host since boot [jiffies], from ``/proc/stat``. Steal is time
    the hypervisor gave this VM's virtual CPUs to someone else: a run with much of it measures
    the neighbours, not the graph."""
    fields = [int(v) for v in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:]]
    return sum(fields[:8]), fields[7]


class Usage:
    """CPU share and peak RSS of a set of processes over a window, and the host's CPU steal."""

    def __init__(self, pids: list[int]) -> None:
        self.pids = pids
        self.start = time.monotonic()
        self.cpu0 = {p: self._cpu(p) for p in pids}
        self.rss = {p: 0.0 for p in pids}
        self.host0 = host_cpu_jiffies()
        self.steal_percent = float('nan')

    @staticmethod
    def _cpu(pid: int) -> float:
        try:
            return cpu_seconds(pid)
        except OSError:
            return float('nan')

    def sample(self) -> None:
        for p in self.pids:
            try:
                self.rss[p] = max(self.rss[p], rss_mb(p))
            except OSError:
                pass

    def finish(self) -> dict[str, dict[str, float]]:
        wall = time.monotonic() - self.start
        total, steal = (b - a for a, b in zip(self.host0, host_cpu_jiffies()))
        self.steal_percent = 100.0 * steal / total if total else 0.0
        out = {}
        for p in self.pids:
            label = process_label(p)
            out[f'{label}'] = {'cpu_percent': 100.0 * (self._cpu(p) - self.cpu0[p]) / wall,
                               'rss_mb': self.rss[p], 'pid': p}
        return out


# --- roles (run in their own processes) ----------------------------------------------------------

def _ros_setup(name: str, namespace: str):
    import rclpy
    rclpy.init(args=['--ros-args', '--disable-rosout-logs'])
    node = rclpy.create_node(name, namespace=namespace, start_parameter_services=False)
    from ccpr_ros.nodes.common import make_executor
    executor = make_executor()
    executor.add_node(node)
    return rclpy, node, executor


def _joint_state(stamp_ns: int, names: list[str]):
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.name = names
    msg.position = [0.1, 0.2, 0.3, 0.4]
    msg.velocity = [0.0, 0.0, 0.0, 0.0]
    msg.effort = [1.0, 1.0, 1.0, 1.0]
    return msg


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def role_plant(args) -> None:
    """Ping-pong plant: timer publishes joint_states; measures the round trip itself."""
    from sensor_msgs.msg import JointState

    from ccpr_ros.ros import qos
    rclpy, node, executor = _ros_setup('bench_plant', args.namespace)
    names = ['winch_1', 'winch_2', 'winch_3', 'winch_4']
    pub = node.create_publisher(JointState, 'joint_states', qos.STATE_PUB)
    rtts: list[int] = []
    ticks: list[int] = []

    def on_command(msg) -> None:
        now = time.time_ns()
        rtts.append((now, now - _stamp(msg)))

    def on_timer() -> None:
        now = time.time_ns()
        ticks.append(now)
        pub.publish(_joint_state(now, names))

    node.create_subscription(JointState, 'motor_commands', on_command, qos.LOOP_SUB)
    node.create_timer(1.0 / args.rate, on_timer)
    _spin_until_signal(executor)
    print(json.dumps({'rtt_ns': rtts, 'ticks_ns': ticks}))
    rclpy.try_shutdown()


def role_echo(args) -> None:
    """Ping-pong controller: answers each joint_states with motor_commands, same stamp."""
    from sensor_msgs.msg import JointState

    from ccpr_ros.ros import qos
    rclpy, node, executor = _ros_setup('bench_echo', args.namespace)
    pub = node.create_publisher(JointState, 'motor_commands', qos.COMMAND_PUB)

    def on_state(msg) -> None:
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = msg.name
        out.effort = [2.0 * p for p in msg.position]
        pub.publish(out)

    node.create_subscription(JointState, 'joint_states', on_state, qos.LOOP_SUB)
    _spin_until_signal(executor)
    rclpy.try_shutdown()


def role_probe(args) -> None:
    """Record joint_states stamps and motor_commands arrivals (matched by stamp)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    rclpy, node, executor = _ros_setup('bench_probe', args.namespace)
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    states: list[int] = []
    commands: list[tuple[int, int]] = []

    node.create_subscription(JointState, 'joint_states',
                             lambda m: states.append(_stamp(m)), deep)
    node.create_subscription(JointState, 'motor_commands',
                             lambda m: commands.append((_stamp(m), time.time_ns())), deep)
    _spin_until_signal(executor)
    print(json.dumps({'states_ns': states, 'commands_ns': commands}))
    rclpy.try_shutdown()


def role_sim_plant(args, ros_args: list[str]) -> None:
    """The project's sim_plant, with its motor_commands callback timed where it runs."""
    import struct

    from ccpr_ros.nodes import sim_plant

    samples: list[tuple[int, int]] = []
    original = sim_plant.SimPlantNode._on_command
    stamp = struct.Struct('<iI')  # header.stamp, right after the 4-byte CDR encapsulation

    def on_command(self, data: bytes) -> None:  # a raw subscription: the serialized message
        now = time.time_ns()
        if len(data) >= 12:
            sec, nanosec = stamp.unpack_from(data, 4)
            samples.append((now, now - (sec * 10**9 + nanosec)))
        original(self, data)

    sim_plant.SimPlantNode._on_command = on_command
    code = sim_plant.main(ros_args)
    Path(args.out).write_text(json.dumps({'rtt': samples, 'code': code}))


def _spin_until_signal(executor) -> None:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    while not stop:
        executor.spin_once(timeout_sec=0.05)


# --- orchestration -------------------------------------------------------------------------------

def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('MPLBACKEND', 'Agg')
    return env


def _spawn(cmd: list[str], env: dict[str, str], capture: bool = False) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=env, start_new_session=True, text=True,
                            stdout=subprocess.PIPE if capture else subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL if capture else subprocess.PIPE)


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> str:
    """SIGINT the process group, wait, SIGKILL if needed; return its stdout."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out or ''


def _role_cmd(role: str, namespace: str, rate: float) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), '--role', role,
            '--namespace', namespace, '--rate', str(rate)]


def _wait_for_traffic(namespace: str, env: dict[str, str], timeout: float) -> None:
    """Block until joint_states and motor_commands both flow (bounded)."""
    script = (
        'import sys, time, rclpy\n'
        'from sensor_msgs.msg import JointState\n'
        'rclpy.init(); n = rclpy.create_node("bench_wait", namespace=sys.argv[1])\n'
        'seen = set()\n'
        'for t in ("joint_states", "motor_commands"):\n'
        '    n.create_subscription(JointState, t, lambda m, t=t: seen.add(t), 10)\n'
        'end = time.monotonic() + float(sys.argv[2])\n'
        'while len(seen) < 2 and time.monotonic() < end:\n'
        '    rclpy.spin_once(n, timeout_sec=0.05)\n'
        'sys.exit(0 if len(seen) == 2 else 1)\n')
    result = subprocess.run([sys.executable, '-c', script, namespace, str(timeout)], env=env,
                            timeout=timeout + 20)
    if result.returncode != 0:
        raise RuntimeError(f'no joint_states/motor_commands traffic in /{namespace} '
                           f'after {timeout} s')


def _percentiles(values_ns, scale: float = 1e-6) -> dict[str, float]:
    arr = np.asarray(values_ns, dtype=float) * scale
    if arr.size == 0:
        return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan'), 'n': 0}
    return {'p50': float(np.percentile(arr, 50)), 'p99': float(np.percentile(arr, 99)),
            'max': float(arr.max()), 'n': int(arr.size)}


def _stamp_stats(stamps_ns: list[int], rate: float, window: tuple[int, int]) -> dict:
    """Achieved rate and lateness against an ideal grid, from publication stamps."""
    s = np.array(sorted(x for x in stamps_ns if window[0] <= x <= window[1]), dtype=np.int64)
    if s.size < 3:
        return {'rate': 0.0, 'lateness_ms': _percentiles([]), 'missed': 0}
    period = 1e9 / rate
    k = np.round((s - s[0]) / period).astype(np.int64)
    offset = (s - s[0]) - k * period
    lateness = offset - offset.min()
    duration = (s[-1] - s[0]) * 1e-9
    missed = int(k[-1] + 1 - np.unique(k).size)
    return {'rate': float((s.size - 1) / duration), 'lateness_ms': _percentiles(lateness),
            'missed': missed}


def _round_trips(states: list[int], commands: list[tuple[int, int]],
                 window: tuple[int, int]) -> tuple[list[int], float]:
    """Round trip per answered state, and the fraction of states answered."""
    sent = {s for s in states if window[0] <= s <= window[1]}
    first = {}
    for stamp, received in commands:
        if stamp in sent and stamp not in first:
            first[stamp] = received - stamp
    return list(first.values()), (len(first) / len(sent) if sent else 0.0)


def run_pingpong(rate: float, duration: float, domain: int, warmup: float) -> dict:
    env = _env(domain)
    ns = f'pingpong{int(rate)}'
    echo = _spawn(_role_cmd('echo', ns, rate), env)
    probe = _spawn(_role_cmd('probe', ns, rate), env, capture=True)
    plant = _spawn(_role_cmd('plant', ns, rate), env, capture=True)
    try:
        _wait_for_traffic(ns, env, 20.0)
        time.sleep(warmup)
        window0 = time.time_ns()
        usage = Usage([plant.pid, echo.pid])
        end = time.monotonic() + duration
        while time.monotonic() < end:
            usage.sample()
            time.sleep(0.25)
        window = (window0, time.time_ns())
        processes = usage.finish()
    finally:
        plant_out, probe_out = _stop(plant), _stop(probe)
        _stop(echo)
    plant_data = json.loads(plant_out.strip().splitlines()[-1])
    probe_data = json.loads(probe_out.strip().splitlines()[-1])
    ticks = plant_data['ticks_ns']
    stats = _stamp_stats(ticks, rate, window)
    rtt_probe, answered = _round_trips(probe_data['states_ns'],
                                       [tuple(c) for c in probe_data['commands_ns']], window)
    rtt = [d for received, d in plant_data['rtt_ns'] if window[0] <= received <= window[1]]
    return {'rate': stats['rate'], 'lateness_ms': stats['lateness_ms'], 'missed': stats['missed'],
            'rtt_ms': _percentiles(rtt), 'rtt_probe_ms': _percentiles(rtt_probe),
            'answered': answered, 'processes': processes, 'steal_percent': usage.steal_percent}


def _params_file(rate: float, folder: Path, realtime_priority: int | None = None) -> Path:
    import yaml
    source = REPO / 'config' / 'ccpr.yaml'
    doc = yaml.safe_load(source.read_text())
    doc['/**']['ros__parameters']['control']['rate_hz'] = float(rate)
    if realtime_priority is not None:
        for node in ('pd_controller', 'sim_plant'):
            doc[f'/**/{node}']['ros__parameters']['realtime_priority'] = realtime_priority
    path = folder / f'ccpr_{int(rate)}hz.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run_graph(rate: float, duration: float, domain: int, warmup: float, folder: Path,
              single_process: bool = False, realtime_priority: int | None = None) -> dict:
    """The sim graph as ``ccpr_bringup sim`` starts it (each node its own process), with the
    sim_plant process timing the round trip in its own motor_commands callback; or, with
    ``single_process``, ``ccpr_bringup sim --single-process`` (round trip from the probe)."""
    env = _env(domain)
    ns = f'bench{int(rate)}{"s" if single_process else ""}'
    params = str(_params_file(rate, folder, realtime_priority))
    ros_args = ['--ros-args', '-r', f'__ns:=/{ns}', '--params-file', params]
    rtt_file = folder / f'sim_plant_{int(rate)}.json'
    if single_process:
        nodes = {'graph': _spawn([sys.executable, '-m', 'ccpr_ros.tools.bringup', 'sim',
                                  '--single-process', '--namespace', ns, '--params-file',
                                  params, '--log-level', 'warn'], env)}
    else:
        nodes = {'sim_plant': _spawn([sys.executable, str(Path(__file__).resolve()), '--role',
                                      'sim_plant', '--out', str(rtt_file), *ros_args], env)}
        from ccpr_ros.ros.graph import graph_nodes, PLANTS
        # the rest of the table ccpr_bringup sim starts (look_at too), in reverse start order
        for name in [n.name for n in reversed(graph_nodes('sim'))][:-1]:
            assert name != PLANTS['sim']
            nodes[name] = _spawn([sys.executable, '-m', f'ccpr_ros.nodes.{name}', *ros_args],
                                 env)
    probe = _spawn(_role_cmd('probe', ns, rate), env, capture=True)
    try:
        _wait_for_traffic(ns, env, 90.0)
        time.sleep(warmup)
        window0 = time.time_ns()
        usage = Usage([p.pid for p in nodes.values()])
        end = time.monotonic() + duration
        while time.monotonic() < end:
            usage.sample()
            time.sleep(0.25)
        window = (window0, time.time_ns())
        processes = usage.finish()
    finally:
        probe_out = _stop(probe)
        for proc in nodes.values():
            _stop(proc, timeout=20.0)
    data = json.loads(probe_out.strip().splitlines()[-1])
    stats = _stamp_stats(data['states_ns'], rate, window)
    rtt_probe, answered = _round_trips(data['states_ns'],
                                       [tuple(c) for c in data['commands_ns']], window)
    at_plant = json.loads(rtt_file.read_text())['rtt'] if rtt_file.exists() else []
    rtt = ([d for received, d in at_plant if window[0] <= received <= window[1]]
           if not single_process else rtt_probe)
    return {'rate': stats['rate'], 'lateness_ms': stats['lateness_ms'], 'missed': stats['missed'],
            'rtt_ms': _percentiles(rtt), 'rtt_probe_ms': _percentiles(rtt_probe),
            'answered': answered, 'processes': processes, 'steal_percent': usage.steal_percent}


def _table(results: dict) -> str:
    lines = []
    header = (f"{'run':<15}{'rate [Hz]':>10}{'late p50/p99':>16}{'RTT plant p50/p99':>20}"
              f"{'RTT probe p50/p99':>20}{'answered':>9}{'CPU %':>7}{'steal %':>8}")
    lines += [header + '   (times in ms)', '-' * len(header)]
    for name, r in results.items():
        procs = r['processes']
        cpu = sum(p['cpu_percent'] for p in procs.values())
        late, rtt, probe = r['lateness_ms'], r['rtt_ms'], r['rtt_probe_ms']
        lines.append(f"{name:<15}{r['rate']:>10.1f}{late['p50']:>8.3f}/{late['p99']:<7.3f}"
                     f"{rtt['p50']:>10.3f}/{rtt['p99']:<9.3f}{probe['p50']:>10.3f}/"
                     f"{probe['p99']:<9.3f}{r['answered'] * 100:>8.1f}%{cpu:>7.1f}"
                     f"{r['steal_percent']:>8.1f}")
    lines.append('')
    lines.append('per process (CPU % of one core / peak RSS):')
    for name, r in results.items():
        parts = ', '.join(f"{label} {p['cpu_percent']:.0f}%/{p['rss_mb']:.0f} MB"
                          for label, p in r['processes'].items())
        lines.append(f'  {name}: {parts}')
    return '\n'.join(lines)


def _verdicts(results: dict, rate: float) -> list[tuple[str, bool, str]]:
    base, graph = results.get(f'pingpong {int(rate)}'), results.get(f'graph {int(rate)}')
    out = []
    if graph is None:
        return out
    out.append(('loop rate >= 99 % of nominal', graph['rate'] >= GOALS['rate_fraction'] * rate,
                f"{graph['rate']:.1f} Hz of {rate:.0f} Hz"))
    if base is not None:
        for q in ('p50', 'p99'):
            g, b = graph['rtt_ms'][q], base['rtt_ms'][q]
            out.append((f'round trip {q} <= 1.3x ping-pong', g <= GOALS['rtt_factor'] * b,
                        f'{g:.3f} ms vs {b:.3f} ms ({g / b:.2f}x)'))
    cpu = sum(p['cpu_percent'] for p in graph['processes'].values()) / 100.0
    out.append(('whole graph <= 1 core', cpu <= GOALS['graph_cores'], f'{cpu:.2f} cores'))
    rss = max(p['rss_mb'] for p in graph['processes'].values())
    out.append(('<= 150 MB per node', rss <= GOALS['rss_mb'], f'max {rss:.0f} MB'))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=8.0, help='seconds measured per run')
    parser.add_argument('--warmup', type=float, default=1.0, help='seconds skipped per run')
    parser.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0])
    parser.add_argument('--skip-graph', action='store_true', help='only the ping-pong baseline')
    parser.add_argument('--realtime-priority', type=int, default=None,
                        help='SCHED_FIFO priority of sim_plant and pd_controller (default: the '
                        "shipped config's; 0 = normal scheduling)")
    parser.add_argument('--single-process', action='store_true',
                        help='also run the graph in one process (ccpr_bringup --single-process)')
    parser.add_argument('--json', help='also write the results here')
    parser.add_argument('--role', help=argparse.SUPPRESS)
    parser.add_argument('--namespace', default='bench', help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, default=500.0, help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    args = parser.parse_args(argv[:len(argv) - len(ros_args)])
    if args.role == 'sim_plant':
        role_sim_plant(args, ros_args)
        return 0
    if args.role:
        {'plant': role_plant, 'echo': role_echo, 'probe': role_probe}[args.role](args)
        return 0

    domain = int(os.environ.get('ROS_DOMAIN_ID', 100 + os.getpid() % 100))
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            print(f'ping-pong baseline at {rate:.0f} Hz ({args.duration:.0f} s) ...',
                  file=sys.stderr)
            results[f'pingpong {int(rate)}'] = run_pingpong(rate, args.duration, domain,
                                                            args.warmup)
            if not args.skip_graph:
                print(f'sim graph at {rate:.0f} Hz ({args.duration:.0f} s) ...', file=sys.stderr)
                results[f'graph {int(rate)}'] = run_graph(
                    rate, args.duration, domain, args.warmup, Path(tmp),
                    realtime_priority=args.realtime_priority)
            if args.single_process:
                print(f'sim graph in one process at {rate:.0f} Hz ({args.duration:.0f} s) ...',
                      file=sys.stderr)
                results[f'1-process {int(rate)}'] = run_graph(
                    rate, args.duration, domain, args.warmup, Path(tmp), single_process=True)
    print(_table(results))
    print()
    verdicts = _verdicts(results, args.rates[0])
    for name, ok, detail in verdicts:
        print(f"  [{'ok' if ok else 'MISS'}] {name}: {detail}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
