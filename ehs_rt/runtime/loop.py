"""The SYNC-driven fixed-rate control loop (docs/design.md, "The cycle").

Cycle k, wall-clock deadline ``t_k = t_0 + k P`` on CLOCK_MONOTONIC (``P`` = T times the
time scale; the control law always steps with its nominal T):

1. wake at t_k (absolute-deadline sleep), send SYNC(k mod 256);
2. collect LVDT_Position(k) and Pressure(k) until ``t_k + sample_window P``, each receive
   timeout computed from that absolute deadline (in cyclic mode: drain what is queued and
   keep the newest valid sample, stale after ``stale_periods``); Valve_Status, EStop and
   Setpoint frames are handled whenever they arrive; every frame goes through the CAN
   layer's validator (id, length, CRC, counter, range);
3. supervisor checks and transitions, then one control step (a missing sample is
   predicted with the last innovation held, see :mod:`ehs_rt.runtime.supervisor`);
4. send Valve_Command(k) (the supervisor's command: the safe one from the cycle a fault
   is detected in); every ``status_every`` cycles Controller_Status and
   Controller_Estimates, every 100 ms the heartbeat;
5. one row into the recorder, one sample of each timing series into the statistics;
6. if t_{k+1} has passed: count the overrun and skip to the first future deadline (a
   wake-up whole periods late runs as the cycle of the last deadline passed); with a plant
   on the wall clock the controller runs a prediction-only step for each skipped deadline
   (:meth:`ControlLoop._predict`), so its time base stays the plant's.

Nothing here logs, allocates arrays or calls cantools per cycle: frames are the CAN layer's
precompiled codecs with preallocated messages, the controller steps preallocated arrays,
the row is a preallocated array and the reporter thread (:mod:`ehs_rt.runtime.daemon`)
prints. Python floats are the only per-cycle objects.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import can
import numpy as np

from ehs_rt.physics.params import PlantParams
from ehs_rt.runtime.columns import (
    COL_CONTROL_WORD, COL_COMPUTE_US, COL_CYCLE_US, COL_E1, COL_FAULT, COL_HAVE_P, COL_HAVE_Y,
    COL_K, COL_OVERRUNS, COL_P_A, COL_P_B, COL_REJECTS, COL_RX_WAIT_US, COL_S2C_US,
    COL_SPOOL_PCT, COL_STATE, COL_T, COL_U, COL_WAKE_LATE_US, COL_X1D, COL_X1D_DOT,
    COL_X2_HAT, COL_X3, COL_X3_HAT, COL_XE1_HAT, COL_XE2_HAT, COL_Y, COLUMNS)
from ehs_rt.runtime.events import STALL_BLAME_S, FaultEvent, Recovery, StallTable
from ehs_rt.runtime.reference_source import make_source, make_time
from ehs_rt.runtime.rejoin import Rejoin
from ehs_rt.runtime.samples import RecentSamples
from ehs_rt.runtime.sampling import make_sampling
from ehs_rt.runtime.settings import DaemonSettings, valve_watchdog_s
from ehs_rt.runtime.stats import LoopStats
from ehs_rt.runtime.supervisor import ControlWord, State, Supervisor, valve_code_name
from ehs_rt.timing.clock import SYSTEM_CLOCK, Clock, next_deadline

__all__ = ["COLUMNS", "CODEC_NEEDS", "ControlLoop", "Controller", "ErrorMetrics",
           "LoopResult", "Sink", "VALVE_FULL_SCALE_V"]

#: the G761's signal-conditioned input: 16384 counts = 100 % = +10 V
VALVE_FULL_SCALE_V = 10.0
#: the controller's heartbeat period [s] (CiA 301 producer heartbeat, 100 ms)
HEARTBEAT_PERIOD_S = 0.1
#: the run's "after 3 s" error figures start this long after ACTIVE [s]
METRICS_AFTER_S = 3.0
#: NMT states of the controller's heartbeat
NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 5, 127
#: most prediction-only steps run for one skip; a longer stall (0.2 s at 1 kHz) has long
#: tripped the valve's command watchdog and the valve-status timeout
PREDICT_MAX = 200


#: messages and signals the loop binds (:meth:`ControlLoop._bind_codecs`); the daemon
#: checks a DBC for them at start-up (``load_codecs(path, CODEC_NEEDS)``)
CODEC_NEEDS = {
    "SYNC": ("Counter",),
    "LVDT_Position": ("Position", "SensorFault", "OutOfRange"),
    "Pressure": ("P_A", "P_B", "P_S"),
    "Valve_Command": ("ControlWord", "SpoolSetpoint", "HoldSetpoint"),
    "Valve_Status": ("DeviceState", "FaultCode"),
    "Controller_Status": ("State", "FaultCode", "TrackingError", "Overruns"),
    "Controller_Estimates": ("x2_hat", "xe1_hat", "xe2_hat"),
    "EStop": ("Command",),
    "Setpoint": ("PositionRef", "VelocityRef"),
    "Heartbeat_Controller": ("NMTState",),
}


class Controller(Protocol):
    """What the loop needs from a controller of :mod:`ehs_rt.control` (one axis used)."""

    t: float
    u: np.ndarray
    x2_hat: np.ndarray
    xe1_hat: np.ndarray
    x3_hat: np.ndarray
    xe2_hat: np.ndarray
    e1: np.ndarray
    #: input columns the step reads (views, (n_axes,)): y [m], x3 [m/s^2], x1d [m],
    #: x1d' [m/s], have flags (1.0 / 0.0)
    y_in: np.ndarray
    x3_in: np.ndarray
    x1d_in: np.ndarray
    x1d_dot_in: np.ndarray
    have_y_in: np.ndarray
    have_x3_in: np.ndarray

    def reset(self, y0: np.ndarray, x3_0: np.ndarray) -> None: ...

    def step_in_place(self) -> np.ndarray: ...


class Sink(Protocol):
    """Where each cycle's row goes (the recorder's ring, or an in-memory array)."""

    def append(self, row: np.ndarray) -> None: ...


@dataclass
class LoopResult:
    """What a finished run reports."""

    cycles: int               #: cycles run (= rows recorded)
    last_cycle: int           #: index k of the last cycle run
    state: State
    fault_count: int
    last_fault: int
    rejects: int
    stats: LoopStats
    elapsed_s: float          #: wall-clock time from t_0 to the end of the last cycle
    metrics: dict[str, Any]


class ErrorMetrics:
    """Running RMS / max of e1 in ACTIVE, overall and after ``after_s`` (O(1) per cycle)."""

    def __init__(self, after_s: float = 3.0) -> None:
        self.after_s = after_s
        self.n = 0
        self.sum2 = 0.0
        self.max_abs = 0.0
        self.n_after = 0
        self.sum2_after = 0.0
        self.max_abs_after = 0.0

    def add(self, t_active: float, e: float) -> None:
        a = abs(e)
        self.n += 1
        self.sum2 += e * e
        if a > self.max_abs:
            self.max_abs = a
        if t_active >= self.after_s:
            self.n_after += 1
            self.sum2_after += e * e
            if a > self.max_abs_after:
                self.max_abs_after = a

    def as_dict(self) -> dict[str, Any]:
        return {
            "rms": math.sqrt(self.sum2 / self.n) if self.n else None,
            "max_abs": self.max_abs if self.n else None,
            "rms_after_3s": math.sqrt(self.sum2_after / self.n_after) if self.n_after else None,
            "max_abs_after_3s": self.max_abs_after if self.n_after else None,
            "active_cycles": self.n,
        }


class ControlLoop:
    """One controller node on one bus: the cycle of docs/design.md around a controller.

    :param bus: a python-can bus (receive filters set by the CAN layer).
    :param codecs: the CAN layer's precompiled codecs by message name.
    :param validator: the CAN layer's ``FrameValidator`` over ``codecs``.
    :param controller: a controller from ``ehs_rt.control.make_controller`` (n_axes = 1).
    :param reference: an object with ``evaluate(t) -> (x1d, x1d_dot)`` and
        ``sample(t_array)`` (control time t [s] since ACTIVE), or a
        :class:`SetpointReference` to follow Setpoint frames.
    :param settings: the daemon's validated tables (``[valve] watchdog_s`` of its file
        explains a fault after a stall).
    :param model: the controller's nominal plant (x3 = A (P_A - P_B) / m).
    :param clock: the loop's :class:`ehs_rt.timing.clock.Clock` (``monotonic_ns()``,
        ``sleep_until_ns(deadline_ns, spin_ns)``); default CLOCK_MONOTONIC, a test passes a
        :class:`ehs_rt.timing.clock.VirtualClock`.
    :param sink: receives one row (:data:`COLUMNS`) per cycle.
    :param on_cycle: called with the loop after every cycle, in the loop's thread (a test
        or harness hook: stop the loop, stall the clock, inject a fault at some cycle).
    """

    def __init__(self, bus: Any, codecs: Any, validator: Any, controller: Controller,
                 reference: Any, settings: DaemonSettings, model: PlantParams | None = None,
                 *, clock: Clock | None = None, sink: Sink | None = None,
                 on_cycle: Callable[[ControlLoop], None] | None = None) -> None:
        clock = clock if clock is not None else SYSTEM_CLOCK
        self.clock = clock
        self._now = clock.monotonic_ns
        self._sleep = clock.sleep_until_ns
        self.on_cycle = on_cycle
        #: the valve's command watchdog [s], only to explain a fault after a stall
        self.valve_watchdog_s = valve_watchdog_s(settings.raw)
        self.bus = bus
        self.codecs = codecs
        self.validator = validator
        self.ctrl = controller
        self.reference = reference
        self.settings = settings
        self.model = model or PlantParams()
        lp = settings.loop
        self.T = lp.period_s
        self.P = lp.wall_period_ns
        self.spin_ns = lp.spin_ns
        self.status_every = lp.status_every
        self.heartbeat_every = max(1, int(round(HEARTBEAT_PERIOD_S / (lp.period_s * lp.time_scale))))
        self.stats = LoopStats(lp.period_s * lp.time_scale)
        # valve-status timeout in control time: a time-scaled rig is a lockstep emulator,
        # whose Valve_Status comes every 10 SYNCs whatever the wall clock
        self.sv = Supervisor(settings.safety, settings.limits, lp.period_s)
        self.sink = sink
        self.columns = COLUMNS
        self.row = np.zeros(len(COLUMNS))
        self.metrics = ErrorMetrics(METRICS_AFTER_S)
        self.stop_event = threading.Event()
        self._x3_per_pa = self.model.A / self.model.m
        self._hold_pct = settings.safety.hold_setpoint
        self._spool_per_volt = 100.0 / VALVE_FULL_SCALE_V
        # controller inputs: the controller's own input columns (one axis), written in place
        c = controller
        self._y, self._x3, self._x1d, self._x1d_dot = c.y_in, c.x3_in, c.x1d_in, c.x1d_dot_in
        self._have_y, self._have_x3 = c.have_y_in, c.have_x3_in
        self._bind_codecs(codecs)
        # the strategies, chosen once: sample collection, reference source, control time
        self.sampling = make_sampling(self)
        self.rejoin = Rejoin(self.model, self.T, self._hold_pct / self._spool_per_volt)
        self.source = make_source(reference, self.T, self.rejoin)
        self.following_setpoints = self.source.follows_setpoints
        self.time = make_time(lp.reference_time)
        # a plant that moves with the wall clock (reference_time = "deadline"): a skipped
        # deadline is a period the plant moved on; the controller runs a prediction-only
        # step for it, so its time base (observers, command filters, gain schedule) stays
        # on the plant's; a lockstep plant ("cycle") waits for the next SYNC instead
        self._wall_plant = self.time.wall_plant
        # deadline time with SYNC-triggered sensors: they sample when SYNC reaches them,
        # i.e. when this loop sends it, which is t_k plus a wake-up / drain / send delay
        # dt that varies by tens to hundreds of us cycle to cycle; at up to 0.7 m/s each
        # us is ~0.5 um of position. The controller's discrete model (observers, filters)
        # lives on the t_k grid: the samples are carried back to t_k (_samples_to_grid)
        # and the reference taken at t_k; the recorded reference and e1 are at the sample
        # instant (x1d + dt x1d'). The trajectory's t = 0 is the ACTIVE cycle's sample instant.
        self._ref_at_sync = self._wall_plant and self.sampling.at_sync
        self._sync_s_per_ns = 1e-9 / lp.time_scale
        self._sync_late_ns = 0          #: SYNC(k) handed to the bus at t_k + this
        # latest valid samples
        self.y = 0.0
        self.p_a = 0.0
        self.p_b = 0.0
        self.p_s = 0.0
        self.x3 = 0.0
        self.out_of_range = False
        self.spool_pct = math.nan  # last Valve_Status SpoolActual [%]
        self.y_cycle = -(10**9)
        self.p_cycle = -(10**9)
        # the last fresh positions and x3 at their plant-time instants [ns x time scale]:
        # carried to the t_k grid (_samples_to_grid), a recovery's velocity (_recover)
        self._y_recent = RecentSamples(3)
        self._x3_recent = RecentSamples(2)
        self.k_active = 0               #: deadline of the ACTIVE cycle
        self.n_active = 0               #: cycles run before it
        self._i0_active = 0             #: its control-time index
        self.skip_predicted = 0         #: prediction-only steps run for skipped deadlines
        self.k = 0
        self.k_end = 0
        self.cycles = 0
        self.consecutive_overruns = 0
        self.t0_ns = 0
        self.reset_requests = 0
        self.late_frames = 0           #: sensor answers to an earlier SYNC, seen in cycle k
        self.tx_errors = 0             #: sends the bus refused (ENOBUFS, interface down)
        self.rx_errors = 0             #: receive errors
        self._reset_flag = False
        self._rejects_seen = 0
        self._last_word = int(ControlWord.DISABLED)
        self._e1 = 0.0
        self._u = 0.0
        self._u_before = 0.0            #: the command sent before the last one [V]
        self._t_cmd_ns = 0              #: when the last command went out
        # stalls (gaps between commands), faults and recoveries, for the run's summary
        self.stalls = StallTable(lp.stall_ms)
        # stall_ms is plant time: on the wall clock it is time_scale times longer (at time
        # scale 100 every 100 ms period would otherwise be a "stall")
        self._wall_per_plant = self.P / (self.T * 1e9)
        self._stall_ns = int(round(lp.stall_ms * 1e6 * self._wall_per_plant))
        self._cmd_k = 0                 #: deadline index of the last command sent
        self._cmd_n = 0                 #: cycles run before it
        self.faults: list[FaultEvent] = []
        self.recoveries: list[Recovery] = []
        self._blame_cycles = max(1, int(round(STALL_BLAME_S / self.T)))
        self.overrun_risks = 0          #: runs of overruns that reached half the budget
        self._overrun_risk_at = max(1, settings.safety.overrun_budget // 2)
        self._n = 0                     #: the supervisor's time of this cycle (see cycle)

    # ---- codecs ------------------------------------------------------------------------
    def _bind_codecs(self, codecs: Any) -> None:
        """Look up every codec and signal index once (never by name in the cycle)."""
        c = codecs
        self.c_sync = c["SYNC"]
        self.c_lvdt = c["LVDT_Position"]
        self.c_pres = c["Pressure"]
        self.c_cmd = c["Valve_Command"]
        self.c_vstat = c["Valve_Status"]
        self.c_status = c["Controller_Status"]
        self.c_est = c["Controller_Estimates"]
        self.c_estop = c["EStop"]
        self.c_set = c["Setpoint"]
        self.c_hb = c["Heartbeat_Controller"]
        self.i_pos = self.c_lvdt.index("Position")
        self.i_sfault = self.c_lvdt.index("SensorFault")
        self.i_oor = self.c_lvdt.index("OutOfRange")
        self.i_pa = self.c_pres.index("P_A")
        self.i_pb = self.c_pres.index("P_B")
        self.i_ps = self.c_pres.index("P_S")
        self.i_word = self.c_cmd.index("ControlWord")
        self.i_spool = self.c_cmd.index("SpoolSetpoint")
        self.i_hold = self.c_cmd.index("HoldSetpoint")
        self.i_vstate = self.c_vstat.index("DeviceState")
        self.i_vcode = self.c_vstat.index("FaultCode")
        self.i_vspool = self.c_vstat.index("SpoolActual")
        self.i_st_state = self.c_status.index("State")
        self.i_st_fault = self.c_status.index("FaultCode")
        self.i_st_e1 = self.c_status.index("TrackingError")
        self.i_st_over = self.c_status.index("Overruns")
        self.i_est_x2 = self.c_est.index("x2_hat")
        self.i_est_xe1 = self.c_est.index("xe1_hat")
        self.i_est_xe2 = self.c_est.index("xe2_hat")
        self.i_estop = self.c_estop.index("Command")
        self.i_set_pos = self.c_set.index("PositionRef")
        self.i_set_vel = self.c_set.index("VelocityRef")
        self.i_hb = self.c_hb.index("NMTState")
        self.id_lvdt = self.c_lvdt.frame_id
        self.id_pres = self.c_pres.frame_id
        self.id_vstat = self.c_vstat.frame_id
        self.id_estop = self.c_estop.frame_id
        self.id_set = self.c_set.frame_id
        self._counters = {"cmd": 0, "status": 0, "est": 0}

    # ---- requests from other threads ---------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current cycle (signal handlers call this)."""
        self.stop_event.set()

    def request_reset(self) -> None:
        """Ask FAULT -> READY at the next cycle (CLI / SIGUSR1); thread-safe."""
        self._reset_flag = True

    # ---- receive ----------------------------------------------------------------------
    def _handle(self, msg: Any, k: int, now_ns: int, before_sync: bool = False) -> int:
        """Validate and use one received frame. Returns 1 for LVDT(k), 2 for Pressure(k).

        ``before_sync``: the frame was queued before SYNC(k) went out (see
        :class:`ehs_rt.runtime.sampling.SyncSampling`: a late answer, not an E2E error).
        """
        fid = msg.arbitration_id
        now = now_ns * 1e-9
        if fid == self.id_lvdt or fid == self.id_pres:
            codec = self.sampling.sensor_codec(msg, k, now, before_sync)
            if codec is None:
                return 0
            v = codec.values
            if fid == self.id_lvdt:
                if v[self.i_sfault]:
                    return 0  # the transducer says the value is bad: treat as missing
                self.y = float(v[self.i_pos])
                self.out_of_range = bool(v[self.i_oor])
                self.y_cycle = k
                return 1
            self.p_a = float(v[self.i_pa])
            self.p_b = float(v[self.i_pb])
            self.p_s = float(v[self.i_ps])
            self.x3 = (self.p_a - self.p_b) * self._x3_per_pa  # x3 = A P_L / m (5)
            self.p_cycle = k
            return 2
        codec = self.validator.feed(msg, now)
        if codec is None:
            return 0
        v = codec.values
        if fid == self.id_vstat:
            self.sv.valve_status(self._n, int(v[self.i_vstate]), int(v[self.i_vcode]))
            self.spool_pct = float(v[self.i_vspool])
        elif fid == self.id_estop:
            self.sv.estop(self._n, int(v[self.i_estop]))
        elif fid == self.id_set:
            self.source.receive(k, float(v[self.i_set_pos]), float(v[self.i_set_vel]))
        return 0

    # ---- send -------------------------------------------------------------------------
    def _send(self, codec: Any, counter_key: str | None) -> None:
        if counter_key is None:
            codec.pack(0)
        else:
            n = self._counters[counter_key]
            codec.pack(n)
            self._counters[counter_key] = (n + 1) & 0xFF
        self._tx(codec.msg)

    def _tx(self, msg: Any) -> None:
        """Send; a bus error (ENOBUFS, interface down) is counted, never raised: the cycle
        goes on, the valve's watchdog and the sensor timeout take care of a dead bus."""
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1

    def _rx(self, timeout: float) -> Any:
        """Receive; a bus error is counted and reads as "nothing received"."""
        try:
            return self.bus.recv(timeout)
        except can.CanError:
            self.rx_errors += 1
            return None

    # ---- control time and reference ----------------------------------------------------
    def _index(self, k: int) -> int:
        """Control periods since the start at deadline ``k`` (:mod:`reference_source`)."""
        return self.time.index(k, self.cycles)

    def _i_active(self, k: int) -> int:
        """Control periods since ACTIVE at deadline ``k``."""
        return self.time.index(k, self.cycles) - self._i0_active

    def _t_active_row(self, k: int) -> float:
        """Control time of cycle k as the recording's ``t`` [s]."""
        return self.time.index(k, self.cycles) * self.T

    def _t_active(self, k: int) -> float:
        """Control time since ACTIVE [s]: deadlines x T (a real plant moves on during
        skipped deadlines), or cycles run x T (``reference_time = "cycle"``: a lockstep
        emulator's plant advances one T per SYNC, and a skipped deadline sends none)."""
        return self._i_active(k) * self.T

    def _reference(self, k: int) -> tuple[float, float]:
        """Reference of deadline k on the controller's grid (only in ACTIVE)."""
        return self.source.at(self._i_active(k))

    def _activate(self, k: int) -> None:
        """Bumpless start: observers seeded from the measured state, reference offset so it
        starts at the measured position, gain schedule time from now. After an automatic
        reset: :meth:`_recover` instead."""
        if self.sv.auto_resets > len(self.recoveries) and self.faults:
            self._recover(k)
            return
        self._y[0] = self.y
        self._x3[0] = self.x3
        self.ctrl.reset(self._y, self._x3)
        self.k_active = k
        self.n_active = self.cycles
        self._i0_active = self._index(k)
        late_s = self._sync_late_ns * self._sync_s_per_ns if self._ref_at_sync else 0.0
        self.source.start(k, self.y, late_s)

    def _recover(self, k: int) -> None:
        """ACTIVE again after an automatic reset: the observers seeded from the measured
        state as an equilibrium under the held command, the gain schedule's time and the
        trajectory going on in the run's time, with an offset that starts at the axis and
        decays (:mod:`ehs_rt.runtime.rejoin`); the recovery is logged."""
        fault = self.faults[-1]
        self.recoveries.append(Recovery(self._t_active_row(k), fault, self.cycles - fault.cycle))
        r = self._y_recent
        v = self.rejoin.velocity(r.values[-2], r.instants[-2] * self._sync_s_per_ns,
                                 r.values[-1], r.instants[-1] * self._sync_s_per_ns)
        # the position on the controller's t_k grid (see "deadline time" in __init__)
        y = self.y - self._sync_late_ns * self._sync_s_per_ns * v if self._ref_at_sync else self.y
        self._y[0] = y
        self._x3[0] = self.x3
        self.ctrl.reset(self._y, self._x3, self.ctrl.t)
        self.rejoin.seed(self.ctrl, v, self.x3)
        if self.following_setpoints:
            self.source.start(k, self.y, 0.0)
            return
        self.rejoin.left = 0
        x1d, x1d_dot = self._reference(k)
        x1d_ddot = (self._reference(k + 1)[1] - x1d_dot) / self.T
        self.rejoin.start(self._i_active(k), y, v, x1d, x1d_dot, x1d_ddot)

    def _samples_to_grid(self, k: int, deadline_ns: int) -> float:
        """The sensors sampled dt after t_k (the SYNC's lateness, see "deadline time" in
        __init__); the controller's discrete model lives on the t_k grid. t_k lies between
        the last two sample instants, so the samples are interpolated to it: the position
        through its last three samples (a parabola: it moves at up to 0.7 m/s and bends at
        up to ~10 m/s^2), x3 through its last two (it moves with the spool, up to a few
        hundred m/s^3). Each at its true instant: no estimate enters (the velocity estimate's
        error, ~5e-4 m/s, times 100 us of lateness is 0.05 um of position, which the shipped
        gains turn into ~0.5 V of command noise). Without the earlier samples (start, a lost
        frame) the position goes back with the velocity estimate and x3 stays. Returns dt [s].
        """
        dt = self._sync_late_ns * self._sync_s_per_ns
        if self.y_cycle == k:
            if self._y_recent.within(k, 3):
                self._y[0] = self._y_recent.at(deadline_ns)
            else:
                self._y[0] = self.y - dt * float(self.ctrl.x2_hat[0])
        if self.p_cycle == k and self._x3_recent.within(k, 3):
            self._x3[0] = self._x3_recent.at(deadline_ns)
        return dt

    # ---- skipped deadlines -------------------------------------------------------------
    def _skipped(self, first: int, missed: int) -> None:
        """The deadlines ``first .. first + missed - 1`` ran no cycle: for a plant that moved
        on meanwhile the controller is advanced over them (:meth:`_predict`)."""
        if self._wall_plant and self.sv.state == State.ACTIVE:
            self._predict(first, missed)

    def _predict(self, i0: int, n: int) -> None:
        """Prediction-only controller steps for the skipped deadlines ``i0 .. i0 + n - 1``
        (at most :data:`PREDICT_MAX`): no innovation (``have_y = have_x3 = False``), the
        command filters and the gain schedule advance one T each, and the controller's
        previous command is the one the plant held in that period: the last one sent, or
        the one before it for the periods that began before it went out (a stall between
        SYNC and the command). The computed commands were never sent."""
        hy, hx = self._have_y, self._have_x3
        hy[0] = hx[0] = False
        ctrl = self.ctrl
        u_sent = self._u
        u_before, t_cmd = self._u_before, self._t_cmd_ns
        t_i = self.t0_ns + i0 * self.P
        n = min(n, PREDICT_MAX)
        for i in range(i0, i0 + n):
            x1d, x1d_dot = self._reference(i)
            self._x1d[0] = x1d
            self._x1d_dot[0] = x1d_dot
            ctrl.u[0] = u_sent if t_cmd <= t_i else u_before  # the step's previous command
            ctrl.hold_in[0] = 1.0  # and it holds the valve: nothing is sent for this one
            ctrl.step_in_place()
            ctrl.hold_in[0] = 0.0
            t_i += self.P
        ctrl.u[0] = u_sent
        self.skip_predicted += n

    def _overran(self) -> None:
        """One more overrun in a row (the OVERRUN_BUDGET count; half of it: at risk)."""
        self.consecutive_overruns += 1
        if self.consecutive_overruns == self._overrun_risk_at:
            self.overrun_risks += 1

    # ---- the cycle ---------------------------------------------------------------------
    def cycle(self, k: int, deadline_ns: int) -> None:
        """Run cycle ``k`` whose deadline is ``deadline_ns``: the six steps of the module's
        docstring (the sixth, the next deadline, is :meth:`run`'s).

        With a plant on the wall clock (``reference_time = "deadline"``) a wake-up a whole
        period or more late runs as the cycle of the last deadline passed (``self.k``
        says which): the ones in between are skipped (counted, predicted over)."""
        now = self._now
        k, deadline_ns, late_ns = self._wake(k, deadline_ns)                 # 1. wake
        # the supervisor's time: deadlines for a plant on the wall clock, cycles run for a
        # lockstep plant (it advances one period per SYNC: a stall is no time for it)
        n = self._n = self._index(k)
        t_wake = now()
        self.sampling.before_sync(k)                                          # 1. SYNC
        t_sample = self._send_sync(k, deadline_ns)
        t_sync = now()
        have_y, have_p = self.sampling.collect(k, deadline_ns)                # 2. collect
        t_rx = now()
        self._keep_samples(k, t_sample)
        rejects = self._supervise(n, k, have_y, have_p)                       # 3. supervise
        u, x1d, x1d_dot = self._control(n, k, deadline_ns, have_y, have_p)    # 3. control
        word = self._command(n, k, u)                                         # 4. command
        t_cmd = self._t_cmd_ns
        self._telemetry(k)                                                    # 4. status
        t_end = now()                                                         # 5. account
        wake_us = late_ns * 1e-3
        rx_us = (t_rx - t_sync) * 1e-3
        comp_us = (t_cmd - t_rx) * 1e-3
        s2c_us = (t_cmd - t_sync) * 1e-3
        cyc_us = (t_end - t_wake) * 1e-3
        self.stats.record_cycle(wake_us, rx_us, comp_us, s2c_us, cyc_us)
        if self.sink is not None:
            self._fill_row(k, x1d, x1d_dot, have_y, have_p, word, rejects)
            r = self.row
            r[COL_WAKE_LATE_US] = wake_us
            r[COL_RX_WAIT_US] = rx_us
            r[COL_COMPUTE_US] = comp_us
            r[COL_S2C_US] = s2c_us
            r[COL_CYCLE_US] = cyc_us
            self.sink.append(r)
        self.cycles += 1
        if self.on_cycle is not None:
            self.on_cycle(self)

    def _wake(self, k: int, deadline_ns: int) -> tuple[int, int, int]:
        """Sleep until the deadline; returns ``(k, deadline_ns, lateness_ns)`` of the cycle
        to run (a later one when a plant on the wall clock moved on whole periods)."""
        late_ns = self._sleep(deadline_ns, self.spin_ns)
        if late_ns >= self.P and self._wall_plant:
            m = late_ns // self.P
            if self.stats.record_late_wake(k, k * self.T, m):
                self._overran()
            self._skipped(k, m)
            k += m
            deadline_ns += m * self.P
            late_ns -= m * self.P
            self.k = k
        return k, deadline_ns, late_ns

    def _send_sync(self, k: int, deadline_ns: int) -> int:
        """Send SYNC(k); returns its send instant [ns], the sensors' sample instant."""
        self.c_sync.pack(k & 0xFF)
        t_sample = self._now()
        self._sync_late_ns = t_sample - deadline_ns
        # stamped with it (a bus ignores a sent frame's timestamp): an in-process node
        # samples at this very instant (SynchronousEmulatorBus), not at a second clock
        # read a few us later that would be sample-time jitter no rig has
        self.c_sync.msg.timestamp = t_sample * 1e-9
        self._tx(self.c_sync.msg)
        self.sampling.sent(k)
        return t_sample

    def _keep_samples(self, k: int, t_sample: int) -> None:
        """The fresh samples of cycle k at their plant time [ns x time scale]."""
        t_plant = t_sample if self._wall_plant else self.cycles * self.P
        if self.y_cycle == k:
            self._y_recent.push(self.y, t_plant, k)
        if self.p_cycle == k:
            self._x3_recent.push(self.x3, t_plant, k)

    def _supervise(self, n: int, k: int, have_y: bool, have_p: bool) -> int:
        """Supervisor checks and transitions at its time ``n``; returns the rejects so far."""
        sv = self.sv
        rejects = self.validator.rejected_total
        sv.sensors(n, have_y, have_p)
        if self.y_cycle > -(10**9) and self.p_cycle > -(10**9):
            sv.check_measurements(n, self.y, self.p_a, self.p_b, self.out_of_range)
        sv.rejects(n, rejects - self._rejects_seen)
        self._rejects_seen = rejects
        if self._reset_flag:
            self._reset_flag = False
            self.reset_requests += 1
            sv.request_reset()
        sv.overruns(n, self.consecutive_overruns)
        if sv.state == State.ACTIVE and self.source.timed_out(k):
            sv.setpoint_timeout(n)
        if sv.update(n):
            self._activate(k)
        return rejects

    def _control(self, n: int, k: int, deadline_ns: int, have_y: bool,
                 have_p: bool) -> tuple[float, float, float]:
        """One controller step in ACTIVE; returns ``(u [V], x1d [m], x1d' [m/s])`` (the
        reference at the sample instant; all 0 outside ACTIVE)."""
        sv = self.sv
        if sv.state != State.ACTIVE:
            return 0.0, 0.0, 0.0
        x1d, x1d_dot = self._reference(k)
        self._y[0] = self.y
        self._x3[0] = self.x3
        self._x1d[0] = x1d
        self._x1d_dot[0] = x1d_dot
        if self._ref_at_sync:  # (recorded and e1: the reference at the sample instant)
            x1d += self._samples_to_grid(k, deadline_ns) * x1d_dot
        self._have_y[0], self._have_x3[0] = self.sampling.innovations(k, have_y, have_p)
        ctrl = self.ctrl
        x2 = float(ctrl.x2_hat[0])  # the plausibility monitors, before the step (safety.md)
        if self._have_y[0]:
            sv.check_position(n, self.y, float(self._y[0]), x2, x1d, x1d_dot)
        if self._have_x3[0]:
            sv.check_pressure(n, self.p_a, self.p_b, self.p_s, x1d_dot, x2)
        if sv.state != State.ACTIVE:
            self._e1 = self.y - x1d
            return 0.0, x1d, x1d_dot
        u = float(ctrl.step_in_place()[0])
        finite = math.isfinite(u) and math.isfinite(float(ctrl.x2_hat[0])) \
            and math.isfinite(float(ctrl.xe2_hat[0]))
        sv.check_step(n, finite)
        self._e1 = self.y - x1d
        if sv.state != State.ACTIVE:
            return 0.0, x1d, x1d_dot
        self.metrics.add(self._t_active(k), self._e1)
        return u, x1d, x1d_dot

    def _command(self, n: int, k: int, u: float) -> int:
        """Send Valve_Command(k) (the supervisor's word; the spool setpoint is u in %
        of the valve's full scale, clipped to +-100 %); returns the control word."""
        sv = self.sv
        word, live = sv.command(n)
        v = self.c_cmd.values
        v[self.i_word] = word
        v[self.i_spool] = min(max(u * self._spool_per_volt, -100.0), 100.0) if live else 0.0
        v[self.i_hold] = self._hold_pct
        self._send(self.c_cmd, "cmd")
        t_cmd = self._now()
        if t_cmd - self._t_cmd_ns > self._stall_ns and self.cycles:
            self._stalled(k, t_cmd)
        if sv.fault_count != len(self.faults):
            self._log_fault(k)
        self._last_word = word
        self._u_before = self._u
        self._u = u if live else 0.0
        self._t_cmd_ns = t_cmd
        self._cmd_k = k
        self._cmd_n = self.cycles
        if sv.state == State.ACTIVE:
            self.source.prefetch(self._i_active(k) + 1)  # next cycle's, off the s2c path
        return word

    def _telemetry(self, k: int) -> None:
        """Every ``status_every`` cycles Controller_Status and Controller_Estimates, every
        :data:`HEARTBEAT_PERIOD_S` the heartbeat."""
        if k % self.status_every == 0:
            self._send_status()
        if k % self.heartbeat_every == 0:
            self.c_hb.values[self.i_hb] = NMT_OPERATIONAL if self.sv.state == State.ACTIVE \
                else NMT_PRE_OPERATIONAL
            self._send(self.c_hb, None)

    def _stalled(self, k: int, t_cmd_ns: int) -> None:
        """The valve went longer than stall_ms without a command: into the stall table (from
        the control time of the last command before the gap, the row's t)."""
        t_s = self.time.index(self._cmd_k, self._cmd_n) * self.T
        self.stalls.add(t_s, (t_cmd_ns - self._t_cmd_ns) * 1e-6 / self._wall_per_plant,
                        k - self._cmd_k - 1, self.cycles)

    def _log_fault(self, k: int) -> None:
        """The supervisor latched a fault in this cycle: log it with the stall it follows."""
        sv = self.sv
        self.faults.append(FaultEvent(
            self._t_active_row(k), k, self.cycles, sv.last_fault.name,
            valve_code_name(sv.valve_code),
            self.stalls.blamed(self.cycles, self._blame_cycles,
                               self.faults[-1].cycle if self.faults else -1),
            self.valve_watchdog_s))

    def _send_status(self) -> None:
        sv = self.sv
        v = self.c_status.values
        v[self.i_st_state] = int(sv.state)
        v[self.i_st_fault] = int(sv.fault if sv.state == State.FAULT else 0)
        v[self.i_st_e1] = min(max(self._e1, -0.0032768), 0.0032767)
        v[self.i_st_over] = min(self.stats.overruns, 65535)
        self._send(self.c_status, "status")
        c = self.ctrl
        v = self.c_est.values
        v[self.i_est_x2] = _clip(float(c.x2_hat[0]), 3.2767)
        v[self.i_est_xe1] = _clip(float(c.xe1_hat[0]), 32.767)
        v[self.i_est_xe2] = _clip(float(c.xe2_hat[0]), 327.67)
        self._send(self.c_est, "est")

    def _fill_row(self, k: int, x1d: float, x1d_dot: float, have_y: bool, have_p: bool,
                  word: int, rejects: int) -> None:
        """The cycle's row, column by name (the timing columns: :meth:`cycle`)."""
        r = self.row
        c = self.ctrl
        sv = self.sv
        r[COL_T] = self._t_active_row(k)
        r[COL_K] = k
        r[COL_STATE] = int(sv.state)
        r[COL_FAULT] = int(sv.fault)
        r[COL_X1D] = x1d
        r[COL_X1D_DOT] = x1d_dot
        r[COL_Y] = self.y
        r[COL_X3] = self.x3
        r[COL_P_A] = self.p_a
        r[COL_P_B] = self.p_b
        r[COL_HAVE_Y] = have_y
        r[COL_HAVE_P] = have_p
        r[COL_X2_HAT] = c.x2_hat[0]
        r[COL_XE1_HAT] = c.xe1_hat[0]
        r[COL_X3_HAT] = c.x3_hat[0]
        r[COL_XE2_HAT] = c.xe2_hat[0]
        r[COL_E1] = self._e1
        r[COL_U] = self._u
        r[COL_CONTROL_WORD] = word
        r[COL_REJECTS] = rejects
        r[COL_OVERRUNS] = self.stats.overruns
        r[COL_SPOOL_PCT] = self.spool_pct

    def warm_up(self) -> None:
        """Run every code path of the cycle once before t_0, so no first cycle pays for
        numba loading or first-call costs: a controller step (then reset), a stats sample
        into a scratch LoopStats, a pack of every frame the loop sends, the reference."""
        self._y[0] = self._x3[0] = 0.0
        self._have_y[0] = self._have_x3[0] = True
        self.ctrl.step_in_place()
        self.ctrl.reset(self._y, self._x3)
        LoopStats(self.stats.period_s).record_cycle(0.0, 0.0, 0.0, 0.0, 0.0)
        for c in (self.c_sync, self.c_cmd, self.c_status, self.c_est, self.c_hb):
            c.pack(0)
        self.source.warm_up()
        self._now()

    # ---- the run -----------------------------------------------------------------------
    def run(self, duration_s: float | None = None, max_cycles: int | None = None) -> LoopResult:
        """Run cycles until :meth:`stop`, ``duration_s`` of control time or ``max_cycles``
        (deadlines; cycles run with ``reference_time = "cycle"``).

        Overruns: when cycle k ends after t_{k+1}, the loop counts it, records which
        deadlines it missed and continues at the first deadline still in the future.
        """
        self.warm_up()
        self._rejects_seen = self.validator.rejected_total
        end_k = None
        if duration_s is not None:
            end_k = int(round(duration_s / self.T))
        if max_cycles is not None:
            end_k = max_cycles if end_k is None else min(end_k, max_cycles)
        P = self.P
        now = self._now
        self.t0_ns = t0 = now() + P
        k = 0
        stop = self.stop_event
        # duration in control time: deadlines, or cycles run when the plant's time is the
        # count of SYNCs (reference_time = "cycle")
        while not stop.is_set() and (end_k is None or self._index(k) < end_k):
            self.k = k
            self.cycle(k, t0 + k * P)
            k = self.k  # a cycle that woke periods late ran as a later one
            k_next, missed = next_deadline(t0, P, k, now())
            if missed:
                self._overran()
                self.stats.record_overrun(k, k * self.T, missed)
                self._skipped(k + 1, missed)
            else:
                self.consecutive_overruns = 0
            k = k_next
        self.k_end = k  # the first deadline not run: deadlines covered = k_end
        elapsed = (now() - t0) * 1e-9
        return self.result(elapsed)

    def shutdown_command(self, repeats: int = 3) -> None:
        """Command DISABLED (hydraulic fail-safe spool) on the bus, ``repeats`` times."""
        v = self.c_cmd.values
        v[self.i_word] = int(ControlWord.DISABLED)
        v[self.i_spool] = 0.0
        v[self.i_hold] = self._hold_pct
        for _ in range(repeats):
            self._send(self.c_cmd, "cmd")
        self._last_word = int(ControlWord.DISABLED)

    def result(self, elapsed_s: float) -> LoopResult:
        sv = self.sv
        return LoopResult(cycles=self.cycles, last_cycle=self.k, state=sv.state,
                          fault_count=sv.fault_count, last_fault=int(sv.last_fault),
                          rejects=int(self.validator.rejected_total), stats=self.stats,
                          elapsed_s=elapsed_s, metrics=self.metrics.as_dict())


def _clip(x: float, lim: float) -> float:
    if not math.isfinite(x):
        return 0.0
    return min(max(x, -lim), lim)
