# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Boot: NMT, device checks, PDO mapping and heartbeats written by SDO and read back."""

from __future__ import annotations

import canopen
from canopen.objectdictionary import export_od
import pytest

from ccpr_ros.core.drives.cia402 import Mode, State
from ccpr_ros.core.drives.profile import load_profile, PDO_NOT_VALID, profile_from_dict
from ccpr_ros.core.rig.errors import DriveError, DriveTimeoutError
from tests.support.can_bench import CanBench


def _read_back(bench: CanBench, node_id: int) -> dict:
    """Read the drive's configuration with an independent SDO client on the same bus."""
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.01
    network.connect(interface='virtual', channel=bench.channel)
    bench.emulator.start()
    try:
        node = network.add_node(node_id, bench.profile.object_dictionary(node_id))

        def u(index, sub, size=4):
            return int.from_bytes(node.sdo.upload(index, sub)[:size], 'little', signed=False)

        out = {}
        for kind, com, mapping in (('rpdo', 0x1400, 0x1600), ('tpdo', 0x1800, 0x1A00)):
            for n in range(4):
                count = u(mapping + n, 0, 1)
                out[f'{kind}{n + 1}'] = (u(com + n, 1), u(com + n, 2, 1),
                                         tuple(u(mapping + n, s) for s in range(1, count + 1)))
        out['heartbeat_producer'] = u(0x1017, 0, 2)
        out['heartbeat_consumer'] = u(0x1016, 1)
        out['mode'] = u(0x6060, 0, 1)
        out['quick_stop_option'] = u(0x605A, 0, 2)
        return out
    finally:
        bench.emulator.stop()
        network.disconnect()


@pytest.mark.parametrize('mode', ['cst', 'csv', 'csp'])
def test_boot_writes_the_mapping_and_heartbeats(make_bench, mode):
    bench = make_bench(overrides={'can.mode': mode})
    # the factory setting differs from what the driver needs (TPDO2 on SYNC, RPDO1 cw only)
    before = _read_back(bench, 3)
    assert not before['tpdo2'][0] & PDO_NOT_VALID
    bench.boot()
    m = Mode[mode.upper()]
    for nid in bench.settings.node_ids:
        got = _read_back(bench, nid)
        assert got['rpdo1'] == (0x200 + nid, 1, bench.profile.rpdo[m].mapping)
        assert got['tpdo1'] == (0x180 + nid, 1, bench.profile.tpdo[m][0].mapping)
        for n in (2, 3, 4):
            assert got[f'rpdo{n}'][0] & PDO_NOT_VALID and got[f'tpdo{n}'][0] & PDO_NOT_VALID
        assert got['heartbeat_producer'] == round(bench.settings.drive_heartbeat_period * 1e3)
        assert got['heartbeat_consumer'] == (bench.settings.master_node_id << 16
                                             | round(bench.settings.drive_consumer_timeout
                                                     * 1e3))
        assert got['mode'] == int(m)
        assert got['quick_stop_option'] == bench.profile.quick_stop_option
    # one TPDO per drive per SYNC: 4 answers to one SYNC, nothing else
    bench.command = None
    before_tpdo = [d.tpdos for d in bench.master.drives]
    bench.run(10)
    assert [d.tpdos - b for d, b in zip(bench.master.drives, before_tpdo)] == [10] * 4
    assert all(d.late_tpdo == 0 and d.lost_tpdo == 0 for d in bench.master.drives)


def test_missing_drive_names_the_node_and_nothing_enables(make_bench):
    bench = make_bench(emulated_ids=(1, 2, 3))
    with pytest.raises(DriveTimeoutError, match=r'node 4 \(winch_4\)') as info:
        bench.boot()
    assert 'No drive was enabled' in str(info.value)
    ok, message = bench.master.request_enable(True)
    assert not ok and 'node 4' in message
    bench.run(20)
    assert bench.master.cycle() is None  # not booted: no SYNC, no RPDO
    assert all(s is State.SWITCH_ON_DISABLED for s in bench.states())
    assert bench.emulator.syncs == 0


def test_unsupported_mode_is_refused_naming_the_drive(make_bench):
    bench = make_bench(overrides={'can.mode': 'csp'})
    drive = bench.emulator.drives[2]
    drive.node.object_dictionary[0x6502].default = 1 << 9  # power-on value: cst only
    with pytest.raises(DriveError, match=r'drive 2 \(winch_2\): mode CSP is not supported'):
        bench.boot()


def test_wrong_device_type_is_refused(make_bench):
    bench = make_bench()
    bench.emulator.drives[1].node.object_dictionary[0x1000].default = 0x191
    with pytest.raises(DriveError, match=r'drive 1 .*profile 401, not CiA 402'):
        bench.boot()


def test_eds_file_replaces_the_built_in_objects(make_bench, tmp_path):
    """An EDS exported from the standard objects boots like the built-in dictionary."""
    import yaml
    from ccpr_ros.core.drives.profile import default_profile_path
    document = yaml.safe_load(default_profile_path().read_text())
    eds = tmp_path / 'drive.eds'
    export_od(load_profile().object_dictionary(1), str(eds))
    document['eds'] = str(eds)
    profile = profile_from_dict(document, 'test')
    bench = make_bench(profile=profile)
    bench.boot()
    bench.home_and_enable()
    assert all(s is State.OPERATION_ENABLED for s in bench.states())
