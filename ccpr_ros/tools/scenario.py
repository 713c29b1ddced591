# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``ccpr_scenario``: run a scenario YAML headless (no ROS) and write CSV, figures and a summary.

Examples::

    ccpr_scenario config/scenarios/paper.yaml --out out/paper
    ccpr_scenario config/scenarios/paper.yaml --model elastic --set carrier.mass=10.0
    ccpr_scenario config/scenarios/paper_sweep.yaml --out out/sweep
    ccpr_scenario config/scenarios/paper.yaml --sweep carrier.mass=2,5,10 --sweep control.kp=300,600
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
from pathlib import Path
import sys
import time

from ccpr_ros.core import report
from ccpr_ros.core.config import load_rig
from ccpr_ros.core.errors import CcprError
from ccpr_ros.core.scenario import (apply_sets, load_scenario, MODELS, run_scenario, run_sweep,
                                    Scenario, scenario_rig, sweep_key_values)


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
    parser.add_argument('--params-file', help='rig parameter file (default: the shipped ccpr.yaml)')
    parser.add_argument('--out', default='out/scenario', help='output folder (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    return parser


def _prepare(args: argparse.Namespace) -> tuple[Scenario, object]:
    scenario = apply_sets(load_scenario(args.scenario), args.sets)
    if args.sweeps:
        sweep = dict(sweep_key_values(s) for s in args.sweeps)
        scenario = dataclasses.replace(scenario, sweep=sweep, sweep_mode='grid')
    rig = load_rig(args.params_file)
    scenario_rig(scenario, rig)  # validates the overrides before anything runs
    return scenario, rig


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ccpr_scenario``; returns the process exit code."""
    args = _parser().parse_args(argv)
    try:
        scenario, rig = _prepare(args)
    except CcprError as exc:
        print(f'ccpr_scenario: error: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = args.model or scenario.model
    if scenario.sweep:
        variants = len(scenario.variants())
        print(f'sweep of {variants} variants ({", ".join(scenario.sweep)}), model {model}')
        from tqdm import tqdm
        start = time.perf_counter()
        with tqdm(total=variants, unit='run', desc='sweep', file=sys.stderr) as bar:
            rows = run_sweep(scenario, rig, args.model, progress=bar.update)
        elapsed = time.perf_counter() - start
        path = out / 'sweep.csv'
        with path.open('w', newline='') as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f'{variants} variants in {elapsed:.2f} s -> {path}')
        return 0
    start = time.perf_counter()
    result = run_scenario(scenario, scenario_rig(scenario, rig), args.model)
    elapsed = time.perf_counter() - start
    csv_path = report.write_csv(result.timeseries, out / 'timeseries.csv')
    figures = [] if args.no_figures else report.save_figures(
        result.timeseries, out, result.rig.motor.voltage_limit,
        title=f'({scenario.name}, model {model})')
    print(f'scenario {scenario.name}, model {model}: {scenario.duration} s simulated in '
          f'{elapsed:.3f} s')
    print(report.format_summary(result.summary))
    print(f'wrote {csv_path}' + ''.join(f', {p}' for p in figures))
    return 0


if __name__ == '__main__':
    sys.exit(main())
