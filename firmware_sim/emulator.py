"""The rig on the bus: LVDT, pressure and valve nodes around the paper's hydraulic axis.

Time modes
----------
``realtime``: the plant's clock starts at the first SYNC; every event advances the plant to
its wall-clock instant: SYNC (then sample and answer), a Valve_Command (integrate to that
instant with the old spool setpoint, then switch), the 100 Hz Valve_Status, the watchdog.

``lockstep``: exactly one period T of simulated time per SYNC, independent of the wall
clock (deterministic). The commands received after SYNC(k) take effect at t_k + L
(``latency_s``, default 0.4 ms): on SYNC(k+1) the plant runs [t_k, t_k + L) with the old
command, the commands are applied, it runs [t_k + L, t_{k+1}), then the sensors sample.
Valve_Status goes out every ``status_period_s / T`` SYNCs; the watchdog counts SYNCs.

Either way the emulator can run in its own thread (:meth:`Emulator.start`) or be driven
synchronously (:meth:`Emulator.handle` per frame, :meth:`Emulator.tick` for timers).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
import threading
import time
from typing import Any

import can
import numpy as np

from ehs_rt.can import Reject, load_codecs
from ehs_rt.config import ConfigError
from ehs_rt.physics import DisturbanceParams, Plant, PlantParams
from firmware_sim.config import EmulatorConfig
from firmware_sim.faults import Fault, NodeFaults, split_faults
from firmware_sim.frames import tx_frame
from firmware_sim.hydraulics import Hydraulics
from firmware_sim.sensors import FRAME_LVDT, FRAME_PRESSURE, TRACE_COLUMNS, Sensors
from firmware_sim.stats import EmulatorStats
from firmware_sim.valve import ValveNode

log = logging.getLogger("firmware_sim")

#: ids the emulator consumes (kernel receive filter on socketcan)
RX_NAMES = ("SYNC", "Valve_Command", "EStop")
#: messages and signals the emulator binds; a DBC is checked for them at start-up
CODEC_NEEDS = {
    "SYNC": ("Counter",),
    "Valve_Command": ("ControlWord", "SpoolSetpoint", "HoldSetpoint"),
    "EStop": ("Command",),
    "LVDT_Position": ("Position", "SensorFault", "OutOfRange"),
    "Pressure": ("P_A", "P_B", "P_S"),
    "Valve_Status": ("DeviceState", "SpoolActual", "FaultCode", "CommandRejects"),
    "Heartbeat_LVDT": ("NMTState",),
    "Heartbeat_Pressure": ("NMTState",),
    "Heartbeat_Valve": ("NMTState",),
}

#: NMT states of the heartbeat
NMT_BOOTUP, NMT_OPERATIONAL = 0, 5

_PENDING = 16  # lockstep: commands buffered per cycle (more are applied on arrival)


class EmulatorFrames:
    """The emulator's codecs of dbc/ehs.dbc, their signal indices, frame ids and the
    preallocated messages it sends (one per frame id, around its codec's buffer)."""

    def __init__(self, codecs: Any) -> None:
        c = codecs
        self.c_sync, self.c_cmd, self.c_estop = c["SYNC"], c["Valve_Command"], c["EStop"]
        self.c_lvdt, self.c_pres, self.c_status = c["LVDT_Position"], c["Pressure"], c["Valve_Status"]
        self.hb = ((c["Heartbeat_LVDT"], "lvdt"), (c["Heartbeat_Pressure"], "pressure"),
                   (c["Heartbeat_Valve"], "valve"))
        self.sync_id = self.c_sync.frame_id
        self.cmd_id = self.c_cmd.frame_id
        self.estop_id = self.c_estop.frame_id
        self.rx_ids = [c[n].frame_id for n in RX_NAMES]
        # one message per frame id around its codec's buffer, sent as it is
        self.tx = {cd.frame_id: tx_frame(cd)
                   for cd in (self.c_lvdt, self.c_pres, self.c_status, *(h for h, _ in self.hb))}
        self.tx_lvdt, self.tx_pres = self.tx[self.c_lvdt.frame_id], self.tx[self.c_pres.frame_id]
        st, cm = self.c_status, self.c_cmd
        self.i_state, self.i_spool = st.index("DeviceState"), st.index("SpoolActual")
        self.i_fault, self.i_rej = st.index("FaultCode"), st.index("CommandRejects")
        self.i_cw, self.i_sp = cm.index("ControlWord"), cm.index("SpoolSetpoint")
        self.i_hold = cm.index("HoldSetpoint")
        self.i_estop = self.c_estop.index("Command")


class Emulator:
    """Plant emulator on a python-can bus.

    :param bus: a python-can bus (``virtual`` in tests, ``socketcan`` on vcan0/can0).
    :param config: ``[emulator]``/``[valve]``/``[sensors]``; defaults if None.
    :param plant_params: true plant (Table 1 by default).
    :param disturbance: Delta1 (section 4 by default).
    :param mode: ``"lockstep"`` or ``"realtime"``; overrides ``config.mode``.
    :param period: control period T [s]; overrides ``config.period_s``.
    :param faults: injected faults (:func:`firmware_sim.parse_fault`).
    :param codecs: precompiled codecs (``ehs_rt.can.load_codecs()`` if None).
    :raises ConfigError: for an inconsistent configuration.
    """

    def __init__(self, bus: can.BusABC, config: EmulatorConfig | None = None,
                 plant_params: PlantParams | None = None,
                 disturbance: DisturbanceParams | None = None, mode: str | None = None,
                 period: float | None = None, faults: list[Fault] | tuple[Fault, ...] = (),
                 codecs=None) -> None:
        cfg = config if config is not None else EmulatorConfig()
        changes = {k: v for k, v in (("mode", mode), ("period_s", period)) if v is not None}
        if changes:
            cfg = cfg.replace(**changes)  # validated again (ConfigError)
        if cfg.mode == "lockstep" and cfg.sensors.trigger == "cyclic":
            raise ConfigError('[sensors] trigger = "cyclic" needs [emulator] mode = "realtime" '
                              "(lockstep advances the plant only on SYNC)")
        self.config = cfg
        self.bus = bus
        self.lockstep = cfg.mode == "lockstep"
        self.period = cfg.period_s
        self.latency = cfg.latency_s
        vcfg = cfg.valve
        self.plant = Plant(plant_params, disturbance, max_substep=cfg.max_substep_s, valve=vcfg)
        self.hydraulics = Hydraulics(self.plant, vcfg.failsafe_pct)
        rnd = random.Random(cfg.seed)
        groups = split_faults(faults)
        self.faults = tuple(faults)
        self.node_faults = {name: NodeFaults(fs, rnd) for name, fs in groups.items()}
        self.valve = ValveNode(vcfg, self.hydraulics, self.node_faults["valve"], self.lockstep)
        self.stats = EmulatorStats()
        self.error: BaseException | None = None

        self.codecs = codecs if codecs is not None else load_codecs(needs=CODEC_NEEDS)
        self.frames = f = EmulatorFrames(self.codecs)
        self.sync_id = f.sync_id
        # trace of the true state at each sample (before noise and quantisation): one row
        # per SYNC (TRACE_COLUMNS), written by the sensors' kernel
        cap = cfg.trace_capacity
        self._trace = np.zeros((max(cap, 1), len(TRACE_COLUMNS)))
        self._trace_cap = cap
        self._trace_n = 0
        self.sensors = Sensors(cfg.sensors, self.node_faults["lvdt"], self.node_faults["pressure"],
                               self.hydraulics, f.c_lvdt, f.c_pres, self._trace)
        self.lvdt, self.pressure = self.sensors.lvdt, self.sensors.pressure
        # time keeping
        self.started = False  #: True after the first SYNC (the plant's t = 0)
        self.n_sync = 0  #: SYNCs handled
        self._t0 = 0.0  # wall-clock instant of the plant's t = 0 (realtime)
        self._last_cmd_counter = -1
        self._pending = np.zeros((_PENDING, 3))
        self._n_pending = 0
        self._status_every = max(1, int(round(vcfg.status_period_s / self.period)))
        self._sample_on_sync = cfg.sensors.trigger == "sync"
        self._status_counter = 0
        self._cyclic_counter = 0
        self._next_status = math.inf
        self._next_cyclic = math.inf
        self._next_hb = -math.inf
        self._hb_sent = False
        self._delayed: list[tuple[float, can.Message]] = []

        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._warm_up(plant_params, disturbance)

    def _warm_up(self, plant_params: PlantParams | None, disturbance: DisturbanceParams | None) -> None:
        """Compile (or load from numba's cache) every kernel now, not on the first SYNC."""
        codecs = self.codecs
        for model in ("second_order", "ideal"):
            valve = dataclasses.replace(self.config.valve, spool_model=model)
            scratch = Plant(plant_params, disturbance, max_substep=self.config.max_substep_s,
                            valve=valve)
            hyd = Hydraulics(scratch)
            hyd.set_setpoint(1.0)
            hyd.advance(self.config.max_substep_s)
            sensors = Sensors(self.config.sensors, NodeFaults((), random.Random(0)),
                              NodeFaults((), random.Random(0)), hyd,
                              codecs["LVDT_Position"], codecs["Pressure"])
            sensors.sample(self.config.max_substep_s, 0)

    # ---- public state ------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time of the plant [s] (0 at the first SYNC)."""
        return self.plant.t

    @property
    def mode(self) -> str:
        return self.config.mode

    def trace_array(self) -> np.ndarray:
        """The recorded samples, oldest first: (n, len(TRACE_COLUMNS)) copy."""
        n, cap = self._trace_n, self._trace_cap
        if cap == 0:
            return np.zeros((0, len(TRACE_COLUMNS)))
        if n <= cap:
            return self._trace[:n].copy()
        i = n % cap
        return np.concatenate((self._trace[i:], self._trace[:i]))

    def status_line(self) -> str:
        """One line: plant position, valve state, frames in/out, rejects, work time."""
        s = self.stats
        rej = s.rejected_total
        valve = self.valve
        return (f"t={self.plant.t:8.3f}s x1={self.plant.x[0, 0]:+.6f}m "
                f"valve={valve.state.name}"
                + (f"({valve.fault_code.name})" if valve.fault_code else "")
                + f" spool={self.hydraulics.spool_pct:+6.1f}% in={s.frames_in} out={s.frames_out}"
                f" rej={rej} {s.work_line()}")

    # ---- frames in ---------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> None:
        """Process one received frame at wall-clock ``now`` [s, monotonic], then the timers.

        A SYNC's handling (integrate, sample, pack, send both sensor frames; in lockstep
        also the Valve_Status it is due for) is the work per SYNC of ``stats.work`` (wall)
        and ``stats.work_cpu`` (this thread's CPU time); the clock reads around it are not
        part of it, nor are the wall-clock timers that follow (in real time the valve
        node's 100 Hz Valve_Status, the heartbeats: other nodes' own schedules)."""
        self.stats.frames_in += 1
        if now > self.valve.watchdog_deadline():
            # the valve's watchdog ran out before this frame came (its node was silent
            # that long: a stalled driver, a synchronous bus): it fires first, at its
            # deadline, as the valve's own timer would; a late command does not save it
            self.tick(now)
        fid = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            if fid in self.frames.rx_ids:
                self.stats.reject(Reject.FRAME.name)
                if fid == self.frames.cmd_id:
                    self.valve.rejected()
            else:
                self.stats.ignored += 1
        elif fid == self.sync_id:
            cpu_start = time.thread_time_ns()
            t_start = time.perf_counter_ns()
            handled = self._on_sync(msg, now)
            t_end = time.perf_counter_ns()
            cpu_end = time.thread_time_ns()
            if handled:
                self.stats.add_work((t_end - t_start) * 1e-3, (cpu_end - cpu_start) * 1e-3)
        elif fid == self.frames.cmd_id:
            self._on_command(msg, now)
        elif fid == self.frames.estop_id:
            self._on_estop(msg, now)
        else:
            self.stats.ignored += 1
        self.tick(now)

    def _advance_to(self, now: float) -> None:
        """Real time: bring the plant to wall-clock ``now``."""
        dt = (now - self._t0) - self.plant.t
        if dt > 0.0:
            self.hydraulics.advance(dt)

    def _on_sync(self, msg: can.Message, now: float) -> bool:
        """Integrate to the sample instant, sample, answer; False for a refused SYNC."""
        if len(msg.data) != self.frames.c_sync.length:
            self.stats.reject(Reject.DLC.name)
            return False
        counter = msg.data[0]
        valve = self.valve
        dt = 0.0  # to the sample instant
        if self.lockstep:
            if self.started:
                self.hydraulics.advance(self.latency)  # [t_k, t_k + L): previous command
                self._apply_pending()
                dt = self.period - self.latency  # [t_k + L, t_{k+1})
            else:
                self._start(now)
        elif self.started:  # not back in time (a timer moved the plant past the arrival)
            dt = max((now - self._t0) - self.plant.t, 0.0)
        else:
            self._start(now)
        hyd = self.hydraulics
        if self._sample_on_sync:
            row = self._trace_row()
            status = self.sensors.sample(dt, counter, row)  # integrate, sample, pack, trace
            changes = hyd.changes
        else:
            hyd.advance(dt)
        valve.watchdog(self.n_sync if self.lockstep else now)
        t = self.plant.t
        valve.monitor(t)
        self.n_sync += 1
        self.stats.syncs += 1
        if self._sample_on_sync:
            if hyd.changes != changes and row >= 0:
                self.sensors.retrace_spool(row)  # the valve moved the spool since the sample
            self._send_sensors(counter, t, now, status)
        else:
            self._record(counter)
        if self.lockstep and (self.n_sync - 1) % self._status_every == 0:
            self._send_status(t, now)
        return True

    def _start(self, now: float) -> None:
        self.started = True
        self._t0 = now
        self.plant.t = 0.0
        self._next_status = now
        self._next_cyclic = (now + self.config.sensors.cycle_time_s
                             if self.config.sensors.trigger == "cyclic" else math.inf)
        self._apply_pending()

    def _on_command(self, msg: can.Message, now: float) -> None:
        c = self.frames.c_cmd
        reason = c.unpack(msg.data)
        if reason == Reject.OK and self.config.valve.counter_check and c.counter == self._last_cmd_counter:
            reason = Reject.COUNTER
        if reason != Reject.OK:
            self.stats.reject(Reject(reason).name)
            self.valve.rejected()
            return
        self._last_cmd_counter = c.counter
        self.stats.commands += 1
        values = c.values
        f = self.frames
        cw, sp, hold = int(values[f.i_cw]), values[f.i_sp], values[f.i_hold]
        if self.lockstep and self.started and self._n_pending < _PENDING:
            row = self._pending[self._n_pending]
            row[0], row[1], row[2] = cw, sp, hold
            self._n_pending += 1
            return
        if self.lockstep:
            self.valve.command(cw, sp, hold, self.n_sync)
        else:
            if self.started:
                self._advance_to(now)
            self.valve.command(cw, sp, hold, now)

    def _apply_pending(self) -> None:
        """Lockstep: the commands of the last cycle take effect (in the order received)."""
        for j in range(self._n_pending):
            row = self._pending[j]
            self.valve.command(int(row[0]), float(row[1]), float(row[2]), self.n_sync)
        self._n_pending = 0

    def _on_estop(self, msg: can.Message, now: float) -> None:
        c = self.frames.c_estop
        reason = c.unpack(msg.data)
        if reason != Reject.OK:
            self.stats.reject(Reject(reason).name)
            return
        command = int(c.values[self.frames.i_estop])
        if command in (1, 2):  # STOP, RESET
            if self.started and not self.lockstep:
                self._advance_to(now)
            self.valve.estop(stop=command == 1)

    # ---- frames out --------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self.stats.frames_out += 1
        except can.CanError as exc:
            self.stats.tx_errors += 1
            if self.stats.tx_errors == 1:
                log.warning("bus.send failed (%s); counting further failures silently", exc)

    def _send_data(self, codec, node: str, counter: int, t: float, now: float) -> None:
        """Pack (with the codec) and send one node's data frame through that node's
        injected faults. The frame goes out in the emulator's :class:`TxFrame` around the
        codec's buffer (python-can's virtual bus copies it per receiver, socketcan into the
        kernel's frame)."""
        faults = self.node_faults[node]
        if not faults.any:
            codec.pack(counter)
            self._send(self.frames.tx[codec.frame_id])
            return
        if faults.active("stop", t) is not None or faults.dropped(t):
            self.stats.dropped += 1
            return
        codec.pack((counter + faults.counter_offset(t)) & 0xFF)
        if faults.corrupt_crc(t):
            codec.data[7] ^= 0xFF
        delay = faults.delay(t)
        if delay > 0.0:
            copy = can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                               data=bytes(codec.data))
            self._delayed.append((now + delay, copy))
            self.stats.delayed += 1
            return
        self._send(self.frames.tx[codec.frame_id])

    def _send_sensors(self, counter: int, t: float, now: float, status: int) -> None:
        """Send the frames :meth:`Sensors.sample` packed (``status``: those it left to the
        codec); a node with injected faults goes through :meth:`_send_data`."""
        sensors = self.sensors
        if status & 1 or self.lvdt.faults.any:
            self._send_data(sensors.to_codec(FRAME_LVDT), "lvdt", counter, t, now)
        else:
            self._send(self.frames.tx_lvdt)
        if status & 2 or self.pressure.faults.any:
            self._send_data(sensors.to_codec(FRAME_PRESSURE), "pressure", counter, t, now)
        else:
            self._send(self.frames.tx_pres)

    def _send_status(self, t: float, now: float) -> None:
        st, valve = self.frames.c_status, self.valve
        v = st.values
        v[self.frames.i_state] = int(valve.state)
        v[self.frames.i_spool] = self.hydraulics.spool_pct
        v[self.frames.i_fault] = int(valve.fault_code)
        v[self.frames.i_rej] = valve.rejects & 0xFF
        self._send_data(st, "valve", self._status_counter, t, now)
        self._status_counter = (self._status_counter + 1) & 0xFF

    def _send_heartbeats(self, t: float) -> None:
        state = NMT_OPERATIONAL if self._hb_sent else NMT_BOOTUP
        for codec, node in self.frames.hb:
            if self.node_faults[node].active("stop", t) is not None:
                self.stats.dropped += 1
                continue
            codec.values[0] = state
            codec.pack(0)
            self._send(self.frames.tx[codec.frame_id])
        self._hb_sent = True

    def _trace_row(self) -> int:
        """The trace row of the next sample (-1: no trace)."""
        cap = self._trace_cap
        if cap == 0:
            return -1
        row = self._trace_n % cap
        self._trace_n += 1
        return row

    def _record(self, counter: int) -> None:
        """A trace row at a SYNC without a sample (sensors on their own timer)."""
        i = self._trace_row()
        if i < 0:
            return
        row = self._trace[i]
        x = self.plant.x
        row[0], row[1], row[2], row[3] = self.plant.t, x[0, 0], x[0, 1], x[0, 2]
        row[4], row[5], row[6], row[7] = (self.hydraulics.u[0], self.hydraulics.spool_pct,
                                          self.lvdt.y, counter)

    # ---- timers ------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Wall-clock timers at ``now`` [s]: delayed frames, heartbeats; in real time also
        the watchdog, Valve_Status and cyclic sensors."""
        if self._delayed:
            self._flush_delayed(now)
        t = self.plant.t
        if now >= self._next_hb:
            self._send_heartbeats(t)
            self._next_hb = _next_deadline(self._next_hb, self.config.heartbeat_period_s, now)
        if self.lockstep:
            return
        if not self.started:
            if self.config.sensors.trigger != "cyclic":
                return
            self._start(now)  # sensors on their own timers need no SYNC to start
        valve = self.valve
        deadline = valve.watchdog_deadline()
        if now > deadline:
            self._advance_to(deadline)  # the spool leaves at the deadline, not when we noticed
            valve.watchdog(now)
        if now >= self._next_status:
            self._advance_to(now)
            t = self.plant.t
            valve.monitor(t)
            self._send_status(t, now)
            self._next_status = _next_deadline(self._next_status, self.config.valve.status_period_s, now)
        if now >= self._next_cyclic:
            row = self._trace_row()
            status = self.sensors.sample((now - self._t0) - self.plant.t, self._cyclic_counter, row)
            changes = self.hydraulics.changes
            t = self.plant.t
            valve.monitor(t)
            if row >= 0 and self.hydraulics.changes != changes:  # the spool moved after the sample
                self.sensors.retrace_spool(row)
            self._send_sensors(self._cyclic_counter, t, now, status)
            self._cyclic_counter = (self._cyclic_counter + 1) & 0xFF
            self._next_cyclic = _next_deadline(self._next_cyclic, self.config.sensors.cycle_time_s, now)

    def _flush_delayed(self, now: float) -> None:
        keep = []
        for due, msg in self._delayed:
            if due <= now:
                self._send(msg)
            else:
                keep.append((due, msg))
        self._delayed = keep

    def next_due(self, now: float) -> float:
        """The next wall-clock instant a timer needs attention (for the receive timeout)."""
        due = self._next_hb
        if self._delayed:
            due = min(due, min(d for d, _ in self._delayed))
        if self.started and not self.lockstep:
            due = min(due, self._next_status, self._next_cyclic, self.valve.watchdog_deadline())
        return due

    # ---- thread ------------------------------------------------------------------------
    def start(self) -> None:
        """Run :meth:`run` in a daemon thread until :meth:`stop`."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._thread_main, name="ehs-plant", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the thread to finish and wait for it (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _thread_main(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # reported to the owner, who decides
            self.error = exc
            log.exception("emulator thread stopped by an error")

    def run(self, duration: float | None = None) -> None:
        """Serve the bus in the calling thread until :meth:`stop` (or ``duration`` s)."""
        bus, stop = self.bus, self._stop
        end = math.inf if duration is None else time.monotonic() + duration
        while not stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            timeout = min(max(self.next_due(now) - now, 0.0), 0.01, end - now)
            msg = bus.recv(timeout)
            now = time.monotonic()
            if msg is not None:
                self.handle(msg, sync_arrival(msg, now, self.sync_id))
            else:
                self.tick(now)


#: a frame's bus timestamp older than this [s] is taken for another clock's, not its arrival
ARRIVAL_MAX_AGE_S = 0.1


def sync_arrival(msg: can.Message, now: float, sync_id: int) -> float:
    """The instant [s, monotonic] a SYNC reached this node, for a node served in a thread or
    process of its own: the frame's bus timestamp (python-can's virtual bus stamps a frame
    with ``time.time()`` as it is sent, SocketCAN with the kernel's receive time) carried
    onto the monotonic clock of ``now``, its receipt here. The sensors sample when SYNC
    reaches them, not when this thread got the GIL or was scheduled: that wait (tens to
    hundreds of microseconds, varying) read as the sample instant is position noise the
    loop cannot correct (velocity x the jitter). Any other frame, a SYNC without a
    timestamp or one that does not fit (older than ARRIVAL_MAX_AGE_S, or in the future):
    ``now``."""
    if msg.arbitration_id != sync_id or not msg.timestamp:
        return now
    waited = time.time() - msg.timestamp
    return now - waited if 0.0 <= waited < ARRIVAL_MAX_AGE_S else now


def _next_deadline(previous: float, period: float, now: float) -> float:
    """The next periodic deadline after ``previous``; skips ahead (no burst) if behind."""
    nxt = previous + period
    return nxt if nxt > now else now + period
