# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_scenario``: run a scenario YAML headless (no ROS) and write CSV, figures and a summary.

Examples::

    ccpr_scenario config/scenarios/paper.yaml --out out/paper
    ccpr_scenario config/scenarios/paper.yaml --model elastic --set carrier.mass=10.0
    ccpr_scenario config/scenarios/paper_sweep.yaml --out out/sweep
    ccpr_scenario config/scenarios/paper.yaml --sweep carrier.mass=2,5,10 --sweep control.kp=300,600
    ccpr_scenario config/scenarios/paper_sweep.yaml --dask local:2 --out out/sweep
    ccpr_scenario config/scenarios/paper_montecarlo.yaml --samples 2000 --seed 7 --out out/mc

Exit codes: 0 done, 1 the run failed (an output file could not be written, the cluster failed),
2 bad input (nothing was run or written), 130 interrupted (the rows so far are in the CSV).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
from pathlib import Path
import sys
import tempfile
import time
from typing import Any

from ccpr_ros.core.studies import montecarlo, report
from ccpr_ros.core.rig.config import load_rig, Rig
from ccpr_ros.core.rig.errors import CcprError, ScenarioError
from ccpr_ros.core.studies.scenario import (apply_sets, BATCH_SIZE, check_sweep, check_variants,
                                            load_scenario, MODELS, run_scenario, Scenario,
                                            scenario_rig, scenario_variants, stream_sweep,
                                            sweep_key_values, variant_row)


class OutputError(CcprError):
    """An output folder or file cannot be created or written."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ccpr_scenario', description=__doc__.split('\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('scenario', help='scenario YAML, e.g. config/scenarios/paper.yaml')
    parser.add_argument('--model', choices=MODELS, help='plant model (default: the scenario\'s)')
    parser.add_argument('--set', dest='sets', action='append', default=[], metavar='KEY=VALUE',
                        help='override a ccpr.yaml key (motor.voltage_limit=20) or a scenario '
                             'key (scenario.duration=5); repeatable')
    parser.add_argument('--sweep', dest='sweeps', action='append', default=[],
                        metavar='KEY=V1,V2,...',
                        help='sweep a key over values (grid with other --sweep keys); repeatable')
    parser.add_argument('--samples', type=int, help='Monte-Carlo: number of runs (overrides '
                        'montecarlo.samples)')
    parser.add_argument('--seed', type=int, help='Monte-Carlo: seed (overrides montecarlo.seed)')
    parser.add_argument('--dask', metavar='local:N|ADDRESS',
                        help='run a sweep or Monte-Carlo on a Dask cluster: local:N starts N '
                             'worker processes here, ADDRESS (tcp://host:8786) connects to a '
                             'running scheduler')
    parser.add_argument('--worker-memory', default='2GiB',
                        help='memory limit of each local:N worker (default: %(default)s)')
    parser.add_argument('--batch', type=int, default=BATCH_SIZE,
                        help='variants per batch / cluster task (default: %(default)s)')
    parser.add_argument('--params-file',
                        help='rig parameter file (default: the shipped ccpr.yaml)')
    parser.add_argument('--out', default='out/scenario',
                        help='output folder (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    return parser


def _prepare(args: argparse.Namespace) -> tuple[Scenario, Rig]:
    scenario = apply_sets(load_scenario(args.scenario), args.sets)
    if args.sweeps:
        pairs = [sweep_key_values(s) for s in args.sweeps]
        keys = [key for key, _ in pairs]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise ScenarioError(f'--sweep {twice[0]} is given more than once; give its values '
                                f'in one --sweep {twice[0]}=v1,v2,...')
        if scenario.montecarlo is not None:
            raise ScenarioError('--sweep cannot be combined with a montecarlo: section')
        sweep = check_sweep('--sweep', dict(pairs), 'grid')
        scenario = dataclasses.replace(scenario, sweep=sweep, sweep_mode='grid')
    if args.samples is not None or args.seed is not None:
        if scenario.montecarlo is None:
            raise ScenarioError('--samples and --seed need a scenario with a montecarlo: section')
        mc = scenario.montecarlo
        doc = {'seed': mc.seed if args.seed is None else args.seed,
               'samples': mc.samples if args.samples is None else args.samples,
               'parameters': {d.key: {'distribution': d.distribution, 'shared': d.shared,
                                      **d.arguments} for d in mc.parameters}}
        scenario = dataclasses.replace(
            scenario, montecarlo=montecarlo.montecarlo_from_dict(doc, '--samples/--seed'))
    if args.batch < 1:
        raise ScenarioError(f'--batch must be >= 1, got {args.batch}')
    if args.dask is not None:
        from ccpr_ros.core.studies.cluster import parse_dask
        parse_dask(args.dask)  # refuse a malformed spec before anything runs
        if not (scenario.sweep or scenario.montecarlo):
            raise ScenarioError('--dask runs sweeps and Monte-Carlo: give a sweep: or '
                                'montecarlo: section or --sweep')
    rig = load_rig(args.params_file)
    scenario_rig(scenario, rig)  # validates the overrides before anything runs
    return scenario, rig


def output_dir(text: str) -> Path:
    """Create the output folder and prove it writable (before anything runs).

    :raises OutputError: naming the folder and why it cannot be used.
    """
    out = Path(text)
    if out.exists() and not out.is_dir():
        raise OutputError(f'--out {out} is a file, not a folder; give a folder to write to')
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise OutputError(f'--out {out}: cannot write there: {exc.strerror or exc}') from None
    return out


class _CsvStream:
    """Rows appended to a CSV file and flushed batch by batch."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = 0
        self._handle: Any = None
        self._writer: Any = None

    def write(self, rows: list[dict[str, Any]]) -> None:
        try:
            if self._writer is None:
                self._handle = self.path.open('w', newline='')
                self._writer = csv.DictWriter(self._handle, fieldnames=list(rows[0]))
                self._writer.writeheader()
            self._writer.writerows(rows)
            self._handle.flush()
        except OSError as exc:
            raise OutputError(f'cannot write {self.path}: {exc.strerror or exc}') from None
        self.rows += len(rows)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()


def _check_variants(scenario: Scenario, rig: Rig) -> None:
    """Every variant's rig, before the output folder is touched (a bad one is bad input)."""
    from tqdm import tqdm

    count, variants = scenario_variants(scenario, rig)
    with tqdm(total=count, unit='variant', desc='check', file=sys.stderr, leave=False,
              disable=count < 10_000) as bar:
        check_variants(scenario, rig, variants(), bar.update)


def _run_sweep(args: argparse.Namespace, scenario: Scenario, rig: Rig, out: Path) -> int:
    from tqdm import tqdm

    model = args.model or scenario.model
    count, variants = scenario_variants(scenario, rig)
    is_mc = scenario.montecarlo is not None
    what = (f'Monte-Carlo of {count} runs (seed {scenario.montecarlo.seed})' if is_mc
            else f'sweep of {count} variants ({", ".join(scenario.sweep)})')
    where = f'on Dask {args.dask}' if args.dask else 'on this machine'
    print(f'{what}, model {model}, {where}')
    stream = _CsvStream(out / ('montecarlo.csv' if is_mc else 'sweep.csv'))
    outcomes = montecarlo.outcome_table()
    start = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            client = None
            if args.dask:
                from ccpr_ros.core.studies.cluster import dask_client
                client = stack.enter_context(dask_client(args.dask, args.worker_memory))
            bar = stack.enter_context(tqdm(total=count, unit='run', desc=scenario.name,
                                           file=sys.stderr))
            for batch, rows in stream_sweep(scenario, rig, args.model, variants(), args.batch,
                                            client):
                stream.write([variant_row(scenario, v, r) for v, r in zip(batch, rows)])
                if is_mc:
                    for row in rows:
                        montecarlo.collect(outcomes, row)
                bar.update(len(batch))
    except KeyboardInterrupt:
        print(f'\ninterrupted: {stream.rows} of {count} rows are in {stream.path}',
              file=sys.stderr)
        return 130
    finally:
        stream.close()
    elapsed = time.perf_counter() - start
    print(f'{count} runs in {elapsed:.2f} s ({elapsed / count * 1e3:.2f} ms a run) '
          f'-> {stream.path}')
    if is_mc:
        mc = scenario.montecarlo
        table = montecarlo.percentiles(outcomes)
        text = montecarlo.format_percentiles(table, count, mc.seed)
        print(text)
        try:
            (out / 'montecarlo_summary.txt').write_text(text + '\n')
            if not args.no_figures:
                path = montecarlo.save_figure(outcomes, out / 'montecarlo.png',
                                              f'({scenario.name}, model {model})')
                print(f'wrote {path}')
        except OSError as exc:
            raise OutputError(f'cannot write to {out}: {exc.strerror or exc}') from None
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ccpr_scenario``; returns the process exit code."""
    args = _parser().parse_args(argv)
    try:
        scenario, rig = _prepare(args)
        if scenario.sweep or scenario.montecarlo:
            _check_variants(scenario, rig)
        out = output_dir(args.out)
    except CcprError as exc:
        print(f'ccpr_scenario: error: {exc}', file=sys.stderr)
        return 2
    try:
        if scenario.sweep or scenario.montecarlo:
            return _run_sweep(args, scenario, rig, out)
        return _run_one(args, scenario, rig, out)
    except CcprError as exc:
        print(f'ccpr_scenario: error: {exc}', file=sys.stderr)
        return 1


def _run_one(args: argparse.Namespace, scenario: Scenario, rig: Rig, out: Path) -> int:
    model = args.model or scenario.model
    start = time.perf_counter()
    result = run_scenario(scenario, scenario_rig(scenario, rig), args.model)
    elapsed = time.perf_counter() - start
    try:
        csv_path = report.write_csv(result.timeseries, out / 'timeseries.csv')
        figures = [] if args.no_figures else report.save_figures(
            result.timeseries, out, result.rig.motor.voltage_limit,
            title=f'({scenario.name}, model {model})')
    except OSError as exc:
        raise OutputError(f'cannot write to {out}: {exc.strerror or exc}') from None
    print(f'scenario {scenario.name}, model {model}: {scenario.duration} s simulated in '
          f'{elapsed:.3f} s')
    print(report.format_summary(result.summary))
    print(f'wrote {csv_path}' + ''.join(f', {p}' for p in figures))
    return 0


if __name__ == '__main__':
    sys.exit(main())
