# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Issue 9 finding 8: the EDS option takes real EDS files. Each EDS of ../shared/data/eds is
loaded into the drive profile; an emulated drive built from the ROS-Industrial test drive's EDS
boots in csp; the Technosoft iPOS is refused naming what it lacks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ccpr_ros.core.drives.cia402 import Mode, State
from ccpr_ros.core.drives.profile import default_profile_path, profile_from_dict
from ccpr_ros.core.rig.errors import ConfigError, DriveError
from tests import REPO_ROOT  # noqa: E402

EDS_DIR = REPO_ROOT.parent / 'shared' / 'data' / 'eds'
EDS_FILES = sorted(EDS_DIR.glob('*.eds')) if EDS_DIR.is_dir() else []
pytestmark = pytest.mark.skipif(not EDS_FILES, reason=f'no EDS files in {EDS_DIR} (the shared '
                                'data folder beside the repository is absent)')
ROSI = EDS_DIR / 'rosi_cia402_slave.eds'
IPOS = EDS_DIR / 'technosoft_ipos_v1.04.eds'


def _profile(eds: Path):
    document = yaml.safe_load(default_profile_path().read_text())
    document['eds'] = str(eds)
    return profile_from_dict(document, f'profile with {eds.name}')


@pytest.mark.parametrize('eds', EDS_FILES, ids=lambda p: p.name)
def test_every_eds_loads_and_says_what_each_mode_lacks(eds):
    profile = _profile(eds)
    dictionary = profile.object_dictionary(3)  # no mode: no check
    missing = profile.missing_in(dictionary)
    assert set(missing) == {'csp', 'csv', 'cst'}
    # objects the driver never uses (0x6072 max torque, 0x6076 rated torque) are not asked for
    assert not any('0x6072' in m or '0x6076' in m for ms in missing.values() for m in ms)
    for name, mode in (('csp', Mode.CSP), ('csv', Mode.CSV), ('cst', Mode.CST)):
        if missing[name]:
            with pytest.raises(ConfigError, match=f'lacks objects that mode {name} uses'):
                profile.object_dictionary(3, mode)
        else:
            profile.object_dictionary(3, mode)


def test_what_the_two_real_drives_lack():
    rosi = _profile(ROSI).missing_in(_profile(ROSI).object_dictionary(1))
    assert rosi['csp'] == [] and rosi['csv'] == []
    assert rosi['cst'] == ['target_torque 0x6071:0', 'torque_actual 0x6077:0']
    ipos = _profile(IPOS).missing_in(_profile(IPOS).object_dictionary(1))
    assert ipos == {'csp': [], 'csv': [], 'cst': []}  # it has the objects, not the modes


def test_a_drive_with_the_test_drives_eds_boots_in_csp(make_bench):
    """The ROS-Industrial test drive: csp only, 0x1016 but no 0x6007: it boots, is refused at
    enable for the missing fail-safe, and enables where can_bus.yaml names another watchdog."""
    bench = make_bench(profile=_profile(ROSI), overrides={'can.mode': 'csp'})
    bench.boot()
    assert all('0x6007' in bench.master.nodes.configs[n].failsafe_missing[0] for n in (1, 2, 3, 4))
    bench.run(3)
    assert bench.master.set_home()[0]
    ok, message = bench.master.request_enable(True)
    assert not ok and 'abort connection option 0x6007' in message
    master = bench.new_master(bench.settings.replace({'can.failsafe.external_watchdog': True}))
    bench.master.shutdown()
    bench.master = master
    bench.boot()
    bench.run(3)
    theta = master.feedback.theta
    bench.command = lambda: (master.set_setpoint(theta, np.zeros(4), bench.clock.t),
                             bench.hold())[1]
    assert master.request_enable(True)[0]
    bench.run(30, until=lambda: master.enabled)
    assert bench.states() == [State.OPERATION_ENABLED] * 4
    bench.run(100)
    assert not master.faults, [f.describe() for f in master.faults]


def test_the_ipos_offers_no_cyclic_mode_and_says_so(make_bench):
    bench = make_bench(profile=_profile(IPOS))
    with pytest.raises(DriveError, match=r'drive 1 \(winch_1\): mode CST is not supported '
                                         r'\(0x6502 = 0x001F0065; cyclic modes offered: none\)'):
        bench.boot()
