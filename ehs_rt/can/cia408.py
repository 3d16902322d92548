"""CiA 408 meanings on this bus (the ``VAL_`` tables of ``dbc/ehs.dbc``): one definition
for the controller and the valve node.

The tests hold these enums to the DBC's value tables.
"""

from __future__ import annotations

from enum import IntEnum


class DeviceState(IntEnum):
    """Valve device state machine state, ``Valve_Status.DeviceState``."""

    INIT = 0
    DISABLED = 1
    HOLD = 2
    ACTIVE = 3
    FAULT_HOLD = 4
    FAULT_DISABLED = 5


class ControlWord(IntEnum):
    """Control word of ``Valve_Command`` (bits D=1, H=2, M=4, R=8)."""

    INIT = 0
    DISABLED = 1
    HOLD = 3
    ACTIVE = 7
    DISABLED_RESET = 9
    HOLD_RESET = 11
    ACTIVE_RESET = 15


class ValveFaultCode(IntEnum):
    """The valve's latched fault, ``Valve_Status.FaultCode`` (first one wins)."""

    NONE = 0
    COMMAND_WATCHDOG = 1  # no valid Valve_Command for the watchdog time
    COMMAND_E2E = 2  # commands kept arriving in that time, but none was valid
    SPOOL_STUCK = 3  # spool monitor: |setpoint - actual| over the limit for too long
    ESTOP = 4  # EStop STOP frame
    INTERNAL = 5
