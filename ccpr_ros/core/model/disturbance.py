# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""External force on the carrier: the paper's wind (a sum of sines) or a recorded time series.

The paper's disturbance (section III) is ``P_p = [200 sin(4 pi t) + 100 sin(8 pi t), 0, 0]`` N,
configured as amplitudes, frequencies [Hz] and phases along a unit axis
(``disturbance.wind.*``). A CSV file (``disturbance.csv``, columns ``t,fx,fy,fz``) replaces it
when set.

The force is a force ON the carrier in both plant models (and on the ``disturbance`` topic).
The paper adds ``P_p`` to the force the ropes must supply, ``F = m (p_dd + a_cc) + P_p`` (eq. 5),
so its wind is the force ``-P_p`` on the carrier: ``config/ccpr.yaml`` sets the axis to -x
(see :mod:`ccpr_ros.core.model.plants` and doc/model.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ccpr_ros.core.rig.config import Rig
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.rig.files import MAX_CSV_BYTES, read_text_file


class Disturbance:
    """A force on the carrier as a function of time [N]."""

    def force(self, t: float | np.ndarray) -> np.ndarray:
        """Force at time(s) ``t`` [s], shape ``np.shape(t) + (3,)`` [N]."""
        raise NotImplementedError

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        return self.force(t)

    def sample_half_steps(self, t0: float, step: float, n_steps: int) -> np.ndarray:
        """The force on the RK4 half-step grid ``t0 + j step / 2``, ``j = 0 .. 2 n_steps``.

        This is the array the compiled integrators read (shape ``(2 n_steps + 1, 3)``): step n
        uses rows 2n, 2n + 1, 2n + 2 for its start, middle and end.
        """
        return half_step_grid(self, t0, step, n_steps)


def half_step_grid(force_at, t0: float, step: float, n_steps: int) -> np.ndarray:
    """Sample ``force_at`` (a :class:`Disturbance`, a callable t -> (3,) or vectorised
    t (n,) -> (n, 3), or a constant (3,)) on the half-step grid, shape ``(2 n_steps + 1, 3)``."""
    rows = 2 * n_steps + 1
    if force_at is None:
        return np.zeros((rows, 3))
    if isinstance(force_at, np.ndarray) and force_at.shape == (3,):
        return np.repeat(force_at.astype(float)[None], rows, axis=0)
    t = t0 + 0.5 * step * np.arange(rows)
    if isinstance(force_at, Disturbance):
        return np.ascontiguousarray(force_at.force(t), dtype=float)
    if callable(force_at):
        try:
            values = np.asarray(force_at(t), dtype=float)
            if values.shape == (t.size, 3):
                return np.ascontiguousarray(values)
        except (TypeError, ValueError):
            pass
        return np.array([np.asarray(force_at(ti), dtype=float).reshape(3) for ti in t])
    value = np.asarray(force_at, dtype=float)
    if value.shape != (3,):
        raise ConfigError(f'an external force must be a (3,) array or a callable, got shape '
                          f'{value.shape}')
    return np.broadcast_to(value, (t.size, 3)).copy()


@dataclasses.dataclass(frozen=True)
class Wind(Disturbance):
    """Sum of sines along a unit axis: ``sum_k a_k sin(2 pi f_k t + phi_k) * axis`` [N].

    :ivar enabled: when False the force is zero (the configured sines are kept).
    """

    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    axis: np.ndarray
    enabled: bool = True

    @classmethod
    def from_rig(cls, rig: Rig) -> Wind:
        """The configured wind (``disturbance.wind.*``); zero when ``enabled`` is false."""
        d = rig.disturbance
        return cls(amplitudes=np.asarray(d.amplitudes, dtype=float),
                   frequencies=np.asarray(d.frequencies, dtype=float),
                   phases=np.asarray(d.phases, dtype=float),
                   axis=np.asarray(d.axis, dtype=float), enabled=bool(d.wind_enabled))

    def magnitude(self, t: float | np.ndarray) -> np.ndarray:
        """Signed magnitude along the axis [N], shape ``np.shape(t)``."""
        t = np.asarray(t, dtype=float)
        if not self.enabled or self.amplitudes.size == 0:
            return np.zeros(t.shape)
        arg = 2.0 * np.pi * self.frequencies * t[..., None] + self.phases
        return np.sum(self.amplitudes * np.sin(arg), axis=-1)

    def force(self, t: float | np.ndarray) -> np.ndarray:
        return self.magnitude(t)[..., None] * self.axis


@dataclasses.dataclass(frozen=True)
class CsvDisturbance(Disturbance):
    """A recorded force time series, linearly interpolated and held outside its range.

    :ivar t: sample times [s], strictly increasing, shape (n,).
    :ivar values: forces [N], shape (n, 3).
    """

    t: np.ndarray
    values: np.ndarray
    path: str = ''

    @classmethod
    def from_file(cls, path: str | Path) -> CsvDisturbance:
        """Read ``t,fx,fy,fz`` rows (comma separated, one header line allowed, ``#`` comments
        and blank lines skipped).

        :raises ConfigError: naming the file and the line that is bad.
        """
        path = Path(path)
        lines = read_text_file(path, 'disturbance file', MAX_CSV_BYTES).splitlines()
        rows: list[list[float]] = []
        first = True
        for number, line in enumerate(lines, start=1):
            text = line.split('#', 1)[0].strip()
            if not text:
                continue
            cells = [c.strip() for c in text.split(',')]
            try:
                numbers = [float(c) for c in cells]
            except ValueError:
                if first:  # a header line such as "t,fx,fy,fz"
                    first = False
                    continue
                raise ConfigError(f'{path}:{number}: expected 4 numbers t,fx,fy,fz, got '
                                  f'{line.strip()!r}') from None
            first = False
            if len(numbers) != 4:
                raise ConfigError(f'{path}:{number}: expected 4 columns t,fx,fy,fz, got '
                                  f'{len(numbers)}: {line.strip()!r}')
            if not all(np.isfinite(numbers)):
                raise ConfigError(f'{path}:{number}: values must be finite, got '
                                  f'{line.strip()!r}')
            if rows and numbers[0] <= rows[-1][0]:
                raise ConfigError(f'{path}:{number}: time {numbers[0]} must be greater than '
                                  f'the previous time {rows[-1][0]}')
            rows.append(numbers)
        if not rows:
            raise ConfigError(f'{path}: no data rows (expected t,fx,fy,fz)')
        data = np.array(rows)
        return cls(t=data[:, 0], values=data[:, 1:], path=str(path))

    def force(self, t: float | np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        flat = t.reshape(-1)
        out = np.stack([np.interp(flat, self.t, self.values[:, k]) for k in range(3)], axis=-1)
        return out.reshape(t.shape + (3,))


@dataclasses.dataclass(frozen=True)
class ConstantForce(Disturbance):
    """A constant force [N] (also the zero force)."""

    value: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def force(self, t: float | np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(np.asarray(self.value, dtype=float), t.shape + (3,)).copy()


def disturbance_from_rig(rig: Rig) -> Disturbance:
    """The configured disturbance: the CSV series if ``disturbance.csv`` is set, else the wind
    (zero when ``disturbance.wind.enabled`` is false)."""
    if rig.disturbance.csv:
        return CsvDisturbance.from_file(rig.disturbance.csv)
    return Wind.from_rig(rig)
