# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Sweeps, Monte-Carlo and the workspace map on a real Dask LocalCluster of 2 worker processes
(loopback only): the same numbers as here, and a killed worker's batch is run again."""

import dataclasses
import operator
import os
from pathlib import Path
import signal

import numpy as np
import pytest

from ccpr_ros.core.model import workspace
from ccpr_ros.core.studies.cluster import dask_client, map_batches, parse_dask
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ClusterError
from ccpr_ros.core.studies.scenario import (apply_sets, load_scenario, run_sweep, stream_sweep,
                                            variant_row)
from ccpr_ros.tools.scenario import main as scenario_main
from tests import REPO_ROOT  # noqa: E402

pytest.importorskip('distributed')

SCENARIOS = REPO_ROOT / 'config' / 'scenarios'


@pytest.fixture(scope='module')
def rig():
    return load_rig()


@pytest.fixture(scope='module')
def sweep_scenario():
    base = apply_sets(load_scenario(SCENARIOS / 'paper.yaml'), ['scenario.duration=1.0'])
    return dataclasses.replace(base, sweep={'carrier.mass': [3.0, 5.0, 8.0],
                                            'control.kp': [400.0, 600.0, 900.0, 1200.0]})


def _assert_rows_equal(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for key in ra:
            va, vb = ra[key], rb[key]
            if isinstance(va, float) and np.isnan(va):
                assert np.isnan(vb), key
            else:
                assert va == pytest.approx(vb, rel=1e-12, abs=1e-12), key


def test_sweep_on_a_local_cluster_equals_the_local_run(rig, sweep_scenario):
    local = run_sweep(sweep_scenario, rig, chunk=5)
    with dask_client('local:2') as client:
        assert len(client.nthreads()) == 2
        remote = run_sweep(sweep_scenario, rig, chunk=5, client=client)
        # Monte-Carlo too: the samples are drawn on the client from the seed.
        mc = load_scenario(SCENARIOS / 'paper_montecarlo.yaml')
        mc = apply_sets(mc, ['scenario.duration=0.5'])
        mc = dataclasses.replace(mc, montecarlo=dataclasses.replace(mc.montecarlo, samples=12))
        mc_remote = run_sweep(mc, rig, chunk=4, client=client)
        # The workspace map in slabs on the workers.
        x, y, z = workspace.grid_axes(rig, 0.1)
        wind = workspace.parse_disturbance('wind', rig)
        f_remote, m_remote = workspace.feasibility_map(rig, x, y, z, wind, client, slab=7)
    assert [r['variant'] for r in remote] == list(range(12))
    assert len({r['cartesian_error_max'] for r in local}) == 12  # the variants differ
    _assert_rows_equal(local, remote)
    _assert_rows_equal(run_sweep(mc, rig, chunk=5), mc_remote)
    f_local, m_local = workspace.feasibility_map(rig, x, y, z, wind)
    np.testing.assert_array_equal(f_local, f_remote)
    np.testing.assert_array_equal(m_local, m_remote)


def test_a_killed_workers_batch_is_run_again(rig, sweep_scenario):
    # 4 s runs, 12 a batch: a batch takes about 0.1 s on one worker thread, far longer than
    # the few ms from reading the scheduler's processing list to the kill.
    scenario = dataclasses.replace(apply_sets(sweep_scenario, ['scenario.duration=4.0']), sweep={
        'carrier.mass': [3.0 + 0.125 * i for i in range(48)]})
    local = run_sweep(scenario, rig, chunk=12)
    rows, killed = [], None
    with dask_client('local:2') as client:
        for batch, batch_rows in stream_sweep(scenario, rig, None, None, 12, client):
            rows.extend(variant_row(scenario, v, r) for v, r in zip(batch, batch_rows))
            if killed is None:
                # Mid-sweep: SIGKILL a worker process while it runs a batch.
                address, keys = next((a, k) for a, k in client.processing().items() if k)
                pid = client.run(os.getpid, workers=[address])[address]
                os.kill(pid, signal.SIGKILL)
                killed = list(keys)
        stories = {key: client.run_on_scheduler(
            lambda dask_scheduler, key=key: dask_scheduler.story(key)) for key in killed}
    assert killed
    for key, story in stories.items():
        moves = [(event[1], event[2], event[4]) for event in story]
        lost = [i for i, (start, end, why) in enumerate(moves)
                if start in ('processing', 'memory') and end == 'released'
                and why.startswith(('handle-worker-cleanup', 'remove-worker'))]
        assert lost, (key, moves)  # the scheduler saw the worker die while it held the batch
        assert ('processing', 'memory') in [(s, e) for s, e, _ in moves[lost[0]:]], moves
    _assert_rows_equal(local, sorted(rows, key=lambda r: r['variant']))


def test_the_cli_streams_a_sweep_from_the_cluster_into_its_csv(tmp_path, capsys):
    out = tmp_path / 'sweep'
    assert scenario_main([str(SCENARIOS / 'paper_sweep.yaml'), '--set', 'scenario.duration=0.2',
                          '--dask', 'local:2', '--batch', '7', '--out', str(out)]) == 0
    lines = (out / 'sweep.csv').read_text().splitlines()
    assert lines[0].startswith('variant,carrier.mass,motor.voltage_limit,control.kp,')
    assert sorted(int(line.split(',')[0]) for line in lines[1:]) == list(range(48))
    assert 'on Dask local:2' in capsys.readouterr().out


def test_bad_cluster_arguments_are_refused(tmp_path, capsys):
    for spec, words in (('local:0', 'N must be in [1, 256]'), ('lan', "expected 'local:N'"),
                        ('tcp://127.0.0.1:1', 'cannot reach a Dask scheduler')):
        with pytest.raises(ClusterError, match=words.replace('[', r'\[').replace(']', r'\]')):
            if spec.startswith('tcp'):
                with dask_client(spec, timeout=1.0):
                    pass
            else:
                parse_dask(spec)
    assert scenario_main([str(SCENARIOS / 'paper.yaml'), '--dask', 'local:2',
                          '--out', str(tmp_path / 'o')]) == 2
    assert '--dask runs sweeps and Monte-Carlo' in capsys.readouterr().err


def test_map_batches_names_the_batch_a_worker_failed_on(rig):
    with dask_client('local:1') as client:
        # fn(first, batch) = first / batch: the batch from variant 2 divides by zero.
        with pytest.raises(ClusterError, match=r'batch from variant 2 failed on the cluster: '
                                               r'ZeroDivisionError'):
            list(map_batches(client, operator.truediv, (), iter([(4, 2.0), (2, 0.0)])))


def test_many_sweeps_one_after_another_on_one_client(rig, sweep_scenario):
    # Each sweep scatters the same rig again while the last sweep's copy is being released:
    # with content-hashed keys that raced ("lost dependencies", or a scatter that never
    # returned) within 40 sweeps; every sweep must come back whole.
    scenario = dataclasses.replace(apply_sets(sweep_scenario, ['scenario.duration=0.1']),
                                   sweep={'carrier.mass': [4.0, 5.0]})
    with dask_client('local:2') as client:
        for _ in range(40):
            rows = run_sweep(scenario, rig, chunk=1, client=client)
            assert [r['variant'] for r in rows] == [0, 1]
