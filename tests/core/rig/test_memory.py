# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ros.core.rig.memory: warm_up gives back LLVM's pages, and the plant steps the same after.

Runs in a child process: what a fresh node process has touched is what is measured.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

_CHILD = textwrap.dedent('''
    import json
    import numpy as np
    from ccpr_ros.core.rig import memory
    from ccpr_ros.core.model import plants
    from ccpr_ros.core.rig.config import load_rig

    def llvm_rss():  # [MB] resident in libllvmlite's read-only mappings
        return sum(m.get('Rss', 0) for m in memory._mappings()
                   if 'libllvmlite' in m['path'] and 'w' not in m['perms']) / 1024

    def status(key):
        for line in open('/proc/self/status'):
            if line.startswith(key):
                return int(line.split()[1]) / 1024

    rig = load_rig()
    plant = plants.make_plant('elastic', rig)
    hold = plant.reset(np.array([1.5, 0.6, -0.6]))  # the voltage that holds it there
    plant.step(hold + 1.0, 0.1)
    before_theta = plant.state.theta.copy()
    touched, rss_before = llvm_rss(), status('VmRSS')
    plants.warm_up('elastic', rig)  # steps a plant of its own, then releases
    left, rss_after = llvm_rss(), status('VmRSS')
    released = memory.release_library_pages('libllvmlite')  # nothing left to give
    plant.reset(np.array([1.5, 0.6, -0.6]))
    plant.step(hold + 1.0, 0.1)
    print(json.dumps({'touched': touched, 'released': released, 'left': left,
                      'rss_drop': rss_before - rss_after,
                      'same': bool(np.array_equal(plant.state.theta, before_theta))}))
''')


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='needs /proc and madvise')
def test_release_gives_back_llvm_pages_and_the_plant_steps_the_same():
    out = subprocess.run([sys.executable, '-c', _CHILD], capture_output=True, text=True,
                         timeout=120, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['touched'] > 30.0, result  # loading the kernels touches most of LLVM's code
    assert result['left'] < 3.0, result
    assert result['released'] < 3.0, result
    assert result['rss_drop'] > 25.0, result  # the process's own resident set goes down
    assert result['same'], 'the kernels must run unchanged once the pages are gone'
