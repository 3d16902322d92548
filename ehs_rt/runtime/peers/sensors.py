"""The sensor nodes' side of the loop: LVDT_Position and Pressure decoded into the latest
samples, the recent samples at their instants, their interpolation to the controller's
t_k grid (docs/design.md, "The cycle", step 2), and the fresh samples handed to the
supervisor's plausibility monitors (docs/safety.md)."""

from __future__ import annotations

from typing import Any, Callable

import can
import numpy as np

from ehs_rt.can.codec import Codec, Codecs
from ehs_rt.runtime.bus_port import GOT_POSITION, GOT_PRESSURE, NOTHING, FrameTable
from ehs_rt.runtime.samples import NEVER, RecentSamples, SampleCycles
from ehs_rt.runtime.supervisor import Supervisor

__all__ = ["SensorInputs", "SENSOR_NEEDS"]

#: the messages and signals this peer decodes
SENSOR_NEEDS = {
    "LVDT_Position": ("Position", "SensorFault", "OutOfRange"),
    "Pressure": ("P_A", "P_B", "P_S"),
}

#: a sensor frame's validated codec for cycle k, or None (the sampling strategy's rule)
SensorValidate = Callable[[can.Message, int, float, bool], "Codec | None"]


class SensorInputs:
    """LVDT + pressure transducer nodes.

    :param codecs: the CAN layer's codecs (``LVDT_Position``, ``Pressure``).
    :param x3_per_pa: the nominal model's A / m [m/(s^2 Pa)]: x3 = A P_L / m (5).
    :param cycles: the cycles of the last samples (shared with the sampling strategy).
    :param validate: the sampling strategy's rule for a sensor frame of cycle k.
    """

    def __init__(self, codecs: Codecs, x3_per_pa: float, cycles: SampleCycles,
                 validate: SensorValidate) -> None:
        self.lvdt = codecs["LVDT_Position"]
        self.pres = codecs["Pressure"]
        self.i_pos = self.lvdt.index("Position")
        self.i_sfault = self.lvdt.index("SensorFault")
        self.i_oor = self.lvdt.index("OutOfRange")
        self.i_pa = self.pres.index("P_A")
        self.i_pb = self.pres.index("P_B")
        self.i_ps = self.pres.index("P_S")
        self.x3_per_pa = x3_per_pa
        self.cycles = cycles
        self.validate = validate
        self.y = 0.0                   #: latest valid position [m]
        self.p_a = 0.0                 #: latest valid chamber pressures [Pa]
        self.p_b = 0.0
        self.p_s = 0.0                 #: latest valid supply pressure [Pa] (plausibility)
        self.x3 = 0.0                  #: x3 of the latest pressures [m/s^2]
        self.out_of_range = False
        # the sample window of the cycle (SYNC sent to the frames collected) in plant
        # seconds: a sensor answering SYNC sampled somewhere in it (0 for a lockstep
        # plant, which samples at its SYNC whatever the wall clock did)
        self.window_s_per_ns = 0.0
        self.window_s = 0.0
        # the last fresh positions and x3 at their plant-time instants [ns x time scale]:
        # carried to the t_k grid (to_grid), a recovery's velocity
        self.y_recent = RecentSamples(3)
        self.x3_recent = RecentSamples(2)

    def register(self, table: FrameTable) -> None:
        """Consume both sensor frames."""
        table.register(self.lvdt.frame_id, self.on_position)
        table.register(self.pres.frame_id, self.on_pressure)

    @property
    def seen_both(self) -> bool:
        """Has each sensor sent a valid sample yet?"""
        return self.cycles.y > NEVER and self.cycles.p > NEVER

    def on_position(self, msg: can.Message, k: int, n: int, now_s: float,
                    before_sync: bool) -> int:
        codec = self.validate(msg, k, now_s, before_sync)
        if codec is None:
            return NOTHING
        v = codec.values
        if v[self.i_sfault]:
            return NOTHING  # the transducer says the value is bad: treat as missing
        self.y = float(v[self.i_pos])
        self.out_of_range = bool(v[self.i_oor])
        self.cycles.y = k
        return GOT_POSITION

    def on_pressure(self, msg: can.Message, k: int, n: int, now_s: float,
                    before_sync: bool) -> int:
        codec = self.validate(msg, k, now_s, before_sync)
        if codec is None:
            return NOTHING
        v = codec.values
        self.p_a = float(v[self.i_pa])
        self.p_b = float(v[self.i_pb])
        self.p_s = float(v[self.i_ps])
        self.x3 = (self.p_a - self.p_b) * self.x3_per_pa  # x3 = A P_L / m (5)
        self.cycles.p = k
        return GOT_PRESSURE

    def judge(self, sv: Supervisor, n: int, ctrl: Any, x1d: float, x1d_dot: float) -> None:
        """Hand this cycle's fresh samples to the supervisor's plausibility monitors
        (docs/safety.md) before the control step: the raw position and it on the
        controller's grid (``ctrl.y_in``), the pressures, with the observer's velocity
        ``ctrl.x2_hat`` [m/s] and the reference ``x1d`` [m], ``x1d_dot`` [m/s]. A fault
        latches here; the step that follows sends nothing live."""
        x2 = float(ctrl.x2_hat[0])
        if ctrl.have_y_in[0]:
            sv.check_position(n, self.y, float(ctrl.y_in[0]), x2, x1d, x1d_dot, self.window_s)
        if ctrl.have_x3_in[0]:
            sv.check_pressure(n, self.p_a, self.p_b, self.p_s, x1d_dot, x2)

    def keep(self, k: int, t_plant: int, window_ns: int = 0) -> None:
        """The fresh samples of cycle k at their plant time [ns x time scale], taken within
        ``window_ns`` [wall ns] after the SYNC."""
        self.window_s = window_ns * self.window_s_per_ns
        if self.cycles.y == k:
            self.y_recent.push(self.y, t_plant, k)
        if self.cycles.p == k:
            self.x3_recent.push(self.x3, t_plant, k)

    def to_grid(self, k: int, deadline_ns: int, dt: float, x2_hat: np.ndarray,
                y_in: np.ndarray, x3_in: np.ndarray) -> None:
        """Carry cycle k's samples, taken ``dt`` [s] after t_k (the SYNC's lateness), back
        to the controller's t_k grid, into its inputs ``y_in`` / ``x3_in``. t_k lies
        between the last two sample instants, so the samples are interpolated to it: the
        position through its last three samples (a parabola: it moves fast and bends), x3
        through its last two (it moves with the spool). Each at its true instant: no
        estimate enters (the velocity estimate's error times the lateness would be position
        error the gains turn into command noise; docs/design.md, "Sample instants"). Without the
        earlier samples (start, a lost frame) the position goes back with the velocity
        estimate ``x2_hat[0]`` [m/s] and x3 stays."""
        if self.cycles.y == k:
            if self.y_recent.within(k, 3):
                y_in[0] = self.y_recent.at(deadline_ns)
            else:
                y_in[0] = self.y - dt * float(x2_hat[0])
        if self.cycles.p == k and self.x3_recent.within(k, 3):
            x3_in[0] = self.x3_recent.at(deadline_ns)
