"""What the controller node tells any monitor on the bus: Controller_Status and
Controller_Estimates every ``status_every`` cycles, the CiA 301 heartbeat every
:data:`HEARTBEAT_PERIOD_S`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ehs_rt.can.codec import Codecs
from ehs_rt.runtime.bus_port import BusPort
from ehs_rt.runtime.stats import LoopStats
from ehs_rt.runtime.supervisor import State, Supervisor

if TYPE_CHECKING:
    from ehs_rt.runtime.contracts import Controller

__all__ = ["HEARTBEAT_PERIOD_S", "TELEMETRY_NEEDS", "Telemetry"]

#: the controller's heartbeat period [s] (CiA 301 producer heartbeat, 100 ms)
HEARTBEAT_PERIOD_S = 0.1
#: NMT states of the controller's heartbeat
NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 5, 127

#: the messages and signals this peer packs
TELEMETRY_NEEDS = {
    "Controller_Status": ("State", "FaultCode", "TrackingError", "Overruns"),
    "Controller_Estimates": ("x2_hat", "xe1_hat", "xe2_hat"),
    "Heartbeat_Controller": ("NMTState",),
}


def _clip(x: float, lim: float) -> float:
    if not math.isfinite(x):
        return 0.0
    return min(max(x, -lim), lim)


class Telemetry:
    """Status, estimates and heartbeat of the controller node.

    :param status_every: cycles between two Controller_Status / Estimates.
    :param wall_period_s: the wall-clock cycle [s] (the heartbeat is on the wall clock).
    """

    def __init__(self, codecs: Codecs, port: BusPort, sv: Supervisor, ctrl: Controller,
                 stats: LoopStats, status_every: int, wall_period_s: float) -> None:
        self.status = codecs["Controller_Status"]
        self.est = codecs["Controller_Estimates"]
        self.hb = codecs["Heartbeat_Controller"]
        self.i_st_state = self.status.index("State")
        self.i_st_fault = self.status.index("FaultCode")
        self.i_st_e1 = self.status.index("TrackingError")
        self.i_st_over = self.status.index("Overruns")
        self.i_est_x2 = self.est.index("x2_hat")
        self.i_est_xe1 = self.est.index("xe1_hat")
        self.i_est_xe2 = self.est.index("xe2_hat")
        self.i_hb = self.hb.index("NMTState")
        self.port = port
        self.sv = sv
        self.ctrl = ctrl
        self.stats = stats
        self.status_every = status_every
        self.heartbeat_every = max(1, int(round(HEARTBEAT_PERIOD_S / wall_period_s)))
        self.counters = [0, 0]         #: E2E counters of status, estimates

    def cycle(self, k: int, e1: float) -> None:
        """Cycle k's telemetry (``e1`` [m]: the tracking error of the step)."""
        if k % self.status_every == 0:
            self.send_status(e1)
        if k % self.heartbeat_every == 0:
            self.hb.values[self.i_hb] = NMT_OPERATIONAL if self.sv.state == State.ACTIVE \
                else NMT_PRE_OPERATIONAL
            self.port.send_codec(self.hb, 0)

    def send_status(self, e1: float) -> None:
        sv = self.sv
        v = self.status.values
        v[self.i_st_state] = int(sv.state)
        v[self.i_st_fault] = int(sv.fault if sv.state == State.FAULT else 0)
        v[self.i_st_e1] = min(max(e1, -0.0032768), 0.0032767)
        v[self.i_st_over] = min(self.stats.overruns, 65535)
        c = self.counters
        c[0] = self.port.send_codec(self.status, c[0])
        ctrl = self.ctrl
        v = self.est.values
        v[self.i_est_x2] = _clip(float(ctrl.x2_hat[0]), 3.2767)
        v[self.i_est_xe1] = _clip(float(ctrl.xe1_hat[0]), 32.767)
        v[self.i_est_xe2] = _clip(float(ctrl.xe2_hat[0]), 327.67)
        c[1] = self.port.send_codec(self.est, c[1])

    def warm_up(self) -> None:
        for codec in (self.status, self.est, self.hb):
            codec.pack(0)
