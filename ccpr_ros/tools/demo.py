# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_demo --out DIR``: the paper's move through the full ROS graph, recorded and plotted.

What it does, one line per phase:

1. writes the run's parameter file (``ccpr.yaml`` with the scenario's overrides: the paper's
   wind on, the plant starting at the scenario's start point);
2. starts the MCAP recorder and the sim graph (``ccpr_bringup sim``: trajectory_generator,
   inverse_kinematics, pd_controller and sim_plant, each in its own process, namespace
   ``ccpr``), and waits until the control loop is closed, the controller tracks the reference
   (its ``/diagnostics``) and the recorder has subscribed;
3. sends the scenario's goal on ``carrier_goal`` and shows the distance left;
4. runs on for ``--settle`` seconds after arrival, then stops the recorder and the graph;
5. rebuilds the time series from the recording and writes ``DIR/timeseries.csv``, the paper's
   Figs. 6-8 (``DIR/fig*.png``) and prints the summary.

DDS stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in the ``ROS_DOMAIN_ID``
of the environment. The recording (``DIR/recording``) opens in Foxglove and ``ros2 bag``.

SIGINT, SIGTERM or SIGHUP end the run: the recorder and the graph are stopped (the graph's
nodes one by one, the plant last). If the demo is killed outright, the kernel stops them
(:mod:`ccpr_ros.tools.children`).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, Sequence

import numpy as np

from ccpr_ros.ros.graph import clock_topic, namespace_argument, recorder_arguments
from ccpr_ros.tools import children
from ccpr_ros.tools.graph_session import (Graph, GraphClient, ros_environment, stop_process,
                                          write_params_file)


class RecorderDied(RuntimeError):
    """The recorder process ended before the demo stopped it."""

    def __init__(self, code: int | None, log: Path, when: str = 'during the run') -> None:
        self.code, self.log = code, Path(log)
        if code is not None and code < 0 and -code in signal.valid_signals():
            how, last = f'killed by {signal.Signals(-code).name}', ''
        else:  # it ended by itself: its last words say why
            how = f'exit code {code}'
            last = next((line.strip() for line in reversed(self._log_lines()) if line.strip()),
                        '')
        super().__init__(f'the recorder died {when} ({how}; log {self.log}'
                         + (f': {last}' if last else '') + ')')

    def _log_lines(self) -> list[str]:
        try:
            return self.log.read_text(errors='replace').splitlines()
        except OSError:
            return []


class Phases:
    """``[k/n] text ... done (1.2 s)`` lines for a new user."""

    def __init__(self, total: int, quiet: bool = False) -> None:
        self.total = total
        self.k = 0
        self.quiet = quiet
        self.start = time.monotonic()
        self._phase_start = self.start

    def begin(self, text: str) -> None:
        self.k += 1
        self._phase_start = time.monotonic()
        if not self.quiet:
            print(f'[{self.k}/{self.total}] {self.elapsed():5.1f} s  {text} ...', flush=True)

    def note(self, text: str) -> None:
        if not self.quiet:
            print(f'               {text}', flush=True)

    def elapsed(self) -> float:
        return time.monotonic() - self.start


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ccpr_demo', description='The paper\'s move through the full ROS graph: '
        'recording (MCAP), time series, Figs. 6-8 and a summary.',
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='out/demo', help='output folder (default: %(default)s)')
    parser.add_argument('--scenario', default=None,
                        help='scenario YAML (default: the shipped scenarios/paper.yaml)')
    parser.add_argument('--model', choices=('paper', 'elastic'), default=None,
                        help="plant model (default: the scenario's)")
    parser.add_argument('--namespace', default='ccpr', type=namespace_argument,
                        help='graph namespace (default: ccpr)')
    parser.add_argument('--settle', type=float, default=1.0,
                        help='seconds to run on after arrival (default: 1)')
    parser.add_argument('--timeout', type=float, default=30.0,
                        help='seconds allowed for the move (default: 30)')
    parser.add_argument('--real-time', action='store_true',
                        help='run sim_plant on the wall clock (default: lockstep, one control '
                             'period per command on /clock, so a loaded host slows the run '
                             'down instead of changing its result)')
    parser.add_argument('--no-bringup', action='store_true',
                        help='start the four nodes directly instead of through ccpr_bringup')
    return parser


def _clean_outputs(out: Path) -> None:
    if (out / 'recording').exists():
        shutil.rmtree(out / 'recording')
    for name in ('timeseries.csv', 'summary.txt'):
        (out / name).unlink(missing_ok=True)
    for figure in out.glob('fig*.png'):
        figure.unlink()


def run_demo(args: argparse.Namespace) -> int:
    """The demo; returns the process exit code."""
    from ccpr_ros.core.rig.config import default_config_dir, load_rig
    from ccpr_ros.core.studies.timeseries import relevant_topics
    from ccpr_ros.ros.bag.reader import topic_summary
    from ccpr_ros.ros.bag.recorder import RECORDER_NODE
    from ccpr_ros.core.studies.scenario import load_scenario, scenario_rig
    from ccpr_ros.tools.goto import move_time, Progress

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _clean_outputs(out)
    scenario_path = Path(args.scenario or default_config_dir() / 'scenarios' / 'paper.yaml')
    scenario = load_scenario(scenario_path)
    model = args.model or scenario.model
    rig = scenario_rig(scenario, load_rig(), {'plant.model': model})
    ns = args.namespace.strip('/')
    phases = Phases(5)
    domain = os.environ.get('ROS_DOMAIN_ID', '0')

    phases.begin(f'parameters: {scenario_path.name} ({scenario.name}), model {model}, '
                 f'wind {"on" if rig.disturbance.wind_enabled else "off"}')
    overrides = {**scenario.parameters, 'plant.model': model}
    plant = {'initial_position': scenario.start}
    if not args.real_time:
        overrides['use_sim_time'] = True
        plant.update(lockstep=True, publish_clock=True)
    # The scenario is an experiment re-enacted as run_scenario flies it (the paper's move under
    # the paper's wind, which no rope check passes): the trajectory generator flies it unchecked.
    params_file = write_params_file(out / 'params.yaml', overrides, {
        'sim_plant': plant, 'trajectory_generator': {'rope_check': False}})
    phases.note(f'{params_file}')

    env = ros_environment()
    phases.begin(f'starting the recorder and the sim graph (namespace /{ns}, '
                 f'ROS_DOMAIN_ID {domain}, localhost only)')
    log_dir = out / 'logs'
    if log_dir.exists():
        shutil.rmtree(log_dir)
    log_dir.mkdir(parents=True)
    recorder_log = log_dir / 'recorder.log'
    with recorder_log.open('w') as log:
        recorder = children.spawn(
            [sys.executable, *recorder_arguments(str(out / 'recording'),
                                                 None if args.real_time else clock_topic(ns))],
            env=env, stdout=subprocess.DEVNULL, stderr=log, stdin=subprocess.DEVNULL)
    graph = Graph(ns, params_file, model, env, log_dir, bringup=not args.no_bringup,
                  lockstep=not args.real_time)
    client = None
    recorder_died: RecorderDied | None = None
    start_ns = end_ns = None

    def check() -> str | None:
        """What ended the run: a dead recorder (nothing would record the rest), a graph process."""
        if recorder.poll() is not None:
            raise RecorderDied(recorder.returncode, recorder_log)
        return graph.failed()

    try:
        graph.start()
        client = GraphClient(ns, use_sim_time=not args.real_time)
        client.watch_commands()
        client.watch_setpoints()
        client.watch_controller()
        waiting = Progress(quiet=False, stream=sys.stdout, every=5.0)
        waited = client.spin_until(
            client.loop_closed, 90.0,
            f'closed control loop (carrier_position and motor_commands flowing in /{ns})',
            check=check, progress=lambda s: waiting.show(
                f'               waiting for the control loop (the plant compiles its model '
                f'on first use) {s:4.1f} s'))
        waiting.done('')
        client.spin_until(client.reference_live, 30.0, 'carrier_setpoint on the graph clock',
                          check=check)
        client.spin_until(client.controller_tracking, 30.0,
                          'pd_controller tracking winch_setpoint (its /diagnostics)', check=check)
        needed = relevant_topics(ns) + ([] if args.real_time else [clock_topic(ns)])
        client.spin_until(lambda: client.subscribed(needed, RECORDER_NODE), 30.0,
                          'recorder subscriptions', check=check)
        client.spin_until(client.commands_heard, 30.0,
                          'the trajectory generator on carrier_goal', check=check)
        client.spin_for(0.3)  # let the recorder's readers match every writer
        phases.note(f'graph up in {waited:.1f} s, carrier at '
                    f'{np.round(client.position, 4).tolist()} m; recording '
                    f'{len(needed)}+ topics to {out / "recording"}')

        goal = scenario.goal
        distance0 = float(np.linalg.norm(goal - client.position))
        expected = move_time(distance0, rig.trajectory.max_speed,
                             rig.trajectory.max_acceleration)
        phases.begin(f'moving {np.round(client.position, 3).tolist()} -> {goal.tolist()} m '
                     f'({distance0:.3f} m, about {expected:.1f} s)')
        goal_msg = client.send_goal(goal, rig.world_frame)
        start_ns = goal_msg.header.stamp.sec * 10**9 + goal_msg.header.stamp.nanosec
        sent = time.monotonic()
        progress = Progress(quiet=False, stream=sys.stdout)
        tolerance = rig.trajectory.goal_tolerance
        while True:
            client.spin_for(0.02)
            elapsed = time.monotonic() - sent
            rejection = client.status.rejection()
            if rejection:
                raise RuntimeError(f'the goal was refused: {rejection}')
            problem = check()
            if problem:
                raise RuntimeError(problem)
            left = float(np.linalg.norm(goal - client.position))
            if left <= tolerance and client.status.accepted:
                break
            if elapsed > args.timeout:
                raise TimeoutError(f'the carrier is still {left * 1e3:.1f} mm from the goal '
                                   f'after {args.timeout:.0f} s')
            done = min(max(1.0 - left / distance0, 0.0), 1.0) if distance0 else 1.0
            progress.show(f'               [{"#" * int(30 * done):<30}] {left:.3f} m left, '
                          f'{elapsed:4.1f} s')
        arrived_ns = client.node.get_clock().now().nanoseconds
        graph_time = (arrived_ns - start_ns) * 1e-9
        progress.done(f'               arrived after {graph_time:.2f} s of graph time '
                      f'({elapsed:.1f} s wall), {left * 1e3:.2f} mm from the goal; '
                      f'running on {args.settle:.1f} s')
        # Settle in graph time (sim time in lockstep), bounded in wall time.
        client.spin_until(lambda: client.node.get_clock().now().nanoseconds - arrived_ns
                          >= args.settle * 1e9, 30.0 + 10.0 * args.settle,
                          'graph time passing after arrival', check=check)
        end_ns = client.node.get_clock().now().nanoseconds
    except RecorderDied as exc:
        recorder_died = exc  # stop the graph, then keep what the recording holds
    finally:
        phases.begin('stopping the recorder and the graph')
        recorder_code = stop_process(recorder, timeout=15.0)
        codes = graph.stop()
        if client is not None:
            client.close()
        bad = {k: v for k, v in codes.items() if v not in (0, -signal.SIGINT, 130)}
        if bad:
            phases.note(f'unclean exit: {bad} (logs in {log_dir})')
        if recorder_died is None and recorder_code not in (0, -signal.SIGINT):
            recorder_died = RecorderDied(recorder_code, recorder_log, 'when it was stopped')
        if recorder_died is not None:
            phases.note(str(recorder_died))

    phases.begin('time series, figures and summary from the recording')
    if recorder_died is None:
        _outputs_from_recording(out, rig, ns, model, start_ns, end_ns, phases)
        print(f'\ndone in {phases.elapsed():.1f} s; outputs in {out}/')
        return 0
    # A dead recorder left a bag of everything up to its last flush: keep what it holds.
    if start_ns is None:
        try:
            held = sum(n for _, n in topic_summary(out / 'recording').values())
        except FileNotFoundError:
            held = 0
        outcome = (f'no time series: the recorder died before the move started (the recording '
                   f'holds {held} messages, none of the move)')
    else:
        try:
            t_end = _outputs_from_recording(out, rig, ns, model, start_ns, end_ns, phases,
                                            partial=str(recorder_died))
            outcome = (f'the time series and figures in {out}/ are from the partial recording '
                       f'(up to t = {t_end:.2f} s)')
        except (ValueError, FileNotFoundError) as exc:
            outcome = f'no time series from the partial recording: {exc}'
    print(f'ccpr_demo: error: {recorder_died}; {outcome}', file=sys.stderr)
    return 1


def _outputs_from_recording(out: Path, rig: Any, ns: str, model: str, start_ns: int | None,
                            end_ns: int | None, phases: Phases, partial: str | None = None
                            ) -> float:
    """``timeseries.csv``, the figures and ``summary.txt`` from ``out/recording``; print the
    summary and return the time series' last ``t`` [s].

    :param partial: why the recording ends early (said in the summary and the figures' title).
    :raises ValueError: if the recording lacks the time series (a topic has no messages).
    :raises FileNotFoundError: if there is no recording.
    """
    from ccpr_ros.core.studies import report, timeseries
    from ccpr_ros.ros.bag import reader

    bag = out / 'recording'
    counts = reader.topic_summary(bag)
    total = sum(n for _, n in counts.values())
    phases.note(f'{total} messages on {len(counts)} topics in {bag}')
    ts = timeseries.from_messages(reader.read_messages(bag), rig, ns, start_ns=start_ns,
                                  end_ns=end_ns, source=f'recording {bag}')
    csv_path = report.write_csv(ts, out / 'timeseries.csv')
    title = f'(ROS graph, {model} model{", partial recording" if partial else ""})'
    figures = report.save_figures(ts, out, voltage_limit=rig.motor.voltage_limit, title=title)
    summary = report.format_summary(report.summarize(ts))
    if partial:
        summary = (f'PARTIAL RECORDING: {partial}; the time series ends at '
                   f't = {ts["t"][-1]:.2f} s.\n{summary}')
    (out / 'summary.txt').write_text(summary + '\n')
    phases.note(f'{csv_path} ({timeseries.summary_line(ts)})')
    for figure in figures:
        phases.note(str(figure))
    print()
    print(summary)
    return float(ts['t'][-1])


def _interrupt(signum, frame) -> None:
    """The first SIGINT, SIGTERM or SIGHUP ends the run (the ``finally`` of :func:`run_demo`
    stops the recorder and the graph); later ones are ignored, so they cannot cut that short."""
    for sig in children.STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ccpr_demo``; returns the process exit code."""
    from ccpr_ros.core.rig.errors import CcprError

    args = _parser().parse_args(argv)
    for sig in children.STOP_SIGNALS:
        signal.signal(sig, _interrupt)
    try:
        return run_demo(args)
    except (CcprError, RuntimeError, TimeoutError, FileNotFoundError, ValueError) as exc:
        print(f'ccpr_demo: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('ccpr_demo: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
