# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Enable, disable, fault reset and the stop before a disable, for all four drives at once.

The sequencing the services ask for (``~/enable``, ``~/reset_faults``, lifecycle deactivate):
what must hold before an enable (booted, nothing latched, homed, every drive fit: see
:meth:`.group.DriveGroup.enable_problem`), the mode check on 0x6061 that precedes the switch-on,
which trips a reset clears and whether the drives are disabled after it, and the controlled
stop that disables once the carrier is held. The cycle (:class:`~.master.CanMaster`) walks the
drives through the CiA 402 transitions these start.
"""

from __future__ import annotations

import logging

from ccpr_ros.core.drives.drive402 import Cause, Drive402, Event
from ccpr_ros.core.drives.sdo import SdoJob
from ccpr_ros.core.safety import supervisor as safety

logger = logging.getLogger(__name__)


class EnableSequence:
    """The joint enable, disable and reset of the master's drives.

    :param master: the :class:`~.master.CanMaster` whose drives it enables.
    """

    def __init__(self, master) -> None:
        self.master = master
        self.disable_when_held = False  # stop_and_disable: disable once the carrier is held

    def request(self, enable: bool) -> tuple[bool, str]:
        """``~/enable``: start enabling (mode confirmed on 0x6061, switch on, enable operation)
        or disabling (quick stop, disable voltage, brakes). Returns at once; the cycle walks
        the drives through the transitions."""
        master = self.master
        sup, nodes = master.supervisor, master.nodes
        now = master.clock()
        if not enable:
            sup.set_enabled(False, now)
            nodes.fire(Event.QUICK_STOP if sup.state is safety.State.FAULTED
                       else Event.DISABLE, now)
            return True, 'disabling: quick stop, then disable voltage (brakes hold)'
        problem = self.problem()
        if problem is not None:
            return False, f'cannot enable: {problem}'
        if nodes.enabling or nodes.enabled:
            return True, 'already enabled' if nodes.enabled else 'already enabling'
        settings = master.settings
        nodes.start_enable(master.profile.objects['modes_display'], master.send,
                           settings.sdo_timeout, settings.sdo_retries, now)
        return True, 'enabling: mode confirmed on 0x6061, then the drives switch on'

    def problem(self) -> str | None:
        """Why the drives cannot be enabled now, or ``None``."""
        master = self.master
        sup, settings, home = master.supervisor, master.settings, master.home
        if not master.network.booted:
            return f'the drives did not boot: {master.network.error}'
        if sup.trips:
            return 'faults latched (call ~/reset_faults): ' + sup.fault_text()
        if home.offsets is None:
            where = [round(float(v), 4) for v in settings.home_position]
            extra = f' ({home.message})' if home.message else ''
            return (f'winches not homed{extra}; place the carrier at {where} m '
                    f'(can.homing.position) and call ~/set_home')
        return master.nodes.enable_problem(settings.external_watchdog)

    def mode_checked(self, node: Drive402, job: SdoJob, now: float) -> None:
        """A drive's mode read on 0x6061 ended: the enable goes on only in the configured mode
        (a drive in another one would ignore its targets)."""
        master = self.master
        mode = master.mode
        if job.error is not None or job.result != int(mode):
            why = job.error if job.error is not None else (
                f'{node.who} shows mode {job.result} on 0x6061, not {int(mode)} '
                f'({mode.name}): it would ignore its targets')
            master.trip(node.status, Cause.ENABLE, str(why))
        else:
            master.nodes.mode_confirmed(node, now)

    def activate(self, now: float, feedback) -> None:
        """Every drive reached Operation Enabled: commands may go through, unless a set-point
        is too far from its winch (``feedback``: the latest, for the winch angles)."""
        master = self.master
        jump = master.commands.setpoint_jump(feedback.theta)
        limit = master.settings.max_setpoint_jump
        if jump is not None and jump[1] > limit:
            master.trip(master.drives[jump[0]], Cause.ENABLE, f'winch_setpoint is '
                        f'{jump[1]:.3f} rad from the winch (more than can.max_setpoint_jump = '
                        f'{limit:g} rad)')
            return
        master.nodes.fire(Event.ACTIVATE, now)
        master.commands.following = False
        master.supervisor.set_enabled(True, now)

    def reset_faults(self, blocked: str | None = None) -> tuple[bool, str]:
        """``~/reset_faults``: clear the latched trips, fault-reset drives in Fault, configure
        a drive that rebooted again. With nothing latched, nothing changes.

        :param blocked: why the adapter knows a cause persists (a foreign publisher).
        """
        master = self.master
        sup, network = master.supervisor, master.network
        if not sup.trips:
            return True, 'no faults latched'
        if blocked:
            return False, f'not reset: {blocked}'
        rebooted = [n for n in master.nodes if n.status.rebooted]
        if rebooted:
            for node in rebooted:
                if node.job is None:
                    network.configure(node)
            network.reset_after_config = (blocked,)
            names = ', '.join(n.who for n in rebooted)
            return True, (f'configuring {names} again (SDO, PDOs, heartbeats); the faults clear '
                          f'when that is done: {sup.fault_text()}')
        return self.reset_latched(blocked)

    def reset_latched(self, blocked: str | None) -> tuple[bool, str]:
        """Clear the supervisor's trips; after a trip without a usable state the drives are
        disabled, and those in Fault get the fault-reset edge."""
        master = self.master
        sup = master.supervisor
        now = master.clock()
        uncontrolled = any(not t.controlled for t in sup.trips)
        if uncontrolled:
            sup.set_enabled(False, now)
        ok, message = sup.reset(now, blocked)
        if not ok:
            return ok, message
        for node in master.nodes:
            node.clear_faults(now, master.network.monitoring)
        if uncontrolled:
            master.nodes.fire(Event.FAULT_RESET, now)
            return True, message + '; drives disabled: call ~/enable'
        master.commands.following = False  # csp/csv: the set-points ramp in again from the stop
        return True, message

    def stop_and_disable(self) -> None:
        """Bring a moving carrier to rest with the supervisor's stop, then disable (lifecycle
        deactivate). Cycles must go on; the drives are disabled once the carrier is held."""
        master = self.master
        sup = master.supervisor
        if not master.nodes.enabled or sup.state is not safety.State.FOLLOWING:
            self.request(False)
            return
        self.disable_when_held = True
        sup.trip(Cause.STOP, 'controlled stop before disabling', master.clock(), source='driver')

    def disable_if_held(self, now: float) -> None:
        """Each cycle, after :meth:`stop_and_disable`: disable once the supervisor holds the
        carrier."""
        sup = self.master.supervisor
        if self.disable_when_held and sup.state is safety.State.HOLDING:
            self.disable_when_held = False
            self.request(False)
            sup.reset(now)
            logger.info('carrier stopped and held; drives disabled')


__all__ = ['EnableSequence']
