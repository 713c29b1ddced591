# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""scripts/soak_intruders.py in small: three runs, a rogue publisher on each of the first three
internal topics, the summary and the exit code.

The rogues publish for 2.5-3 s here, long enough for DDS to tell every subscriber the rogue's
node name on a loaded host; the soak's default (0.3-2 s) also sends rogues that are gone
before that, which doc/safety.md ("Rogue publishers: the soak") reports.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from tests import REPO_ROOT  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_three_rogue_publishers_are_ignored_and_named(tmp_path):
    out = tmp_path / 'soak'
    done = subprocess.run(
        [sys.executable, str(Path(REPO_ROOT) / 'scripts' / 'soak_intruders.py'), '--runs', '3',
         '--duration', '2.5', '3', '--out', str(out)],
        capture_output=True, text=True, timeout=900, env=dict(os.environ), cwd=REPO_ROOT)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    rows = json.loads((out / 'soak_intruders.json').read_text())['runs']
    assert [row['topic'] for row in rows] == ['carrier_position', 'joint_states',
                                              'cable_states']
    for row in rows:
        assert row['breaches'] == 0 and row['over'] == 0 and row['recovered'], row
        assert row['named by'] and row['sent'] > 10, row
        assert row['samples'] > 100, row
    assert '3 runs in ' in done.stdout and '0 envelope breaches' in done.stdout
    assert '0 intruders not named' in done.stdout
    table = done.stdout.split('max dev [mm]')[1]
    assert table.split('\n')[1].split()[:3] == ['carrier_position', '1', '0']
