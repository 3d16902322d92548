"""The SYNC-driven fixed-rate control loop (docs/design.md, "The cycle").

Cycle k, wall-clock deadline ``t_k = t_0 + k P`` on CLOCK_MONOTONIC (``P`` = T times the
time scale; the control law always steps with its nominal T):

1. wake at t_k (absolute-deadline sleep), send SYNC(k mod 256);
2. collect LVDT_Position(k) and Pressure(k) until ``t_k + sample_window P``, each receive
   timeout computed from that absolute deadline (in cyclic mode: drain what is queued and
   keep the newest valid sample, stale after ``stale_periods``); Valve_Status, EStop and
   Setpoint frames are handled whenever they arrive; every frame goes through the id ->
   handler table to the peer that consumes it (:mod:`ehs_rt.runtime.peers`), which
   validates it with the CAN layer's validator (id, length, CRC, counter, range);
3. supervisor checks and transitions, then one control step (a missing sample is
   predicted with the last innovation held, see :mod:`ehs_rt.runtime.supervisor`);
4. send Valve_Command(k) (the supervisor's command: the safe one from the cycle a fault
   is detected in); every ``status_every`` cycles Controller_Status and
   Controller_Estimates, every 100 ms the heartbeat;
5. one row into the recorder, one sample of each timing series into the statistics;
6. if t_{k+1} has passed: count the overrun and skip to the first future deadline (a
   wake-up whole periods late runs as the cycle of the last deadline passed); with a plant
   on the wall clock the controller runs a prediction-only step for each skipped deadline
   (:meth:`ehs_rt.runtime.lifecycle.Activation.predict`), so its time base stays the plant's.

The loop talks to the bus through its peers only; its lifecycle (configure, the two
transitions into ACTIVE, update = the cycle, deactivate on a fault) is
:mod:`ehs_rt.runtime.lifecycle`. Nothing here logs, allocates arrays or calls cantools per
cycle (precompiled codecs, preallocated messages, arrays and row; the reporter thread of
:mod:`ehs_rt.runtime.daemon` prints): Python floats are the only per-cycle objects.
"""

from __future__ import annotations

import math
import threading
from typing import Callable

import numpy as np

from ehs_rt.can.codec import Codecs
from ehs_rt.can.validator import FrameValidator
from ehs_rt.physics.params import PlantParams
from ehs_rt.runtime.bus_port import Bus, BusPort, FrameTable
from ehs_rt.runtime.columns import (
    COL_CONTROL_WORD, COL_COMPUTE_US, COL_CYCLE_US, COL_E1, COL_FAULT, COL_HAVE_P, COL_HAVE_Y,
    COL_K, COL_OVERRUNS, COL_P_A, COL_P_B, COL_REJECTS, COL_RX_WAIT_US, COL_S2C_US,
    COL_SPOOL_PCT, COL_STATE, COL_T, COL_U, COL_WAKE_LATE_US, COL_X1D, COL_X1D_DOT,
    COL_X2_HAT, COL_X3, COL_X3_HAT, COL_XE1_HAT, COL_XE2_HAT, COL_Y, COLUMNS)
from ehs_rt.runtime.contracts import Controller, ErrorMetrics, LoopResult, Reference, Sink
from ehs_rt.runtime.events import STALL_BLAME_S, RunLog, StallTable
from ehs_rt.runtime.lifecycle import Activation
from ehs_rt.runtime.peers import CODEC_NEEDS, PeerContext, Profile, dbc_profile
from ehs_rt.runtime.peers.valve import VALVE_FULL_SCALE_V
from ehs_rt.runtime.reference_source import make_source, make_time
from ehs_rt.runtime.rejoin import Rejoin
from ehs_rt.runtime.samples import SampleCycles
from ehs_rt.runtime.sampling import SamplingSeams, make_sampling
from ehs_rt.runtime.setpoint import SetpointReference
from ehs_rt.runtime.settings import DaemonSettings, valve_watchdog_s
from ehs_rt.runtime.stats import LoopStats
from ehs_rt.runtime.supervisor import State, Supervisor, Transition, valve_code_name
from ehs_rt.timing.clock import SYSTEM_CLOCK, Clock, next_deadline

__all__ = ["COLUMNS", "CODEC_NEEDS", "ControlLoop", "Controller", "ErrorMetrics",
           "LoopResult", "Sink", "VALVE_FULL_SCALE_V"]

#: the run's "after 3 s" error figures start this long after ACTIVE [s]
METRICS_AFTER_S = 3.0


class ControlLoop:
    """One controller node on one bus: the cycle of docs/design.md around a controller.

    :param bus: a python-can bus (receive filters set by the CAN layer).
    :param codecs: the CAN layer's precompiled codecs by message name.
    :param validator: the CAN layer's ``FrameValidator`` over ``codecs``.
    :param controller: a controller from ``ehs_rt.control.make_controller`` (n_axes = 1).
    :param reference: a trajectory (``evaluate(t)``, ``sample(t_array)``; control time t
        [s] since ACTIVE), or a :class:`SetpointReference` to follow Setpoint frames.
    :param settings: the daemon's validated tables (``[valve] watchdog_s`` of its file
        explains a fault after a stall).
    :param model: the controller's nominal plant (x3 = A (P_A - P_B) / m).
    :param clock: the loop's :class:`ehs_rt.timing.clock.Clock`; default CLOCK_MONOTONIC,
        a test passes a :class:`ehs_rt.timing.clock.VirtualClock`.
    :param sink: receives one row (:data:`COLUMNS`) per cycle.
    :param profile: the bus contract's peers (:func:`ehs_rt.runtime.peers.dbc_profile`).
    """

    def __init__(self, bus: Bus, codecs: Codecs, validator: FrameValidator,
                 controller: Controller, reference: Reference | SetpointReference,
                 settings: DaemonSettings, model: PlantParams | None = None,
                 *, clock: Clock | None = None, sink: Sink | None = None,
                 profile: Profile = dbc_profile) -> None:
        self.clock = clock = clock if clock is not None else SYSTEM_CLOCK
        self._now = clock.monotonic_ns
        #: called with the loop after every cycle, in the loop's thread (a test or harness
        #: hook: stop the loop, stall the clock, inject a fault at some cycle)
        self.on_cycle: Callable[[ControlLoop], None] | None = None
        self.validator = validator
        self.ctrl = controller
        self.settings = settings
        model = model or PlantParams()
        lp = settings.loop
        self.T = lp.period_s
        self.P = lp.wall_period_ns
        self.spin_ns = lp.spin_ns
        self.stats = LoopStats(lp.period_s * lp.time_scale)
        # valve-status timeout in control time (a time-scaled rig is a lockstep emulator)
        self.sv = Supervisor(settings.safety, settings.limits, lp.period_s)
        self.sink = sink
        self.row = np.zeros(len(COLUMNS))
        self.metrics = ErrorMetrics(METRICS_AFTER_S)
        self.stop_event = threading.Event()
        # the strategies, chosen once: sample collection, reference source, control time,
        # the bus contract (peers); frames reach the peers through the id -> handler table
        self.port = BusPort(bus)
        self.frames = FrameTable(validator)
        cycles = SampleCycles()
        self.sampling = make_sampling(lp, SamplingSeams(self.port.recv, self.frames.dispatch,
                                                        self._now, validator, cycles))
        time = make_time(lp.reference_time, self.T, self.P / (self.T * 1e9))
        # a plant that moves with the wall clock (reference_time = "deadline"): a skipped
        # deadline is a period the plant moved on; the controller runs a prediction-only
        # step for it, so its time base (observers, command filters, gain schedule) stays
        # on the plant's; a lockstep plant ("cycle") waits for the next SYNC instead
        self._wall_plant = time.wall_plant
        stalls = StallTable(lp.stall_ms)
        # a fault names the stall it follows only with a plant on the wall clock
        blame = max(1, int(round(STALL_BLAME_S / self.T))) if time.wall_plant else None
        self.log = RunLog(stalls, blame, valve_watchdog_s(settings.raw))
        rejoin = Rejoin(model, self.T, settings.safety.hold_setpoint / (100.0 / VALVE_FULL_SCALE_V))
        source = make_source(reference, self.T, rejoin)
        peers = profile(PeerContext(codecs, self.port, validator, self.sv, controller,
                                    self.stats, settings, self._now, model.A / model.m, cycles,
                                    self.sampling.sensor_codec, source, stalls, time))
        self.peers = peers
        peers.register(self.frames)
        self.sensors, self.valve, self.telemetry = peers.sensors, peers.valve, peers.telemetry
        # deadline time with SYNC-triggered sensors: they sample when this loop sends SYNC,
        # t_k plus a delay dt that varies cycle to cycle; the controller's model lives on
        # the t_k grid, so the samples are carried back to t_k (SensorInputs.to_grid) and
        # the reference taken at t_k; the recorded reference and e1 are at the sample
        # instant (x1d + dt x1d'). The trajectory's t = 0 is the ACTIVE cycle's sample.
        self.phase = Activation(controller, self.sensors, source, time, rejoin, self.T,
                                1e-9 / lp.time_scale, self._wall_plant and self.sampling.at_sync)
        self.sensors.window_s_per_ns = 1e-9 / lp.time_scale if self._wall_plant else 0.0
        self.k = 0
        self.k_end = 0
        self.cycles = 0
        self.consecutive_overruns = 0
        self.t0_ns = 0
        self.reset_requests, self._reset_flag = 0, False
        self._rejects_seen = 0
        self._e1 = 0.0
        self.overrun_risks = 0          #: runs of overruns that reached half the budget
        self.overrun_risk_at = max(1, settings.safety.overrun_budget // 2)

    # ---- requests from other threads -----------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current cycle (signal handlers call this)."""
        self.stop_event.set()

    def request_reset(self) -> None:
        """Ask FAULT -> READY at the next cycle (CLI / SIGUSR1); thread-safe."""
        self._reset_flag = True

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
        n = self.frames.n = self.phase.index(k, self.cycles)
        t_wake = now()
        self.sampling.before_sync(k)                                          # 1. SYNC
        t_sample = self.peers.sync.send(k, deadline_ns)
        self.sampling.sent(k)
        t_sync = now()
        have_y, have_p = self.sampling.collect(k, deadline_ns)                # 2. collect
        t_rx = now()
        self.sensors.keep(k, t_sample if self._wall_plant else self.cycles * self.P, t_rx - t_sync)
        rejects = self._supervise(n, k, have_y, have_p)                       # 3. supervise
        u, x1d, x1d_dot = self._control(n, k, deadline_ns, have_y, have_p)    # 3. control
        word = self._command(n, k, u)                                         # 4. command
        t_cmd = self.valve.t_cmd_ns
        self.telemetry.cycle(k, self._e1)                                     # 4. status
        t_end = now()                                                         # 5. account
        wake_us, rx_us = late_ns * 1e-3, (t_rx - t_sync) * 1e-3
        comp_us, s2c_us, cyc_us = (t_cmd - t_rx) * 1e-3, (t_cmd - t_sync) * 1e-3, (t_end - t_wake) * 1e-3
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
        late_ns = self.clock.sleep_until_ns(deadline_ns, self.spin_ns)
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

    def _supervise(self, n: int, k: int, have_y: bool, have_p: bool) -> int:
        """Supervisor checks and transitions at its time ``n``; returns the rejects so far."""
        sv, s = self.sv, self.sensors
        rejects = self.validator.rejected_total
        sv.sensors(n, have_y, have_p)
        if s.seen_both:
            sv.check_measurements(n, s.y, s.p_a, s.p_b, s.out_of_range)
        sv.rejects(n, rejects - self._rejects_seen)
        self._rejects_seen = rejects
        if self._reset_flag:
            self._reset_flag = False
            self.reset_requests += 1
            sv.request_reset()
        sv.overruns(n, self.consecutive_overruns)
        if sv.state == State.ACTIVE and self.phase.source.timed_out(k):
            sv.setpoint_timeout(n)
        transition = sv.update(n)
        if transition:
            self._activate(transition, k)
        return rejects

    def _activate(self, transition: Transition, k: int) -> None:
        """Into ACTIVE by the supervisor's named transition: a bumpless start, or the
        rejoin after an automatic reset (logged as a recovery)."""
        if transition == Transition.RECOVER:
            self.log.recovered(self.phase.t_row(k, self.cycles), self.cycles)
            self.phase.recover(k, self.cycles, self.peers.sync.late_ns)
        else:
            self.phase.start(k, self.cycles, self.peers.sync.late_ns)

    def _control(self, n: int, k: int, deadline_ns: int, have_y: bool,
                 have_p: bool) -> tuple[float, float, float]:
        """One controller step in ACTIVE; returns ``(u [V], x1d [m], x1d' [m/s])`` (the
        reference at the sample instant; all 0 outside ACTIVE)."""
        sv, ph, s, ctrl = self.sv, self.phase, self.sensors, self.ctrl
        if sv.state != State.ACTIVE:
            return 0.0, 0.0, 0.0
        i = n - ph.i0_active  # control periods since ACTIVE (n: since the start)
        x1d, x1d_dot = ph.source.at(i)
        ctrl.y_in[0] = s.y
        ctrl.x3_in[0] = s.x3
        ctrl.x1d_in[0], ctrl.x1d_dot_in[0] = x1d, x1d_dot
        if ph.ref_at_sync:  # (recorded and e1: the reference at the sample instant)
            dt = self.peers.sync.late_ns * ph.sync_s_per_ns
            s.to_grid(k, deadline_ns, dt, ctrl.x2_hat, ctrl.y_in, ctrl.x3_in)
            x1d += dt * x1d_dot
        ctrl.have_y_in[0], ctrl.have_x3_in[0] = self.sampling.innovations(k, have_y, have_p)
        if sv.plausibility.on:  # the plausibility monitors (docs/safety.md)
            s.judge(sv, n, ctrl, x1d, x1d_dot)
        u = float(ctrl.step_in_place()[0])
        finite = math.isfinite(u) and math.isfinite(float(ctrl.x2_hat[0])) \
            and math.isfinite(float(ctrl.xe2_hat[0]))
        sv.check_step(n, finite)
        self._e1 = s.y - x1d
        if sv.state != State.ACTIVE:
            return 0.0, x1d, x1d_dot
        self.metrics.add(i * self.T, self._e1)
        return u, x1d, x1d_dot

    def _command(self, n: int, k: int, u: float) -> int:
        """Send Valve_Command(k) (the supervisor's word); returns the control word."""
        sv = self.sv
        word, live = sv.command(n)
        self.valve.command(word, live, u, k, self.cycles)
        if sv.fault_count != len(self.log.faults):  # deactivate: log it with its stall
            self.log.fault(self.phase.t_row(k, self.cycles), k, self.cycles,
                           sv.last_fault.name, valve_code_name(sv.valve_code))
        if sv.state == State.ACTIVE:  # next cycle's reference, off the s2c path
            self.phase.source.prefetch(n - self.phase.i0_active + 1)
        return word

    def _fill_row(self, k: int, x1d: float, x1d_dot: float, have_y: bool, have_p: bool,
                  word: int, rejects: int) -> None:
        """The cycle's row, column by name (the timing columns: :meth:`cycle`)."""
        r, c, sv, s = self.row, self.ctrl, self.sv, self.sensors
        r[COL_T] = self.frames.n * self.T  # the cycle's control time (t_row)
        r[COL_K] = k
        r[COL_STATE] = int(sv.state)
        r[COL_FAULT] = int(sv.fault)
        r[COL_X1D] = x1d
        r[COL_X1D_DOT] = x1d_dot
        r[COL_Y] = s.y
        r[COL_X3] = s.x3
        r[COL_P_A] = s.p_a
        r[COL_P_B] = s.p_b
        r[COL_HAVE_Y] = have_y
        r[COL_HAVE_P] = have_p
        r[COL_X2_HAT] = c.x2_hat[0]
        r[COL_XE1_HAT] = c.xe1_hat[0]
        r[COL_X3_HAT] = c.x3_hat[0]
        r[COL_XE2_HAT] = c.xe2_hat[0]
        r[COL_E1] = self._e1
        r[COL_U] = self.valve.u
        r[COL_CONTROL_WORD] = word
        r[COL_REJECTS] = rejects
        r[COL_OVERRUNS] = self.stats.overruns
        r[COL_SPOOL_PCT] = self.valve.spool_pct

    # ---- overruns and skipped deadlines ----------------------------------------------------
    def _overran(self) -> None:
        """One more overrun in a row (the OVERRUN_BUDGET count; half of it: at risk)."""
        self.consecutive_overruns += 1
        if self.consecutive_overruns == self.overrun_risk_at:
            self.overrun_risks += 1

    def _skipped(self, first: int, missed: int) -> None:
        """The deadlines ``first .. first + missed - 1`` ran no cycle: for a plant that moved
        on meanwhile the controller is advanced over them (prediction-only steps)."""
        if self._wall_plant and self.sv.state == State.ACTIVE:
            v = self.valve
            self.phase.predict(first, missed, self.cycles, self.t0_ns + first * self.P,
                               self.P, (v.u, v.u_before, v.t_cmd_ns))

    # ---- the lifecycle around the cycles ------------------------------------------------
    def configure(self) -> None:
        """Run every code path of the cycle once before t_0, so no first cycle pays for
        numba loading or first-call costs: a controller step (then reset), a stats sample
        into a scratch LoopStats, a pack of every frame the loop sends, the reference;
        rejects before the run are not the run's."""
        self.phase.configure()
        LoopStats(self.stats.period_s).record_cycle(0.0, 0.0, 0.0, 0.0, 0.0)
        self.peers.warm_up()
        self._now()
        self._rejects_seen = self.validator.rejected_total

    def restart_stats(self) -> LoopStats:
        """Fresh timing statistics from here on (``ehs-rt bench loop``'s second mode)."""
        self.stats = self.telemetry.stats = LoopStats(self.stats.period_s)
        return self.stats

    def run(self, duration_s: float | None = None, max_cycles: int | None = None) -> LoopResult:
        """Run cycles until :meth:`stop`, ``duration_s`` of control time or ``max_cycles``
        (deadlines; cycles run with ``reference_time = "cycle"``).

        Overruns: when cycle k ends after t_{k+1}, the loop counts it, records which
        deadlines it missed and continues at the first deadline still in the future.
        """
        self.configure()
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
        index = self.phase.index
        # duration in control time: deadlines, or cycles run when the plant's time is the
        # count of SYNCs (reference_time = "cycle")
        while not stop.is_set() and (end_k is None or index(k, self.cycles) < end_k):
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
        return self.result((now() - t0) * 1e-9)

    def shutdown_command(self, repeats: int = 3) -> None:
        """Command DISABLED (hydraulic fail-safe spool), ``repeats`` times."""
        self.valve.shutdown(repeats)

    def result(self, elapsed_s: float) -> LoopResult:
        sv = self.sv
        return LoopResult(cycles=self.cycles, last_cycle=self.k, state=sv.state,
                          fault_count=sv.fault_count, last_fault=int(sv.last_fault),
                          rejects=int(self.validator.rejected_total), stats=self.stats,
                          elapsed_s=elapsed_s, metrics=self.metrics.as_dict())

