# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The four drives of the rig, moved together: a cable robot cannot run on three ropes.

Every phase change (:mod:`.drive402`) is fired on all drives at once; the enable switches them
on only once every drive has confirmed its mode, and lets commands through only once every one
is in Operation Enabled, within :data:`ENABLE_TIMEOUT`.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator

import numpy as np

from ccpr_ros.core.drives.cia402 import Goal, State
from ccpr_ros.core.drives.configure import DriveConfig
from ccpr_ros.core.drives.drive402 import Drive402, Event, GOAL_OF, Phase
from ccpr_ros.core.drives.frames import DriveStatus
from ccpr_ros.core.drives.sdo import read, SdoJob
from ccpr_ros.core.rig.errors import DriveError

ENABLE_TIMEOUT = 1.0  # [s] all drives must reach Operation Enabled this soon after ~/enable
_UNDER_WAY = (Phase.CONFIRMING, Phase.CONFIRMED, Phase.ENABLING)


@dataclasses.dataclass(frozen=True)
class Feedback:
    """Winch state from the latest TPDOs, in SI.

    :ivar theta: winch angles [rad] (absolute after homing, else encoder angles from power-on).
    :ivar theta_dot: winch speeds [rad/s]: the drive's velocity actual (0x606C) where mapped,
        else successive positions over the measured time between their SYNCs.
    :ivar torque: drum torque [N m]: measured (torque actual, if mapped) else NaN.
    :ivar homed: whether ``theta`` is absolute.
    :ivar sync: number of the SYNC the newest sample belongs to.
    :ivar theta_ddot: winch accelerations [rad/s^2] from successive speeds (for the tension
        estimate).
    """

    theta: np.ndarray
    theta_dot: np.ndarray
    torque: np.ndarray
    homed: bool
    sync: int
    theta_ddot: np.ndarray



class DriveGroup:
    """The rig's :class:`~.drive402.Drive402` in joint order (iterable and indexable)."""

    def __init__(self, nodes: list[Drive402]) -> None:
        self.nodes = nodes
        #: each drive's status, in one list the frame decoder writes to (renewed in place)
        self.statuses: list[DriveStatus] = [n.status for n in nodes]
        self.theta_raw = np.zeros(len(nodes))  # [rad] encoder angles of the newest samples

    @classmethod
    def of(cls, node_ids: tuple[int, ...], joints, units, tpdo_size: int) -> DriveGroup:
        """One :class:`~.drive402.Drive402` per node id, for the joint of the same place, with
        its :class:`~.units.DeviceUnits` scales (position, velocity, torque per device unit)."""
        ones = np.ones(len(node_ids))
        scales = zip(units.position_from_dev(ones).tolist(),
                     units.velocity_from_dev(ones).tolist(), units.torque_from_dev(ones).tolist())
        return cls([Drive402(DriveStatus(nid, joints[i]), next(scales), tpdo_size)
                    for i, nid in enumerate(node_ids)])

    def __iter__(self) -> Iterator[Drive402]:
        return iter(self.nodes)

    def __len__(self) -> int:
        return len(self.nodes)

    def __getitem__(self, i: int) -> Drive402:
        return self.nodes[i]

    def renew(self) -> None:
        """A new boot: fresh statuses (nothing from before it is the winches' state)."""
        for i, node in enumerate(self.nodes):
            self.statuses[i] = node.renew()

    # ------------------------------------------------------------------ joint phase
    def fire(self, event: Event, now: float | None) -> None:
        """Fire ``event`` on every drive."""
        for node in self.nodes:
            node.fire(event, now)

    @property
    def phase(self) -> Phase:
        """The drives' joint phase. Every event but a drive's own mode confirmation is fired on
        all drives at once, so they share their phase, but for one drive confirmed while another
        still confirms (both under way to enabled, with the same goal); the first drive's phase
        says it (cheap: this is asked several times per cycle)."""
        return self.nodes[0].phase

    @property
    def enabled(self) -> bool:
        """Every drive enabled: commands go through."""
        return self.nodes[0].phase is Phase.ENABLED

    @property
    def enabling(self) -> bool:
        """An enable is under way (mode check, CiA 402 switch-on)."""
        return self.nodes[0].phase in _UNDER_WAY

    @property
    def goal_enabled(self) -> bool:
        """The drives are to be in Operation Enabled (switching on or enabled)."""
        return GOAL_OF[self.nodes[0].phase] is Goal.ENABLED

    @property
    def configuring(self) -> bool:
        """An SDO job (configuration, mode read, park) is running."""
        return any(n.job is not None for n in self.nodes)

    @property
    def configs(self) -> dict[int, DriveConfig | DriveError]:
        """What configuring each drive found (or the error), by node id."""
        return {n.status.node_id: n.config for n in self.nodes if n.config is not None}

    def without_sample(self) -> list[int]:
        """Node ids of the drives that sent no TPDO yet."""
        return [d.node_id for d in self.statuses if d.sync_of_sample < 0]

    # ------------------------------------------------------------------ enable
    def enable_problem(self, external_watchdog: bool) -> str | None:
        """Why a drive cannot be enabled now, or ``None``."""
        stale = self.without_sample()
        if stale:
            return f'no TPDO yet from drive(s) {stale}'
        if not external_watchdog:
            missing = [f'{n.who} lacks {" and ".join(n.config.failsafe_missing)}'
                       for n in self.nodes
                       if isinstance(n.config, DriveConfig) and n.config.failsafe_missing]
            if missing:
                return (f'{"; ".join(missing)}: with this computer or the bus gone it would '
                        f'keep its last target with nobody watching. Set '
                        f'can.failsafe.external_watchdog: true only if another watchdog stops '
                        f'the drives')
        local = [d for d in self.statuses if not d.remote]
        if local:
            return '; '.join(f'{d.who} is in local control (statusword 0x{d.statusword:04X}, '
                             f'bit 9 = 0): switch it to remote (fieldbus) control' for d in local)
        if self.configuring:
            return 'a drive is being configured, try again in a moment'
        return None

    def start_enable(self, spec, send, timeout: float, retries: int, now: float) -> None:
        """~/enable: every drive reads its mode on 0x6061 (``spec``: modes display) first."""
        for node in self.nodes:
            node.fire(Event.ENABLE, now)
            plan = _single_read('modes display', spec.index, spec.subindex, spec.code)
            node.start_job('mode', plan, send, timeout, retries)

    def mode_confirmed(self, node: Drive402, now: float) -> None:
        """A drive showed its mode: once every drive has, switch them all on."""
        if node.phase is not Phase.CONFIRMING:
            return  # the enable was called off meanwhile
        node.fire(Event.MODE_CONFIRMED, now)
        if all(n.phase is Phase.CONFIRMED for n in self.nodes):
            self.fire(Event.SWITCH_ON, now)

    def all_operation_enabled(self) -> bool:
        """Switching on, and every drive has reached Operation Enabled."""
        return self.nodes[0].phase is Phase.ENABLING and all(
            d.state is State.OPERATION_ENABLED for d in self.statuses)

    def enable_overdue(self, now: float) -> str | None:
        """What is stuck when the switch-on takes longer than :data:`ENABLE_TIMEOUT`."""
        lead = self.nodes[0]
        if lead.phase is not Phase.ENABLING or not now - lead.since > ENABLE_TIMEOUT:
            return None
        stuck = [f'{d.node_id}: {d.state.value if d.state else "unknown"}'
                 for d in self.statuses if d.state is not State.OPERATION_ENABLED]
        return (f'not all drives reached Operation Enabled within {ENABLE_TIMEOUT:g} s '
                f'({", ".join(stuck)})')

    @property
    def enabled_since(self) -> float | None:
        """When the drives were enabled (commands older than that are stale)."""
        return self.nodes[0].since

    # ------------------------------------------------------------------ each cycle
    def poll_jobs(self, now: float) -> Iterator[tuple[Drive402, str, SdoJob]]:
        """Advance every drive's SDO job: ``(drive, purpose, job)`` of those that ended."""
        for node in self.nodes:
            ended = node.poll_job(now)
            if ended is not None:
                yield node, ended[0], ended[1]

    def count_answers(self, sync_no: int) -> None:
        """Before a SYNC: each drive counts a TPDO missing for the last one."""
        for node in self.nodes:
            node.count_answers(sync_no)

    def controlwords(self, now: float) -> list[int]:
        """This cycle's controlword of each drive."""
        return [n.controlword(now) for n in self.nodes]

    def feedback(self, sync_times: np.ndarray, period: float, decoder, offsets: np.ndarray | None,
                 renew: bool) -> Feedback | None:
        """Feedback from each drive's newest TPDO (plain floats: this runs every cycle); None
        when no drive sent a newer one (unless ``renew``) or one has sent none yet.

        :param decoder: the frame decoder (which quantities the TPDOs carry).
        :param offsets: the winch offsets (``None``: not homed, the angles stay raw).
        """
        nodes = self.nodes
        if any(d.sync_of_sample < 0 for d in self.statuses):
            return None
        changed = renew
        for node in nodes:
            if node.take_sample(sync_times, period, decoder.has_velocity):
                changed = True
        if not changed:
            return None
        self.theta_raw = np.array([n.theta_raw for n in nodes])
        if decoder.has_torque:
            torque = np.array([n.status.torque_dev * n.torque_scale for n in nodes])
        else:
            torque = np.full(len(nodes), np.nan)
        homed = offsets is not None
        theta = self.theta_raw + offsets if homed else self.theta_raw.copy()
        return Feedback(theta=theta, theta_dot=np.array([n.rate for n in nodes]), torque=torque,
                        homed=homed, sync=max(n.prev_sync for n in nodes),
                        theta_ddot=np.array([n.accel for n in nodes]))


def _single_read(what: str, index: int, subindex: int, fmt: str):
    return (yield read(what, index, subindex, fmt))


__all__ = ['DriveGroup', 'ENABLE_TIMEOUT', 'Feedback']
