# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The report's time series from a graph's messages, without ROS: plain objects with the fields
of the six loop topics' message types stand in for decoded messages (the bag-backed checks are
in tests/integration/test_recording.py)."""

from __future__ import annotations

from types import SimpleNamespace as Msg

import numpy as np
import pytest

from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.studies import report, timeseries

PERIOD = 10**7  # [ns] 100 Hz
T0 = 5 * 10**9  # [ns] the first stamp


def _header(stamp: int) -> Msg:
    return Msg(stamp=Msg(sec=stamp // 10**9, nanosec=stamp % 10**9))


def _messages(rig, namespace: str, count: int = 20) -> list:
    """The six topics at every tick: x = 1 + t, theta_i = i + t, u = 100 V, tension 10 - t N."""
    joints, cables = list(rig.joints), list(rig.cables)
    out = []
    for k in range(count):
        stamp = T0 + k * PERIOD
        t = k * PERIOD * 1e-9
        header = _header(stamp)
        point = Msg(x=1.0 + t, y=0.0, z=-t)
        out += [
            (f'/{namespace}/carrier_setpoint', stamp, Msg(header=header, points=[
                Msg(transforms=[Msg(translation=point)])])),
            (f'/{namespace}/carrier_position', stamp, Msg(header=header, point=point)),
            (f'/{namespace}/winch_setpoint', stamp, Msg(header=header, joint_names=joints,
                                                        points=[Msg(positions=[
                                                            i + 0.5 + t for i in range(4)])])),
            (f'/{namespace}/joint_states', stamp, Msg(header=header, name=joints,
                                                      position=[i + t for i in range(4)])),
            (f'/{namespace}/motor_commands', stamp, Msg(header=header, name=joints,
                                                        effort=[100.0, 0.0, 0.0, 0.0])),
            (f'/{namespace}/cable_states', stamp, Msg(header=header, name=cables,
                                                      effort=[10.0 - t, 0.0, 1.0, 1.0])),
        ]
    return out


def test_columns_from_messages():
    rig = load_rig()
    ts = timeseries.from_messages(_messages(rig, 'ccpr'), rig, 'ccpr')
    assert list(ts) == list(report.COLUMNS)
    np.testing.assert_allclose(np.diff(ts['t']), PERIOD * 1e-9, atol=1e-12)
    assert ts['t'][0] == 0.0
    np.testing.assert_allclose(ts['x'], 1.0 + ts['t'], atol=1e-12)
    np.testing.assert_allclose(ts['theta_ref_2'], 1.5 + ts['t'], atol=1e-12)
    assert ts['sat_1'].all() == (100.0 >= rig.motor.voltage_limit - 1e-9)
    assert ts['slack_2'].all() and not ts['slack_1'].any()
    expected = -(10.0 - ts['t']) if rig.plant.model == 'paper' else 10.0 - ts['t']
    np.testing.assert_allclose(ts['force_1'], expected, atol=1e-12)


def test_window_namespace_and_unstamped_samples():
    rig = load_rig()
    messages = _messages(rig, 'ccpr') + _messages(rig, 'other', count=3)
    # a node on sim time before its first /clock stamps 0: not a sample
    messages.insert(0, ('/ccpr/joint_states', 0, Msg(header=_header(0), name=list(rig.joints),
                                                      position=[9.0] * 4)))
    start = T0 + 5 * PERIOD
    ts = timeseries.from_messages(messages, rig, 'ccpr', start_ns=start,
                                  end_ns=start + 10 * PERIOD)
    assert len(ts['t']) == 11 and ts['t'][0] == 0.0
    np.testing.assert_allclose(ts['theta_1'], 0.05 + ts['t'], atol=1e-12)


def test_missing_topics_name_the_source():
    rig = load_rig()
    with pytest.raises(ValueError, match=r"recording here has no messages on .*'elsewhere'"):
        timeseries.from_messages(_messages(rig, 'ccpr'), rig, 'elsewhere',
                                 source='recording here')


def test_relevant_topics_and_summary_line():
    assert timeseries.relevant_topics('/ccpr/') == [
        f'/ccpr/{name}' for name in timeseries.TOPICS]
    assert timeseries.relevant_topics('')[0] == '/carrier_setpoint'
    line = timeseries.summary_line({'t': np.arange(11) * 0.01})
    assert line == '11 samples over 0.10 s (100 Hz)'
