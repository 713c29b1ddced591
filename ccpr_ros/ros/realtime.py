# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Real-time scheduling for the loop nodes (sim_plant, pd_controller, can_driver).

On a 2-core machine that also runs the trajectory generator, inverse kinematics and viewers, the
``joint_states`` -> ``motor_commands`` round trip waits behind whatever else is runnable. Under
SCHED_FIFO the loop's threads run as soon as their message arrives, as ros2_control's controller
manager does for its loop (priority 50). Every thread of the process is switched, the DDS
receive threads included (they deliver the samples); threads started later inherit the policy.
The loop threads sleep between samples, and Linux keeps 5 % of each core for other tasks
(``sched_rt_runtime_us``), so a runaway loop cannot lock the machine.
"""

from __future__ import annotations

import os


def thread_policies(pid: int | str = 'self') -> set[tuple[int, int]]:
    """The distinct ``(policy, priority)`` pairs of the threads of process ``pid``."""
    return {(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)
            for t in os.listdir(f'/proc/{pid}/task')}


def use_fifo(priority: int) -> tuple[bool, str]:
    """Put every thread of this process under SCHED_FIFO at ``priority`` (0: leave it).

    :returns: ``(ok, message)``; not ok when the OS refuses (no CAP_SYS_NICE and no rtprio
        limit for this user), then the scheduling is unchanged.
    """
    if priority == 0:
        return True, 'normal scheduling (realtime_priority 0)'
    param = os.sched_param(priority)
    try:
        threads = [int(tid) for tid in os.listdir('/proc/self/task')]
        for tid in threads:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
    except PermissionError:
        for tid in threads:  # back to one policy for all threads
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        return False, (f'SCHED_FIFO priority {priority} refused by the OS (needs CAP_SYS_NICE or '
                       f'"rtprio {priority}" in /etc/security/limits.conf): running with '
                       f'normal scheduling; set realtime_priority 0 to silence this')
    except (OSError, AttributeError) as exc:
        return False, f'SCHED_FIFO not available here ({exc}): running with normal scheduling'
    return True, f'SCHED_FIFO priority {priority} for {len(threads)} threads'
