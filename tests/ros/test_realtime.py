# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ros.ros.realtime: SCHED_FIFO for every thread of a loop node's process, or a clear refusal.

Each case runs in a child process: the test process itself must keep normal scheduling.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import textwrap

import pytest

from ccpr_ros.ros.realtime import use_fifo

_CHILD = textwrap.dedent('''
    import json, os, resource, sys, threading, time
    from ccpr_ros.ros.realtime import use_fifo
    stop = threading.Event()
    before = threading.Thread(target=stop.wait)  # a thread that exists before the switch
    before.start()
    if sys.argv[2] == 'drop':  # no privilege: no CAP_SYS_NICE (not root) and no rtprio limit
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        os.setuid(65534)
    ok, message = use_fifo(int(sys.argv[1]))
    after = threading.Thread(target=stop.wait)  # started after: must inherit the policy
    after.start()
    time.sleep(0.05)
    policies = {int(t): [os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority]
                for t in os.listdir('/proc/self/task')}
    stop.set()
    print(json.dumps({'ok': ok, 'message': message, 'policies': list(policies.values())}))
''')


def _child(priority: int, mode: str = 'keep') -> dict:
    result = subprocess.run([sys.executable, '-c', _CHILD, str(priority), mode],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def _may_use_fifo(priority: int) -> bool:
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or soft >= priority


def test_priority_zero_changes_nothing():
    assert use_fifo(0) == (True, 'normal scheduling (realtime_priority 0)')
    out = _child(0)
    assert out['ok'] and all(p == [os.SCHED_OTHER, 0] for p in out['policies'])


@pytest.mark.skipif(not _may_use_fifo(50), reason='this user may not use SCHED_FIFO 50 '
                    '(not root, RLIMIT_RTPRIO below 50)')
def test_every_thread_runs_fifo_and_new_threads_inherit_it():
    out = _child(50)
    assert out['ok'], out['message']
    assert 'SCHED_FIFO priority 50' in out['message']
    # main thread, the thread from before and the one started after (3 or more)
    assert len(out['policies']) >= 3
    assert all(p == [os.SCHED_FIFO, 50] for p in out['policies']), out['policies']


@pytest.mark.skipif(os.geteuid() != 0, reason='dropping the privilege needs root')
def test_refusal_is_reported_and_leaves_normal_scheduling():
    out = _child(50, 'drop')
    assert not out['ok']
    assert 'refused' in out['message'] and 'CAP_SYS_NICE' in out['message']
    assert 'realtime_priority 0' in out['message']  # how to silence it
    assert all(p == [os.SCHED_OTHER, 0] for p in out['policies']), out['policies']
