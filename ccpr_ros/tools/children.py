# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Child processes that never outlive their parent (``ccpr_bringup``, ``ccpr_demo``).

A parent that is stopped (SIGINT, SIGTERM, SIGHUP) stops its children itself, in order. A parent
that is killed outright (SIGKILL, a crash, the OOM killer) cannot, so every child asks the kernel
for a parent-death signal: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``, set between fork and exec. The
kernel then sends SIGTERM the moment the parent dies, and every ccpr process treats SIGTERM like
Ctrl-C (the plant or driver stops its motors on the way out). It needs nothing from the child
(it also covers a child still importing Python, for which SIGTERM is simply fatal) and survives
exec. Two rules make it exact: a child forked just after the parent died would never get the
signal, so the child checks after the prctl that its parent is still the process that forked
it, and exits otherwise; and the signal follows the *thread* that forked, so children are
spawned from the main thread.

Each child runs in a session of its own, so a terminal's Ctrl-C or hang-up reaches only the
parent, which then stops the children in its own order.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import threading
import time
from typing import Callable, Iterable, Sequence

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_POLL = 0.05  # [s]
# Loaded before any fork: the child only calls it (no dlopen between fork and exec).
_prctl = ctypes.CDLL(None, use_errno=True).prctl


def _die_with(parent: int) -> Callable[[], None]:
    def preexec() -> None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the prctl: nobody will signal us
            os._exit(1)
    return preexec


def spawn(command: Sequence[str], **popen_kwargs) -> subprocess.Popen:
    """``Popen(command)`` in a session of its own, SIGTERMed by the kernel when we die."""
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError('spawn children from the main thread: the parent-death signal '
                           'follows the thread that forked')
    return subprocess.Popen(list(command), start_new_session=True,
                            preexec_fn=_die_with(os.getpid()), **popen_kwargs)


class StopRequest:
    """SIGINT, SIGTERM and SIGHUP only note that a stop was asked for (``with`` block).

    The owner looks at :attr:`signal_name` between its steps, so a signal never lands in the
    middle of a ``Popen`` (a child forked but not yet known would escape the stop).
    """

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, object] = {}

    def _note(self, signum, frame) -> None:
        self.signal_name = self.signal_name or signal.Signals(signum).name

    def __enter__(self) -> 'StopRequest':
        self._previous = {s: signal.signal(s, self._note) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def sleep(self, seconds: float) -> None:
        """Sleep, returning early once a stop is asked for."""
        end = time.monotonic() + seconds
        while self.signal_name is None and time.monotonic() < end:
            time.sleep(min(_POLL, max(end - time.monotonic(), 0.0)))


def memory_file(name: str, text: str) -> int:
    """An anonymous in-memory file (``memfd``) holding ``text``: nothing on disk to leave behind,
    however its users end. A child given the descriptor (``pass_fds``) opens it as
    ``/proc/self/fd/<fd>``, as rcl does a ``--params-file``."""
    fd = os.memfd_create(name)
    os.write(fd, text.encode())
    return fd


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(process.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_one(process: subprocess.Popen, sig: int, grace: float) -> bool:
    """Send ``sig`` to the process group of ``process``; SIGKILL the group after ``grace``.

    :returns: whether it stopped within the grace time (else it was killed).
    """
    if process.poll() is None:
        _signal_group(process, sig)
        try:
            process.wait(timeout=grace)
            return True
        except subprocess.TimeoutExpired:
            pass
        _signal_group(process, signal.SIGKILL)
        process.wait(timeout=grace)
        return False
    _signal_group(process, signal.SIGKILL)  # the leader is gone; its group may not be
    return True


def stop_in_order(processes: Iterable[tuple[str, subprocess.Popen]], sig: int, grace: float,
                  say: Callable[[str], None] | None = None) -> dict[str, int]:
    """Stop each process in turn (the next only once the previous one is gone); return the
    exit codes by name. Further stop signals are ignored meanwhile, so a second Ctrl-C cannot
    cut the sequence short."""
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in STOP_SIGNALS} \
        if threading.current_thread() is threading.main_thread() else {}
    codes = {}
    try:
        for name, process in processes:
            if not stop_one(process, sig, grace) and say is not None:
                say(f'{name} did not stop within {grace:.0f} s of {signal.Signals(sig).name}; '
                    f'killed')
            codes[name] = process.returncode
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return codes
