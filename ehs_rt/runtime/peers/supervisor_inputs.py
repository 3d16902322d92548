"""The optional supervisor node's frames: EStop (to the safety supervisor) and Setpoint
(to the reference source, when the loop follows setpoints)."""

from __future__ import annotations

from typing import Protocol

import can

from ehs_rt.can.codec import Codecs
from ehs_rt.can.validator import FrameValidator
from ehs_rt.runtime.bus_port import NOTHING, FrameTable
from ehs_rt.runtime.supervisor import Supervisor

__all__ = ["SUPERVISOR_NEEDS", "SetpointSink", "SupervisorInputs"]

#: the messages and signals this peer decodes
SUPERVISOR_NEEDS = {
    "EStop": ("Command",),
    "Setpoint": ("PositionRef", "VelocityRef"),
}


class SetpointSink(Protocol):
    """Where a valid Setpoint goes (the loop's reference source)."""

    def receive(self, k: int, position: float, velocity: float) -> None: ...


class SupervisorInputs:
    """EStop and Setpoint frames of a supervisor node."""

    def __init__(self, codecs: Codecs, validator: FrameValidator, sv: Supervisor,
                 setpoints: SetpointSink) -> None:
        self.estop = codecs["EStop"]
        self.setpoint = codecs["Setpoint"]
        self.i_estop = self.estop.index("Command")
        self.i_set_pos = self.setpoint.index("PositionRef")
        self.i_set_vel = self.setpoint.index("VelocityRef")
        self.validator = validator
        self.sv = sv
        self.setpoints = setpoints

    def register(self, table: FrameTable) -> None:
        table.register(self.estop.frame_id, self.on_estop)
        table.register(self.setpoint.frame_id, self.on_setpoint)

    def on_estop(self, msg: can.Message, k: int, n: int, now_s: float, before_sync: bool) -> int:
        codec = self.validator.feed(msg, now_s)
        if codec is not None:
            self.sv.estop(n, int(codec.values[self.i_estop]))
        return NOTHING

    def on_setpoint(self, msg: can.Message, k: int, n: int, now_s: float,
                    before_sync: bool) -> int:
        codec = self.validator.feed(msg, now_s)
        if codec is not None:
            v = codec.values
            self.setpoints.receive(k, float(v[self.i_set_pos]), float(v[self.i_set_vel]))
        return NOTHING
