# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The wrench-feasible workspace: where in the box four bounded tensions hold the carrier.

A grid point is feasible when, for every force of a disturbance set, rope tensions within
``[rope.tension_min, rope.tension_max]`` hold the carrier at rest there:
``W(p) T = m g e_z - F_ext`` (:mod:`ccpr_ros.core.model.statics`, closed form). The disturbance sets:

* ``none``: gravity only;
* ``constant:FX,FY,FZ``: one constant force ON the carrier [N];
* ``wind``: the configured wind (``disturbance.wind.*``, used whether or not ``enabled``) along
  its axis with every amplitude from its most negative to its most positive value (the paper's
  200 sin(4 pi t) + 100 sin(8 pi t) N: -259.8 .. +259.8 N along x). Checking the segment's two
  ends is exact (:func:`ccpr_ros.core.model.statics.wrench_feasibility` says why).

The map is computed column by column in a compiled kernel (numba ``prange`` over the (x, y)
columns, no temporaries: memory is the map itself, 5 bytes a point), or in slabs of x on a Dask
cluster (:func:`feasibility_map` with a client).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

from numba import njit, prange
import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.model.disturbance import Wind
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.model.statics import point_feasibility

#: Largest grid accepted (the map takes 5 bytes a point: 1.25 GB).
MAX_POINTS = 250_000_000
DISTURBANCE_FORMS = 'none, constant:FX,FY,FZ (a force on the carrier [N]) or wind'
_WIND_SAMPLES_PER_PERIOD = 20_000


@dataclasses.dataclass(frozen=True)
class DisturbanceSet:
    """External forces on the carrier to hold against: the extreme points of a convex set."""

    name: str
    description: str
    forces: np.ndarray  # (M, 3) [N], forces ON the carrier


def wind_extremes(rig: Rig) -> tuple[float, float]:
    """Least and greatest value of the configured wind's magnitude along its axis [N].

    Sampled over the longest period of its sines (and at least 1 s) at 20,000 samples a period
    of its fastest one: the paper's wind gives -259.81 and +259.81 N (exact: +-259.8076).
    """
    d = rig.disturbance
    wind = Wind(d.amplitudes, d.frequencies, d.phases, d.axis, enabled=True)
    if wind.amplitudes.size == 0:
        return 0.0, 0.0
    freqs = wind.frequencies[wind.frequencies > 0]
    if freqs.size == 0:
        value = float(wind.magnitude(0.0))
        return min(value, 0.0), max(value, 0.0)
    span = max(1.0, 1.0 / float(freqs.min()))
    t = np.linspace(0.0, span, int(span * float(freqs.max()) * _WIND_SAMPLES_PER_PERIOD) + 1)
    values = wind.magnitude(t)
    return float(values.min()), float(values.max())


def parse_disturbance(text: str, rig: Rig) -> DisturbanceSet:
    """A ``--disturbance`` argument as a set of forces on the carrier.

    :raises ConfigError: naming the argument and the valid forms.
    """
    if text == 'none':
        return DisturbanceSet('none', 'gravity only', np.zeros((1, 3)))
    if text == 'wind':
        low, high = wind_extremes(rig)
        axis = np.asarray(rig.disturbance.axis, dtype=float)
        return DisturbanceSet(
            'wind', f'wind along {axis.tolist()} from {low:.1f} to {high:.1f} N',
            np.stack([low * axis, high * axis]))
    match = re.fullmatch(r'constant:([^,]+),([^,]+),([^,]+)', text)
    if match:
        try:
            force = np.array([float(v) for v in match.groups()])
        except ValueError:
            force = np.array([np.nan])
        if force.size == 3 and np.all(np.isfinite(force)):
            return DisturbanceSet('constant', f'constant force {force.tolist()} N', force[None])
    raise ConfigError(f'--disturbance {text!r}: expected {DISTURBANCE_FORMS}')


def rope_forces(rig: Rig, disturbance: DisturbanceSet) -> np.ndarray:
    """The forces the ropes must exert to hold the carrier at rest: ``m g e_z - F_ext`` (M, 3)."""
    gravity = np.array([0.0, 0.0, rig.carrier_mass * rig.gravity])
    return np.ascontiguousarray(gravity - disturbance.forces)


def grid_axes(rig: Rig, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid axes over the box, walls included: x in [0, a], y in [0, b], z in [-c, 0] [m].

    :raises ConfigError: for a resolution that is not positive, larger than the box, or that
        would make more than :data:`MAX_POINTS` points.
    """
    box = np.asarray(rig.box, dtype=float)
    if not np.isfinite(resolution) or resolution <= 0 or resolution > box.min():
        raise ConfigError(f'--resolution must be in (0, {box.min():g}] m (the box is '
                          f'{box.tolist()} m), got {resolution}')
    counts = np.floor(box / resolution + 1e-9).astype(int) + 1
    total = int(np.prod(counts.astype(float)))
    if total > MAX_POINTS:
        raise ConfigError(f'--resolution {resolution} m makes {total:,} points over the box '
                          f'{box.tolist()} m, over the limit of {MAX_POINTS:,}; use a coarser '
                          'resolution')
    x, y = (np.arange(c) * resolution for c in counts[:2])
    return x, y, -np.arange(counts[2])[::-1] * resolution


@njit(cache=True, error_model='numpy', parallel=True)
def _map_kernel(x, y, z, forces, anchors, t_lo, t_hi, feasible, margin):
    ny = y.shape[0]
    for column in prange(x.shape[0] * ny):
        i = column // ny
        j = column % ny
        t0 = np.empty(4)
        n = np.empty(4)
        for k in range(z.shape[0]):
            feasible[i, j, k], margin[i, j, k] = point_feasibility(
                x[i], y[j], z[k], forces, anchors, t_lo, t_hi, t0, n)


def map_slab(rig: Rig, x: np.ndarray, y: np.ndarray, z: np.ndarray, forces: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """``feasible`` (bool) and ``margin`` [N] (float32) on the grid ``x`` x ``y`` x ``z``."""
    feasible = np.empty((x.size, y.size, z.size), dtype=np.bool_)
    margin = np.empty((x.size, y.size, z.size), dtype=np.float32)
    _map_kernel(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float),
                np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(forces, dtype=float),
                np.ascontiguousarray(rig.anchors, dtype=float), rig.rope.tension_min,
                rig.rope.tension_max, feasible, margin)
    return feasible, margin


def _slab_task(rig: Rig, y: np.ndarray, z: np.ndarray, forces: np.ndarray, first: int,
               xs: list[float]) -> tuple[int, np.ndarray, np.ndarray]:
    return (first, *map_slab(rig, np.asarray(xs), y, z, forces))


def feasibility_map(rig: Rig, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                    disturbance: DisturbanceSet, client: Any = None, slab: int = 8
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The map on the grid: here (all cores), or in slabs of ``slab`` x values on a Dask
    cluster (each worker maps its slab with the same kernel; the result is the same)."""
    forces = rope_forces(rig, disturbance)
    if client is None:
        return map_slab(rig, x, y, z, forces)
    from ccpr_ros.core.studies.cluster import map_batches
    feasible = np.empty((x.size, y.size, z.size), dtype=np.bool_)
    margin = np.empty((x.size, y.size, z.size), dtype=np.float32)
    slabs = ((i, list(x[i:i + slab])) for i in range(0, x.size, slab))
    for xs, (first, f_slab, m_slab) in map_batches(client, _slab_task, (rig, y, z, forces),
                                                   slabs):
        feasible[first:first + len(xs)] = f_slab
        margin[first:first + len(xs)] = m_slab
    return feasible, margin


def surface(feasible: np.ndarray) -> np.ndarray:
    """Feasible points with an infeasible (or no) neighbour along x, y or z: the map's shell."""
    inner = feasible.copy()
    for axis in range(3):
        for shift in (1, -1):
            neighbour = np.roll(feasible, shift, axis=axis)
            edge = [slice(None)] * 3
            edge[axis] = 0 if shift == 1 else -1
            neighbour[tuple(edge)] = False
            inner &= neighbour
    return feasible & ~inner
