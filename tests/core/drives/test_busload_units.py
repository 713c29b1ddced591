# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Bus load arithmetic, device-unit conversions and the CiA 402 state machine tables."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccpr_ros.core.drives import cia402
from ccpr_ros.core.drives.busload import cyclic_bus_load, frame_bits
from ccpr_ros.core.drives.cia402 import Goal, Mode, State
from ccpr_ros.core.drives.profile import load_profile
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.drives.units import DeviceUnits
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ConfigError


def test_frame_lengths_match_davis_et_al():
    # 8-byte frame 111 bits nominal, 135 worst case; SYNC 47 / 55 (doc/performance.md, "CAN")
    assert (frame_bits(8, False), frame_bits(8, True)) == (111, 135)
    assert (frame_bits(0, False), frame_bits(0, True)) == (47, 55)
    with pytest.raises(ConfigError, match='0..8'):
        frame_bits(9)


@pytest.mark.parametrize('mode', list(Mode))
def test_shipped_layout_is_below_half_the_bus_at_500_hz(mode):
    profile = load_profile()
    load = cyclic_bus_load(500.0, 1_000_000, 4, profile.rpdo[mode].size,
                           profile.tpdo[mode][0].size)
    assert load.frames_per_cycle == 9
    assert load.worst_case <= 0.5
    # 975 worst-case bits per 2 ms cycle for both the 4+8 and the 6+6 byte layouts
    assert load.bits_worst_case == 975
    assert load.worst_case == pytest.approx(0.4875)
    # with the shipped heartbeats (driver and 4 drives at 20 Hz, 65-bit frames): 49.4 %
    with_hb = cyclic_bus_load(500.0, 1_000_000, 4, profile.rpdo[mode].size,
                              profile.tpdo[mode][0].size, heartbeats_per_s=100.0)
    assert with_hb.worst_case == pytest.approx(0.4875 + 100 * 65 / 1e6)
    assert with_hb.worst_case <= 0.5


def test_eight_byte_pdos_at_1_khz_do_not_fit():
    assert cyclic_bus_load(1000.0, 1_000_000, 4, 8, 8).worst_case == pytest.approx(1.135)


def test_units_round_trip_and_scale():
    rig = load_rig()
    settings = load_can_settings(overrides={'can.units.polarity': [1, -1, 1, -1]})
    units = DeviceUnits.from_settings(settings, rig)
    theta = np.array([0.1, -2.0, 30.0, 0.0])
    counts = units.position_to_dev(theta)
    # one motor revolution is 1/N of a winch turn
    assert units.rad_per_count == pytest.approx(
        2 * math.pi / (settings.counts_per_rev * rig.gear_ratio))
    np.testing.assert_allclose(units.position_from_dev(counts), theta,
                               atol=units.rad_per_count / 2)
    assert counts[0] > 0 and counts[1] > 0  # polarity -1 flips the sign of winch 2
    speed = np.array([1.0, -1.0, 0.5, 0.0])
    np.testing.assert_allclose(units.velocity_from_dev(units.velocity_to_dev(speed)), speed,
                               atol=2 * math.pi / rig.gear_ratio / settings.velocity_units_per_rps)
    tau = np.array([5.0, -5.0, 1.0, 0.0])  # drum torque [N m]
    permille = units.torque_to_dev(tau)
    # 5 N m at the drum is 5/N at the motor, in per mille of the rated torque
    assert permille[0] == round(5.0 / rig.gear_ratio / settings.rated_torque * 1000)
    np.testing.assert_allclose(units.torque_from_dev(permille), tau,
                               atol=units.torque_resolution / 2)
    assert units.torque_to_dev(np.array([1e9, 0, -1e9, 0]))[[0, 2]].tolist() == [32767, -32768]


@pytest.mark.parametrize('word, state', [
    (0x0250, State.SWITCH_ON_DISABLED), (0x0231, State.READY_TO_SWITCH_ON),
    (0x0233, State.SWITCHED_ON), (0x0237, State.OPERATION_ENABLED),
    (0x0217, State.QUICK_STOP_ACTIVE), (0x0218, State.FAULT), (0x021F,
                                                               State.FAULT_REACTION_ACTIVE)])
def test_statusword_decoding(word, state):
    assert cia402.state_of(word) is state


def test_next_controlword_walks_a_drive_to_operation_enabled_and_back():
    state = State.SWITCH_ON_DISABLED
    path = []
    for _ in range(5):
        state = cia402.transition(state, cia402.next_controlword(state, Goal.ENABLED))
        path.append(state)
    assert path[:3] == [State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED]
    assert path[-1] is State.OPERATION_ENABLED
    state = cia402.transition(state, cia402.next_controlword(state, Goal.QUICK_STOP))
    assert state is State.QUICK_STOP_ACTIVE
    state = cia402.transition(state, cia402.next_controlword(state, Goal.DISABLED))
    assert state is State.SWITCH_ON_DISABLED
    # never the halt bit (some drives refuse a mode change with it)
    for s in State:
        for goal in Goal:
            assert not cia402.next_controlword(s, goal) & 0x100
