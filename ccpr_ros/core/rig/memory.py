# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Give back the resident memory a process touched only to start.

numba loads its kernels through LLVM: loading them, and compiling numba's runtime helpers,
touches tens of megabytes of libllvmlite's code and read-only data (doc/performance.md, "Costs in
the code"). After that the kernels run as
machine code of their own and LLVM is not entered again (unless a new signature has to be
compiled). Those pages stay mapped and count in the process's resident set until the kernel
reclaims them under memory pressure. ``MADV_DONTNEED`` on the read-only, never-written,
file-backed mappings of that library unmaps them now: they stay in the page cache, and fault
back in from the file if LLVM runs again. Nothing written is touched; peak memory is unchanged.
"""

from __future__ import annotations

import ctypes
import sys

_MADV_DONTNEED = 4
_KB = 1024


def _mappings(smaps: str = '/proc/self/smaps') -> list[dict]:
    """Each mapping of this process: address range, permissions, path and its smaps counters."""
    mappings: list[dict] = []
    with open(smaps) as lines:
        for line in lines:
            fields = line.split(None, 5)
            if len(fields) >= 5 and '-' in fields[0] and ':' in fields[3]:  # a mapping's header
                start, end = (int(a, 16) for a in fields[0].split('-'))
                mappings.append({'start': start, 'end': end, 'perms': fields[1],
                                 'path': fields[5].strip() if len(fields) > 5 else ''})
            elif mappings and line.rstrip().endswith(' kB'):
                key, value = line.split(':', 1)
                mappings[-1][key] = int(value.split()[0])
    return mappings


def release_library_pages(library: str = 'libllvmlite') -> float:
    """Unmap the clean read-only pages of the shared libraries whose path contains ``library``.

    Call it once a process has loaded what it needs from them (e.g. after
    :func:`ccpr_ros.core.model.plants.warm_up`).

    :returns: the resident memory released [MB]; 0 on systems without ``/proc`` and ``madvise``.
    """
    if not sys.platform.startswith('linux'):
        return 0.0
    libc = ctypes.CDLL(None, use_errno=True)
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    released = 0
    for m in _mappings():
        clean = (m.get('Anonymous', 1) == 0 and m.get('Private_Dirty', 1) == 0
                 and m.get('Locked', 0) == 0)
        if library in m['path'] and 'w' not in m['perms'] and clean \
                and libc.madvise(m['start'], m['end'] - m['start'], _MADV_DONTNEED) == 0:
            released += m.get('Rss', 0)
    return released / _KB
