# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_drive_emulator on a channel, answering a master that runs elsewhere (here: a thread)."""

from __future__ import annotations

import os
from pathlib import Path
import threading
import time

import can
import pytest

from ccpr_ros.core.drives.master import CanMaster
from ccpr_ros.core.drives.settings import load_can_settings
from ccpr_ros.core.rig.config import load_rig
from ccpr_ros.tools import drive_emulator


def test_tool_boots_and_answers_sync(tmp_path, capsys):
    channel = f'ccpr_tool_{os.getpid()}'
    tool = threading.Thread(target=drive_emulator.main, args=(
        ['--interface', 'virtual', '--channel', channel, '--seconds', '2.5'],), daemon=True)
    tool.start()
    time.sleep(0.3)
    rig = load_rig()
    # the emulator answers from its own thread here: be lenient with thread wake-ups on a busy
    # host (doc/performance.md, "Threads"); the strict detection times are tested synchronously
    # elsewhere
    settings = load_can_settings(overrides={'can.interface': 'virtual', 'can.channel': channel,
                                            'can.homing.file': str(tmp_path / 'h.yaml'),
                                            'can.max_lost_tpdo': 100,
                                            'can.heartbeat.drive_timeout': 1.0})
    bus = can.Bus(interface='virtual', channel=channel)
    master = CanMaster(rig, settings, bus=bus)
    try:
        master.boot()
        for _ in range(100):  # threaded answers: give each SYNC a period of wall time
            master.cycle()
            time.sleep(rig.control.period)
        assert master.feedback is not None
        assert not master.faults, [f.describe() for f in master.faults]
        assert sum(d.tpdos for d in master.drives) > 300
    finally:
        master.shutdown()
        bus.shutdown()
        tool.join(timeout=5)
    out = capsys.readouterr().out
    assert 'emulating drives [1, 2, 3, 4]' in out
    # a clean shutdown: disabled, heartbeat consumers cleared, NMT stopped: no drive faulted
    assert out.rstrip().endswith('1: switch on disabled, 2: switch on disabled, '
                                 '3: switch on disabled, 4: switch on disabled')
    assert 'fault' not in out


def test_tool_refuses_a_bad_fault_spec():
    with pytest.raises(SystemExit):
        drive_emulator.parse_args(['--fault', '3:meltdown@1'])


@pytest.mark.skipif(not Path('/sys/class/net/vcan0').exists(),
                    reason='no vcan0 on this machine (this kernel has no vcan module); '
                    'sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && '
                    'sudo ip link set up vcan0')
def test_boot_over_vcan0(tmp_path):  # pragma: no cover - needs SocketCAN
    from ccpr_ros.core.drives.emulator import EmulatedRig
    from ccpr_ros.core.drives.profile import load_profile
    rig = load_rig()
    settings = load_can_settings(overrides={'can.interface': 'socketcan', 'can.channel': 'vcan0',
                                            'can.homing.file': str(tmp_path / 'h.yaml')})
    emulator = EmulatedRig(rig, settings, load_profile(),
                           can.Bus(interface='socketcan', channel='vcan0'))
    emulator.start()
    master = CanMaster(rig, settings)
    try:
        master.boot()
        for _ in range(50):
            master.cycle()
            time.sleep(rig.control.period)
        assert master.feedback is not None and not master.faults
    finally:
        master.shutdown()
        emulator.close()
