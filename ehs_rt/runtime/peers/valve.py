"""The valve node's side of the loop: Valve_Command packed and sent, Valve_Status decoded
for the supervisor, and the stall table (gaps between two commands: the time the valve went
without one)."""

from __future__ import annotations

import math
from typing import Callable

import can

from ehs_rt.can.codec import Codecs
from ehs_rt.can.validator import FrameValidator
from ehs_rt.runtime.bus_port import NOTHING, BusPort, FrameTable
from ehs_rt.runtime.events import StallTable
from ehs_rt.runtime.reference_source import ControlTime
from ehs_rt.runtime.supervisor import ControlWord, Supervisor

__all__ = ["VALVE_FULL_SCALE_V", "VALVE_NEEDS", "ValveLink"]

#: the G761's signal-conditioned input: 16384 counts = 100 % = +10 V
VALVE_FULL_SCALE_V = 10.0

#: the messages and signals this peer packs and decodes
VALVE_NEEDS = {
    "Valve_Command": ("ControlWord", "SpoolSetpoint", "HoldSetpoint"),
    "Valve_Status": ("DeviceState", "FaultCode"),
}


class ValveLink:
    """The G761 valve driver node (CiA 408 control word + spool setpoint in, device state
    and fault code out).

    :param hold_pct: ``[safety] hold_setpoint`` [% of full scale], sent in every command.
    :param stalls: the run's stall table (its threshold is plant time).
    :param time: the loop's control time (a stall is listed at its control time).
    """

    def __init__(self, codecs: Codecs, port: BusPort, validator: FrameValidator,
                 sv: Supervisor, now: Callable[[], int], hold_pct: float,
                 stalls: StallTable, time: ControlTime) -> None:
        self.cmd = codecs["Valve_Command"]
        self.status = codecs["Valve_Status"]
        self.i_word = self.cmd.index("ControlWord")
        self.i_spool = self.cmd.index("SpoolSetpoint")
        self.i_hold = self.cmd.index("HoldSetpoint")
        self.i_vstate = self.status.index("DeviceState")
        self.i_vcode = self.status.index("FaultCode")
        self.i_vspool = self.status.index("SpoolActual")
        self.port = port
        self.validator = validator
        self.sv = sv
        self.now = now
        self.hold_pct = hold_pct
        self.spool_per_volt = 100.0 / VALVE_FULL_SCALE_V
        self.counter = 0
        self.spool_pct = math.nan      #: last Valve_Status SpoolActual [%]
        self.last_word = int(ControlWord.DISABLED)
        self.u = 0.0                   #: the last command sent [V]
        self.u_before = 0.0            #: the command sent before it [V]
        self.t_cmd_ns = 0              #: when the last command went out
        self.cmd_k = 0                 #: its deadline index
        self.cmd_n = 0                 #: cycles run before it
        self.stalls = stalls
        self.time = time
        # stall_ms is plant time: on the wall clock it is time_scale times longer (at time
        # scale 100 every 100 ms period would otherwise be a "stall")
        self.stall_ns = int(round(stalls.threshold_ms * 1e6 * time.wall_per_plant))

    def register(self, table: FrameTable) -> None:
        table.register(self.status.frame_id, self.on_status)

    def on_status(self, msg: can.Message, k: int, n: int, now_s: float, before_sync: bool) -> int:
        codec = self.validator.feed(msg, now_s)
        if codec is not None:
            v = codec.values
            self.sv.valve_status(n, int(v[self.i_vstate]), int(v[self.i_vcode]))
            self.spool_pct = float(v[self.i_vspool])
        return NOTHING

    def command(self, word: int, live: bool, u: float, k: int, cycles: int) -> int:
        """Send Valve_Command(k) with control word ``word``; the spool setpoint is ``u`` [V]
        in % of the valve's full scale, clipped to +-100 % (0 unless ``live``). ``cycles``:
        cycles run before this one. Returns the send instant [ns]; a gap since the last
        command longer than the threshold goes to the stalls (from the control time of the
        last command before the gap, the row's t)."""
        v = self.cmd.values
        v[self.i_word] = word
        v[self.i_spool] = min(max(u * self.spool_per_volt, -100.0), 100.0) if live else 0.0
        v[self.i_hold] = self.hold_pct
        self.counter = self.port.send_codec(self.cmd, self.counter)
        t_cmd = self.now()
        if t_cmd - self.t_cmd_ns > self.stall_ns and cycles:
            tm = self.time
            self.stalls.add(tm.index(self.cmd_k, self.cmd_n) * tm.T,
                            (t_cmd - self.t_cmd_ns) * 1e-6 / tm.wall_per_plant,
                            k - self.cmd_k - 1, cycles)
        self.last_word = word
        self.u_before = self.u
        self.u = u if live else 0.0
        self.t_cmd_ns = t_cmd
        self.cmd_k = k
        self.cmd_n = cycles
        return t_cmd

    def shutdown(self, repeats: int = 3) -> None:
        """Command DISABLED (hydraulic fail-safe spool), ``repeats`` times."""
        v = self.cmd.values
        v[self.i_word] = int(ControlWord.DISABLED)
        v[self.i_spool] = 0.0
        v[self.i_hold] = self.hold_pct
        for _ in range(repeats):
            self.counter = self.port.send_codec(self.cmd, self.counter)
        self.last_word = int(ControlWord.DISABLED)

    def fault_code_name(self, code: int) -> str:
        """A ``Valve_Status.FaultCode`` by its DBC name (e.g. COMMAND_WATCHDOG)."""
        spec = self.status.signals[self.i_vcode]
        return spec.choices.get(code, str(code))

    def warm_up(self) -> None:
        self.cmd.pack(0)
