# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""CiA 402 power state machine: statusword decoding and the next controlword, without waiting.

canopen's ``BaseNode402`` drives the state machine with setters that busy-wait up to 0.8 s;
here the driver asks :func:`next_controlword` once per SYNC cycle which command moves each drive
one transition closer to where it should be, so nothing ever blocks.
"""

from __future__ import annotations

import enum


class State(enum.Enum):
    """Power states of CiA 402 (statusword bits 0-3, 5, 6)."""

    NOT_READY_TO_SWITCH_ON = 'not ready to switch on'
    SWITCH_ON_DISABLED = 'switch on disabled'
    READY_TO_SWITCH_ON = 'ready to switch on'
    SWITCHED_ON = 'switched on'
    OPERATION_ENABLED = 'operation enabled'
    QUICK_STOP_ACTIVE = 'quick stop active'
    FAULT_REACTION_ACTIVE = 'fault reaction active'
    FAULT = 'fault'


class Mode(enum.IntEnum):
    """Modes of operation (0x6060) the driver uses."""

    CSP = 8
    CSV = 9
    CST = 10


MODE_BY_NAME = {'csp': Mode.CSP, 'csv': Mode.CSV, 'cst': Mode.CST}
#: bit of each mode in the supported drive modes (0x6502)
SUPPORTED_MODE_BIT = {Mode.CSP: 7, Mode.CSV: 8, Mode.CST: 9}

# Controlword commands (bits 0-3 and 7); bit 8 (halt) is never set by this driver, because
# some drives refuse a mode change with halt set (doc/safety.md, "Drive layer: evidence").
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

SW_FAULT = 1 << 3
SW_WARNING = 1 << 7
SW_TARGET_REACHED = 1 << 10

# (mask, value, state): the CiA 402 statusword table
_STATE_TABLE = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

_STATUSWORD_OF = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}


def state_of(statusword: int) -> State | None:
    """Power state encoded in a statusword, or ``None`` for a pattern CiA 402 does not define."""
    for mask, value, state in _STATE_TABLE:
        if statusword & mask == value:
            return state
    return None


def statusword_of(state: State) -> int:
    """Statusword bits 0-6 of a state (bit 4 'voltage enabled' and bit 5 as the table says)."""
    return _STATUSWORD_OF[state]


class Goal(enum.Enum):
    """Where the driver wants a drive to be."""

    DISABLED = 'disabled'
    ENABLED = 'enabled'
    QUICK_STOP = 'quick stop'


def next_controlword(state: State | None, goal: Goal, fault_reset: bool = False) -> int:
    """Controlword that moves a drive in ``state`` one transition towards ``goal``.

    :param fault_reset: send the fault-reset edge when the drive is in Fault (the caller
        alternates it with 0 so the drive sees a rising edge on bit 7).
    """
    if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        return CW_FAULT_RESET if fault_reset and state is State.FAULT else CW_DISABLE_VOLTAGE
    if goal is Goal.QUICK_STOP:
        if state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            return CW_QUICK_STOP
        # not powered: keep it that way
        return CW_DISABLE_VOLTAGE
    if goal is Goal.DISABLED:
        if state is State.OPERATION_ENABLED:
            return CW_QUICK_STOP  # decelerate first, then Quick Stop Active -> disable voltage
        return CW_DISABLE_VOLTAGE
    # Goal.ENABLED
    if state is State.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN
    if state is State.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if state in (State.SWITCHED_ON, State.OPERATION_ENABLED):
        return CW_ENABLE_OPERATION
    if state is State.QUICK_STOP_ACTIVE:
        return CW_DISABLE_VOLTAGE  # leave quick stop through Switch On Disabled
    return CW_DISABLE_VOLTAGE


def transition(state: State, controlword: int, mode_ok: bool = True) -> State:
    """Drive-side CiA 402 transition for a received controlword (used by the emulator).

    Faults are entered by the caller; this only handles the controlword-driven transitions.
    """
    cmd = controlword & 0x8F
    disable_voltage = controlword & 0x02 == 0  # bit 1 low
    quick_stop = controlword & 0x06 == 0x02  # bit 1 high, bit 2 (quick stop, active low) low
    if state is State.FAULT:
        return State.SWITCH_ON_DISABLED if controlword & CW_FAULT_RESET else State.FAULT
    if state is State.NOT_READY_TO_SWITCH_ON:
        return State.SWITCH_ON_DISABLED
    if state is State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if cmd & 0x07 == 0x06 else state
    if state is State.READY_TO_SWITCH_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED
        # 0x07 and 0x0F both switch on; a held 0x0F enables on the next cycle
        return State.SWITCHED_ON if cmd & 0x07 == 0x07 else state
    if state is State.SWITCHED_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED
        if cmd & 0x07 == 0x06:
            return State.READY_TO_SWITCH_ON
        return State.OPERATION_ENABLED if cmd & 0x0F == 0x0F and mode_ok else state
    if state is State.OPERATION_ENABLED:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED
        if quick_stop:
            return State.QUICK_STOP_ACTIVE
        if cmd & 0x0F == 0x07:
            return State.SWITCHED_ON
        if cmd & 0x07 == 0x06:
            return State.READY_TO_SWITCH_ON
        return state
    if state is State.QUICK_STOP_ACTIVE:
        return State.SWITCH_ON_DISABLED if disable_voltage else state
    return state
