# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The issue's tracking benchmark as a test: a subject circling at 0.25 m/s (radius 0.25 m,
goals at 20 Hz) through the REAL-TIME sim graph, elastic model, no wind: p95 carrier-subject
distance <= 10 mm, carrier speed within +-40 % of the subject's, the reference within the
planner's limits, the carrier within the supervisor's, no trip.

Its outcome depends on the host's load (a starved reference chain pauses the plan: see
doc/performance.md), so it is marked ``realtime`` and deselected by default; run it on a quiet
host with ``pytest -m realtime tests/integration/test_realtime_tracking.py``. The figures come from
``scripts/bench_tracking.py``, which prints them.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from tests import REPO_ROOT  # noqa: E402

pytest.importorskip('rclpy')

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.realtime]

SCRIPT = REPO_ROOT / 'scripts' / 'bench_tracking.py'


def test_a_circling_subject_is_tracked_through_the_real_time_graph():
    spec = importlib.util.spec_from_file_location('bench_tracking', SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.measure(12.0, 2.0, quiet=True)
    print(bench.report(result))
    failed = [f'{name}: {value}' for name, ok, value in bench.verdicts(result) if not ok]
    assert not failed, failed
