"""CiA 408 device state machine (DSM) of the valve node, as Moog's valves implement it.

Control word bits (``Valve_Command.ControlWord``): bit0 D (enable: leave INIT), bit1 H
(hold), bit2 M (device mode active), bit3 R (reset fault, acts on its 0 -> 1 edge).

Healthy states follow the requested state; every transition between the present and the
requested state is processed at once (INIT -> DISABLED -> HOLD -> ACTIVE in one frame):

=================  ============  ==========================================
control word       requested     spool
=================  ============  ==========================================
D = 0              INIT          fail-safe position
D = 1, H = 0       DISABLED      fail-safe position
D = H = 1, M = 0   HOLD          HoldSetpoint
D = H = M = 1      ACTIVE        SpoolSetpoint
=================  ============  ==========================================

A fault moves the valve to FAULT_HOLD (hold setpoint) or FAULT_DISABLED (fail-safe spool),
chosen by the fault's reaction; from INIT or DISABLED a hold reaction is redirected to
FAULT_DISABLED (the valve was not holding). Fault states are latched: the control word can
only lower FAULT_HOLD to FAULT_DISABLED (H or D cleared), never raise the state. A rising
R edge (or an EStop RESET) clears the fault; the valve then takes the requested state.
"""

from __future__ import annotations

from ehs_rt.can.cia408 import DeviceState
from ehs_rt.can.cia408 import ValveFaultCode as FaultCode  # Valve_Status.FaultCode

#: control-word bits
CW_D, CW_H, CW_M, CW_R = 1, 2, 4, 8

FAULT_STATES = (DeviceState.FAULT_HOLD, DeviceState.FAULT_DISABLED)
#: states whose spool sits at the fail-safe position
FAILSAFE_STATES = (DeviceState.INIT, DeviceState.DISABLED, DeviceState.FAULT_DISABLED)
#: states whose spool follows the hold setpoint
HOLD_STATES = (DeviceState.HOLD, DeviceState.FAULT_HOLD)


def requested_state(control_word: int) -> DeviceState:
    """The healthy state a control word asks for (bits D, H, M; R is an event)."""
    if not control_word & CW_D:
        return DeviceState.INIT
    if not control_word & CW_H:
        return DeviceState.DISABLED
    if not control_word & CW_M:
        return DeviceState.HOLD
    return DeviceState.ACTIVE


class ValveDSM:
    """The state, the latched fault code and the R-bit edge detector."""

    def __init__(self) -> None:
        self.state = DeviceState.INIT
        self.fault_code = FaultCode.NONE
        self._last_r = False
        #: number of state changes (for tests and the status line)
        self.transitions = 0

    @property
    def faulted(self) -> bool:
        return self.state in FAULT_STATES

    def _set(self, state: DeviceState) -> None:
        if state != self.state:
            self.state = state
            self.transitions += 1

    def command(self, control_word: int) -> DeviceState:
        """Apply the control word of one valid Valve_Command; returns the new state."""
        r = bool(control_word & CW_R)
        r_edge = r and not self._last_r
        self._last_r = r
        requested = requested_state(control_word)
        if self.faulted:
            if not r_edge:
                if self.state == DeviceState.FAULT_HOLD and requested <= DeviceState.DISABLED:
                    self._set(DeviceState.FAULT_DISABLED)
                return self.state
            self.fault_code = FaultCode.NONE
        self._set(requested)
        return self.state

    def fault(self, code: FaultCode, hold: bool = False) -> DeviceState:
        """Enter FAULT_HOLD (``hold``) or FAULT_DISABLED; the first fault's code is kept.

        A second, disabling fault lowers FAULT_HOLD to FAULT_DISABLED.
        """
        if self.faulted:
            if not hold:
                self._set(DeviceState.FAULT_DISABLED)
            return self.state
        self.fault_code = code
        if hold and self.state in (DeviceState.HOLD, DeviceState.ACTIVE):
            self._set(DeviceState.FAULT_HOLD)
        else:
            self._set(DeviceState.FAULT_DISABLED)
        return self.state

    def reset(self) -> DeviceState:
        """EStop RESET: clear a latched fault (to DISABLED: wait for the next control word)."""
        if self.faulted:
            self.fault_code = FaultCode.NONE
            self._set(DeviceState.DISABLED)
        return self.state
