"""The valve-driver node: CiA 408 DSM, spool setpoint selection, command watchdog, monitor.

The node decides the spool setpoint (``Hydraulics.set_setpoint``) from its state:
ACTIVE -> the command's SpoolSetpoint, HOLD / FAULT_HOLD -> its HoldSetpoint,
INIT / DISABLED / FAULT_DISABLED -> the configured fail-safe position.

Watchdog (latching): armed by the first valid Valve_Command. Real-time mode: more than
``watchdog_s`` since the last valid command; lockstep: ``watchdog_cycles`` SYNC cycles in a
row without one. Either way -> FAULT_DISABLED (or FAULT_HOLD, ``watchdog_reaction``) with
FaultCode COMMAND_WATCHDOG, or COMMAND_E2E when frames kept arriving but none was valid.
Only a rising R bit (or EStop RESET) leaves the fault; resumed commands do not.

Spool monitor: in HOLD, ACTIVE and FAULT_HOLD, |setpoint - actual| above
``deviation_limit_pct`` for ``deviation_time_s`` -> FAULT_DISABLED, SPOOL_STUCK.
"""

from __future__ import annotations

import math

from firmware_sim.config import ValveConfig
from firmware_sim.dsm import HOLD_STATES, DeviceState, FaultCode, ValveDSM
from firmware_sim.faults import NodeFaults
from firmware_sim.hydraulics import Hydraulics

_MONITORED = (DeviceState.HOLD, DeviceState.ACTIVE, DeviceState.FAULT_HOLD)


class ValveNode:
    """One G761 valve behind its CAN bridge.

    :param cfg: ``[valve]``.
    :param hydraulics: spool + plant the valve drives.
    :param faults: this node's injected faults (``stuck`` acts here).
    :param lockstep: watchdog counts SYNC cycles (True) or seconds (False).
    """

    def __init__(self, cfg: ValveConfig, hydraulics: Hydraulics, faults: NodeFaults,
                 lockstep: bool) -> None:
        self.cfg = cfg
        self.hyd = hydraulics
        self.faults = faults
        self.dsm = ValveDSM()
        self.lockstep = lockstep
        self.spool_setpoint = 0.0  #: last valid SpoolSetpoint [%]
        self.hold_setpoint = 0.0  #: last valid HoldSetpoint [%]
        self.control_word = 0  #: last valid ControlWord
        self.commands = 0  #: valid commands applied
        self.rejects = 0  #: invalid Valve_Command frames (CRC, counter, range, length)
        self._armed = False
        self._last_valid = 0.0  # time [s] or SYNC index of the last valid command
        self._invalid_since_valid = False
        self._dev_since = math.nan
        self._timeout = float(cfg.watchdog_cycles if lockstep else cfg.watchdog_s)
        self._apply()

    def set_watchdog(self, timeout: float) -> None:
        """The command watchdog's limit: seconds in real time, SYNC cycles in lockstep (0:
        off). The CANopen valve takes it from its RPDO's event timer (0x1400:5)."""
        self._timeout = float(timeout)

    @property
    def state(self) -> DeviceState:
        """The CiA 408 device state."""
        return self.dsm.state

    @property
    def fault_code(self) -> FaultCode:
        return self.dsm.fault_code

    @property
    def target_pct(self) -> float:
        """The spool setpoint the present state selects [%]."""
        state = self.dsm.state
        if state == DeviceState.ACTIVE:
            return self.spool_setpoint
        if state in HOLD_STATES:
            return self.hold_setpoint
        return self.cfg.failsafe_pct

    def _apply(self) -> None:
        self.hyd.set_setpoint(self.target_pct)

    def command(self, control_word: int, spool_pct: float, hold_pct: float, clock: float) -> None:
        """A valid Valve_Command takes effect now. ``clock``: time [s] or SYNC index."""
        self.control_word = control_word
        self.spool_setpoint = spool_pct
        self.hold_setpoint = hold_pct
        self.dsm.command(control_word)
        self.commands += 1
        self._armed = True
        self._last_valid = clock
        self._invalid_since_valid = False
        self._apply()

    def rejected(self) -> None:
        """An invalid Valve_Command was received (counted, otherwise ignored)."""
        self.rejects += 1
        self._invalid_since_valid = True

    def fault(self, code: FaultCode, hold: bool = False) -> None:
        self.dsm.fault(code, hold)
        self._apply()

    def estop(self, stop: bool) -> None:
        """EStop STOP (``stop``) latches FAULT_DISABLED, RESET clears a latched fault."""
        if stop:
            self.fault(FaultCode.ESTOP)
        else:
            self.dsm.reset()
            self._apply()

    def watchdog(self, clock: float) -> bool:
        """Check the command watchdog at ``clock`` (time [s] or SYNC index); True if it fired."""
        if not self._armed or self._timeout <= 0 or self.dsm.faulted:
            return False
        gap = clock - self._last_valid
        expired = gap >= self._timeout if self.lockstep else gap > self._timeout
        if not expired:
            return False
        code = FaultCode.COMMAND_E2E if self._invalid_since_valid else FaultCode.COMMAND_WATCHDOG
        self.fault(code, hold=self.cfg.watchdog_reaction == "fault_hold")
        return True

    def watchdog_deadline(self) -> float:
        """Real time: the instant [s] the watchdog fires without another valid command."""
        if not self._armed or self._timeout <= 0 or self.dsm.faulted or self.lockstep:
            return math.inf
        return self._last_valid + self._timeout

    def monitor(self, t: float) -> None:
        """Injected spool sticking and the spool-deviation monitor, at simulated time ``t``."""
        if self.faults.any:
            f = self.faults.active("stuck", t)
            if f is not None and not self.hyd.stuck[0]:
                self.hyd.set_stuck(True, None if math.isnan(f.value) else f.value)
            elif f is None and self.hyd.stuck[0]:
                self.hyd.set_stuck(False)
                self._apply()
        limit_time = self.cfg.deviation_time_s
        if limit_time <= 0:
            return
        if (self.dsm.state in _MONITORED
                and abs(self.hyd.setpoint_pct - self.hyd.spool_pct) > self.cfg.deviation_limit_pct):
            if math.isnan(self._dev_since):
                self._dev_since = t
            elif t - self._dev_since >= limit_time:
                self._dev_since = math.nan
                self.fault(FaultCode.SPOOL_STUCK)
        else:
            self._dev_since = math.nan
