# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Computed CAN bus load of the cyclic traffic (classical CAN 2.0A, 11-bit identifiers).

Frame lengths follow Davis, Burns, Bril and Lukkien, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", Real-Time Systems 35(3), 2007: a data
frame of ``s`` bytes takes ``47 + 8 s`` bits including the 3-bit interframe space, and at most
``floor((34 + 8 s - 1) / 4)`` stuff bits more. Heartbeats (1-byte frames, given as a rate) are
included; EMCY and SDO are rare events and left out.
"""

from __future__ import annotations

import dataclasses

from ccpr_ros.core.rig.errors import ConfigError


def frame_bits(data_bytes: int, worst_case: bool = True) -> int:
    """Bits one standard data frame of ``data_bytes`` payload bytes occupies on the bus.

    :param worst_case: add the most stuff bits the frame can carry.
    :raises ConfigError: if the payload is not 0..8 bytes.
    """
    if not 0 <= data_bytes <= 8:
        raise ConfigError(f'a classical CAN frame carries 0..8 data bytes, got {data_bytes}')
    bits = 47 + 8 * data_bytes
    if worst_case:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclasses.dataclass(frozen=True)
class BusLoad:
    """Bus load of one SYNC cycle: 1 SYNC plus one RPDO and the TPDOs of every drive.

    :ivar nominal: fraction of the bus time without stuff bits.
    :ivar worst_case: fraction with the most stuff bits (the figure the limit applies to).
    :ivar bits_nominal: bits per cycle without stuffing; ``bits_worst_case`` likewise.
    :ivar frames_per_cycle: CAN frames per cycle (heartbeats not included).
    :ivar heartbeats_per_s: heartbeat frames per second of all nodes together.
    """

    rate_hz: float
    bitrate: int
    drives: int
    rpdo_bytes: int
    tpdo_bytes: tuple[int, ...]
    frames_per_cycle: int
    bits_nominal: int
    bits_worst_case: int
    nominal: float
    worst_case: float
    heartbeats_per_s: float = 0.0

    def describe(self) -> str:
        """One line for the start-up log."""
        return (f'CAN bus load {100 * self.worst_case:.1f} % worst case '
                f'({100 * self.nominal:.1f} % nominal) at {self.rate_hz:g} Hz, '
                f'{self.bitrate / 1e6:g} Mbit/s: {self.frames_per_cycle} frames per cycle '
                f'(SYNC + {self.drives} x {self.rpdo_bytes}-byte RPDO '
                + ''.join(f' + {self.drives} x {b}-byte TPDO' for b in self.tpdo_bytes)
                + '), '
                f'{self.bits_worst_case} bits per {1e3 / self.rate_hz:g} ms cycle'
                + (f', plus {self.heartbeats_per_s:g} heartbeats/s'
                   if self.heartbeats_per_s else ''))


def cyclic_bus_load(rate_hz: float, bitrate: int, drives: int, rpdo_bytes: int,
                    tpdo_bytes: int | tuple[int, ...], heartbeats_per_s: float = 0.0) -> BusLoad:
    """Bus load of the SYNC cycle at ``rate_hz`` on a ``bitrate`` bus, plus heartbeats.

    :param tpdo_bytes: payload of each drive's TPDO, or of each of its TPDOs.

    :raises ConfigError: for a non-positive rate or bitrate or a bad payload size.
    """
    if rate_hz <= 0 or bitrate <= 0 or drives < 0:
        raise ConfigError(f'bus load needs rate_hz > 0, bitrate > 0 and drives >= 0, got '
                          f'{rate_hz}, {bitrate}, {drives}')
    tpdos = (tpdo_bytes,) if isinstance(tpdo_bytes, int) else tuple(tpdo_bytes)
    nominal = frame_bits(0, False) + drives * (frame_bits(rpdo_bytes, False)
                                               + sum(frame_bits(b, False) for b in tpdos))
    worst = frame_bits(0, True) + drives * (frame_bits(rpdo_bytes, True)
                                            + sum(frame_bits(b, True) for b in tpdos))
    hb_nominal = heartbeats_per_s * frame_bits(1, False)
    hb_worst = heartbeats_per_s * frame_bits(1, True)
    return BusLoad(rate_hz=float(rate_hz), bitrate=int(bitrate), drives=drives,
                   rpdo_bytes=rpdo_bytes, tpdo_bytes=tpdos,
                   frames_per_cycle=1 + drives * (1 + len(tpdos)), bits_nominal=nominal,
                   bits_worst_case=worst, nominal=(nominal * rate_hz + hb_nominal) / bitrate,
                   worst_case=(worst * rate_hz + hb_worst) / bitrate,
                   heartbeats_per_s=float(heartbeats_per_s))


def checked_bus_load(rate_hz: float, settings, profile) -> BusLoad:
    """The cyclic load of the mode's PDOs with SYNC and heartbeats at ``rate_hz``.

    :param settings: the CAN settings (bitrate, node ids, heartbeats, ``can.max_bus_load``).
    :param profile: the drive profile (the mode's PDO layouts).
    :raises ConfigError: if its worst case exceeds ``can.max_bus_load``, saying what to change.
    """
    mode, count = settings.mode, len(settings.node_ids)
    heartbeats = 1.0 / settings.master_heartbeat_period + \
        count / settings.drive_heartbeat_period
    load = cyclic_bus_load(rate_hz, settings.bitrate, count, profile.rpdo[mode].size,
                           tuple(t.size for t in profile.tpdo[mode]), heartbeats)
    if load.worst_case > settings.max_bus_load:
        raise ConfigError(f'{load.describe()} exceeds can.max_bus_load = '
                          f'{settings.max_bus_load:g}; lower control.rate_hz, raise '
                          f'can.bitrate or shorten the PDOs in {profile.path}')
    return load
