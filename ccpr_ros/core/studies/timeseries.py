# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The run's time series from the messages of a graph recording: the report's columns.

:func:`from_messages` turns the messages of a recording of the sim or hardware graph (the
decoded messages of a bag, :func:`ccpr_ros.ros.bag.reader.read_messages`) into the columns of
:data:`ccpr_ros.core.studies.report.COLUMNS`, so the demo writes the same CSV and figures as the
headless scenario runner. ROS-free: a message is read by its fields, whatever decoded it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.studies.report import COLUMNS

#: the topics the time series is built from (their last name; in the graph's namespace)
TOPICS = ('carrier_setpoint', 'carrier_position', 'winch_setpoint', 'joint_states',
          'motor_commands', 'cable_states')


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _ordered(names: Sequence[str], values: Sequence[float], order: Sequence[str]) -> list:
    index = {n: k for k, n in enumerate(names)}
    return [float(values[index[n]]) if n in index and index[n] < len(values) else float('nan')
            for n in order]


@dataclasses.dataclass
class _Series:
    t: list = dataclasses.field(default_factory=list)
    v: list = dataclasses.field(default_factory=list)

    def add(self, t: int, v: Sequence[float]) -> None:
        if t <= 0:
            return  # a node on sim time before its first /clock: no time to put it at
        self.t.append(t)
        self.v.append(v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Samples sorted by stamp, one per stamp (the last received: a plant in lockstep
        re-publishes an unchanged state while it waits for a command)."""
        t = np.array(self.t, dtype=np.int64)
        v = np.array(self.v, dtype=float)
        order = np.argsort(t, kind='stable')
        t, v = t[order], v[order]
        last = np.append(t[1:] != t[:-1], True)
        return t[last], v[last]


def from_messages(messages: Iterable[tuple[str, int, Any]], rig: Any = None,
                  namespace: str | None = None, start_ns: int | None = None,
                  end_ns: int | None = None, source: str = 'the messages') -> dict:
    """Rebuild the :data:`ccpr_ros.core.studies.report.COLUMNS` time series from a graph's
    messages: ``(topic, log time [ns], decoded message)``, e.g.
    :func:`ccpr_ros.ros.bag.reader.read_messages` of a recording.

    A message is anything with the fields of its ROS type (:mod:`mcap_ros2`'s decoded
    messages, rclpy's, ``rosbags``'); only the header stamps are used, not the log times.
    ``carrier_setpoint`` gives the reference position, ``carrier_position`` the carrier,
    ``winch_setpoint`` the winch references, ``joint_states`` the winch angles,
    ``motor_commands`` the control signals (saturated when ``|u| >= voltage_limit - 1e-9``) and
    ``cable_states`` the rope tensions (slack when the tension is ``<= 0``; ``force_i`` is the
    paper's ``F_i = -tension`` when ``rig.plant.model`` is ``paper``). Everything is
    resampled on the ``joint_states`` stamps (the control ticks): positions and angles by linear
    interpolation, control signals and flags by the latest sample (what the plant held).

    :param rig: :class:`ccpr_ros.core.rig.config.Rig` for joint/cable order and the voltage limit
        (default: the shipped ``ccpr.yaml``).
    :param namespace: the graph's namespace (default: any; topics matched by their last name).
    :param start_ns: ``t = 0`` [ns, the graph's ROS time, as in the header stamps]: samples
        stamped before it are dropped. Default: the first ``joint_states`` stamp.
    :param end_ns: samples stamped after this are dropped [ns].
    :param source: what the messages are, for the errors (``recording out/demo/recording``).
    :raises ValueError: if a needed topic has no messages.
    """
    rig = rig if rig is not None else load_rig()
    joints, cables = list(rig.joints), list(rig.cables)
    prefix = '/' + namespace.strip('/') + '/' if namespace else None
    series = {name: _Series() for name in TOPICS}
    u_limit = float(rig.motor.voltage_limit)

    seen: set[str] = set()
    for topic, _, msg in messages:
        seen.add(topic)
        base = topic.rsplit('/', 1)[-1]
        if base not in series or (prefix is not None and not topic.startswith(prefix)):
            continue
        if base == 'carrier_setpoint':
            if not msg.points or not msg.points[0].transforms:
                continue
            p = msg.points[0].transforms[0].translation
            series[base].add(_stamp_ns(msg.header), [p.x, p.y, p.z])
        elif base == 'carrier_position':
            series[base].add(_stamp_ns(msg.header),
                             [msg.point.x, msg.point.y, msg.point.z])
        elif base == 'winch_setpoint':
            if not msg.points:
                continue
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.joint_names, msg.points[0].positions, joints))
        elif base == 'joint_states':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.position, joints))
        elif base == 'motor_commands':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.effort, joints))
        elif base == 'cable_states':
            series[base].add(_stamp_ns(msg.header),
                             _ordered(msg.name, msg.effort, cables))

    missing = [name for name, s in series.items() if not s.t]
    if missing:
        raise ValueError(f'{source} has no messages on {missing} '
                         f'(namespace {namespace!r}); recorded: {sorted(seen)}')

    t_js, theta = series['joint_states'].arrays()
    # Only where every topic has samples on both sides (the recording starts and stops between
    # the messages of one control tick): no extrapolation.
    first = max(min(s.t) for s in series.values())
    last = min(max(s.t) for s in series.values())
    keep = (t_js >= first) & (t_js <= last)
    if start_ns is not None:
        keep &= t_js >= int(start_ns)
    if end_ns is not None:
        keep &= t_js <= int(end_ns)
    t_js, theta = t_js[keep], theta[keep]
    if len(t_js) < 2:
        raise ValueError(f'{source} has fewer than 2 joint_states in the time window')
    t0 = int(start_ns) if start_ns is not None else int(t_js[0])
    t = (t_js - t0) * 1e-9

    def interp(name: str) -> np.ndarray:
        ts, vs = series[name].arrays()
        x = (ts - t0) * 1e-9
        return np.column_stack([np.interp(t, x, vs[:, k]) for k in range(vs.shape[1])])

    def hold(name: str) -> np.ndarray:
        ts, vs = series[name].arrays()
        k = np.clip(np.searchsorted(ts, t_js, side='right') - 1, 0, len(ts) - 1)
        return vs[k]

    p_ref, p = interp('carrier_setpoint'), interp('carrier_position')
    theta_ref = interp('winch_setpoint')
    u = hold('motor_commands')
    tension = hold('cable_states')
    # The CSV's force_i is the rope force the model uses (as ccpr_scenario writes it): the
    # paper's F_i = -tension for the paper model (core/model/readout.py), the tension otherwise.
    force = -tension if rig.plant.model == 'paper' else tension
    out = {'t': t}
    for k, c in enumerate('xyz'):
        out[f'{c}_ref'] = p_ref[:, k]
        out[c] = p[:, k]
    for i in range(4):
        out[f'theta_ref_{i + 1}'] = theta_ref[:, i]
        out[f'theta_{i + 1}'] = theta[:, i]
        out[f'u_{i + 1}'] = u[:, i]
        out[f'sat_{i + 1}'] = (np.abs(u[:, i]) >= u_limit - 1e-9).astype(float)
        out[f'force_{i + 1}'] = force[:, i]
        out[f'slack_{i + 1}'] = (tension[:, i] <= 0.0).astype(float)
    return {c: out[c] for c in COLUMNS}


def relevant_topics(namespace: str) -> list[str]:
    """The topics :func:`from_messages` needs, fully qualified in ``namespace``."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return [f'{ns}/{name}' for name in TOPICS]


def summary_line(ts: Mapping[str, np.ndarray]) -> str:
    """One line: samples, time span and mean sample rate (for progress output)."""
    t = ts['t']
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float('nan')
    return f'{len(t)} samples over {t[-1] - t[0]:.2f} s ({rate:.0f} Hz)'

