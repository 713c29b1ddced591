# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""can_bus.yaml and drive_profile.yaml: shipped files load, bad values are named."""

from __future__ import annotations

import pytest

from ccpr_ros.core.drives.master import CanMaster, open_bus
from ccpr_ros.core.drives.profile import load_profile, profile_from_dict
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.core.rig.errors import ConfigError, DriveError


def test_shipped_files_load():
    settings = load_can_settings()
    assert (settings.interface, settings.channel, settings.bitrate) == ('socketcan', 'can0',
                                                                        1_000_000)
    assert settings.node_ids == (1, 2, 3, 4)
    assert list(settings.home_position) == [1.8, 0.3, -0.3]
    assert load_profile().objects['target_torque'].index == 0x6071


@pytest.mark.parametrize('key, value, words', [
    ('can.mode', 'pp', "one of ['csp', 'csv', 'cst']"),
    ('can.node_ids', [1, 2, 3, 3], '4 different ids'),
    ('can.node_ids', [1, 2, 3], '4 elements'),
    ('can.master_node_id', 2, 'also a drive id'),
    ('can.bitrate', 2_000_000, 'must be <='),
    ('can.units.polarity', [1, 0, 1, 1], '+1 or -1'),
    ('can.heartbeat.drive_timeout', 0.01, 'must exceed can.heartbeat.drive_period'),
    ('can.nonsense', 1, 'unknown CAN parameter'),
])
def test_bad_can_values_are_named(key, value, words):
    with pytest.raises(ConfigError) as info:
        load_can_settings(overrides={key: value})
    assert words in str(info.value)
    assert key.split('.')[-1] in str(info.value) or 'unknown' in str(info.value)


def test_profile_errors_name_the_entry():
    with pytest.raises(ConfigError, match='objects lacks'):
        profile_from_dict({'objects': {}})
    good = load_profile()
    document = {'objects': {n: [o.index, o.subindex, o.type] for n, o in good.objects.items()},
                'pdo': {m: {'rpdo': ['controlword', 'target_torque'],
                            'tpdo': ['statusword', 'position_actual']}
                        for m in ('cst', 'csv', 'csp')}}
    with pytest.raises(ConfigError, match='pdo.csp.rpdo must start with controlword and hold '
                                           'target_position'):
        profile_from_dict(document)
    document['pdo']['csp']['rpdo'] = ['controlword', 'target_position']
    document['pdo']['csv']['rpdo'] = ['controlword', 'target_velocity']
    document['pdo']['cst']['tpdo'] = ['statusword', 'position_actual', 'velocity_actual',
                                      'torque_actual']
    with pytest.raises(ConfigError, match='12 bytes; a classical CAN frame carries at most 8'):
        profile_from_dict(document)


def test_too_much_bus_load_is_refused_before_touching_the_bus():
    rig = load_rig().replace({'control.rate_hz': 1000.0, 'plant.step': 0.0005})
    with pytest.raises(ConfigError, match=r'exceeds can.max_bus_load'):
        CanMaster(rig, load_can_settings(overrides={'can.interface': 'virtual'}))


def test_missing_socketcan_interface_is_named():
    settings = load_can_settings(overrides={'can.channel': 'can_does_not_exist'})
    with pytest.raises(DriveError, match="CAN interface 'can_does_not_exist' does not exist.*"
                                         'ip link set can_does_not_exist up type can bitrate'):
        open_bus(settings)
