"""Scripted sensor and valve nodes: the smallest bus partner the loop can close on.

No physics: the LVDT answers SYNC(k) with a scripted position, the pressure node with
scripted pressures, the valve node mirrors the control word in Valve_Status (every
``status_every`` SYNCs) and can be told to report a fault. Every Valve_Command is logged
with the SYNC counter it followed, so a test can check which command went out in which
cycle. Used by the loop tests (deterministic failures on demand) and ``ehs-rt bench loop``;
the plant emulator (:mod:`firmware_sim`) is the realistic partner.

Example::

    nodes = ScriptedNodes(can.Bus(interface="virtual", channel="x"), load_codecs())
    nodes.start()
    nodes.y = 0.01            # the LVDT now reports 10 mm
    nodes.drop_lvdt = True    # ... or nothing at all
    nodes.stop()
"""

from __future__ import annotations

import threading
import time
from typing import Any

from ehs_rt.runtime.supervisor import ControlWord, ValveState

_DEVICE_FOR_WORD = {int(ControlWord.DISABLED): ValveState.DISABLED,
                    int(ControlWord.DISABLED_RESET): ValveState.DISABLED,
                    int(ControlWord.HOLD): ValveState.HOLD,
                    int(ControlWord.HOLD_RESET): ValveState.HOLD,
                    int(ControlWord.ACTIVE): ValveState.ACTIVE,
                    int(ControlWord.ACTIVE_RESET): ValveState.ACTIVE}


class ScriptedNodes:
    """LVDT, pressure and valve nodes answering SYNC with scripted values, in a thread
    (or, with ``cyclic_period_s``, sending on their own timer with their own counter).

    Attributes a test may change at any time: ``y`` [m], ``p_a``, ``p_b``, ``p_s`` [Pa],
    ``drop_lvdt``, ``drop_pressure``, ``silent`` (answer nothing), ``corrupt_lvdt`` (bad
    CRC), ``valve_fault`` (FaultCode to report, 0 = healthy), ``lvdt_out_of_range``,
    ``answer_delay_s`` (answer SYNC this late).
    ``commands`` lists ``(sync_counter, control_word, spool_pct, hold_pct)`` per
    Valve_Command received; ``syncs`` counts SYNC frames.
    """

    def __init__(self, bus: Any, codecs: Any, *, y: float = 0.0, p_a: float = 3.5e6,
                 p_b: float = 3.5e6, p_s: float = 7e6, status_every: int = 10,
                 cyclic_period_s: float | None = None) -> None:
        self.bus = bus
        self.codecs = codecs
        self.y = y
        self.p_a = p_a
        self.p_b = p_b
        self.p_s = p_s
        self.status_every = status_every
        self.cyclic_period_s = cyclic_period_s
        self.cyclic_counter = 0
        self.drop_lvdt = False
        self.drop_pressure = False
        self.silent = False
        self.corrupt_lvdt = False
        self.lvdt_out_of_range = False
        self.valve_fault = 0
        self.answer_delay_s = 0.0
        self.commands: list[tuple[int, int, float, float]] = []
        self.syncs = 0
        self.last_sync = -1
        self._word = int(ControlWord.INIT)
        self._latched = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sync_id = codecs["SYNC"].frame_id
        self._cmd = codecs["Valve_Command"]
        self._cmd_id = self._cmd.frame_id
        self._lvdt = codecs["LVDT_Position"]
        self._pres = codecs["Pressure"]
        self._vstat = codecs["Valve_Status"]
        self._sup_estop = codecs["EStop"]
        self._sup_set = codecs["Setpoint"]
        self._vcount = 0
        self._ecount = 0
        self._scount = 0

    def start(self) -> ScriptedNodes:
        self._thread = threading.Thread(target=self._run, name="scripted-nodes", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    # ---- what a supervisor would send -------------------------------------------------
    def send_estop(self, command: int) -> None:
        """An EStop frame (1 STOP, 2 RESET)."""
        c = self._sup_estop
        c.values[c.index("Command")] = command
        c.pack(self._ecount)
        self._ecount = (self._ecount + 1) & 0xFF
        self.bus.send(c.msg)

    def send_setpoint(self, position: float, velocity: float = 0.0) -> None:
        """A Setpoint frame [m, m/s]."""
        c = self._sup_set
        c.values[c.index("PositionRef")] = position
        c.values[c.index("VelocityRef")] = velocity
        c.pack(self._scount)
        self._scount = (self._scount + 1) & 0xFF
        self.bus.send(c.msg)

    # ---- the nodes ----------------------------------------------------------------------
    def answer(self, k8: int) -> None:
        """Send LVDT(k8), Pressure(k8) and, every ``status_every``, Valve_Status."""
        if self.silent:
            return
        if not self.drop_lvdt:
            c = self._lvdt
            v = c.values
            v[c.index("Position")] = self.y
            v[c.index("OutOfRange")] = 1 if self.lvdt_out_of_range else 0
            c.pack(k8)
            if self.corrupt_lvdt:
                c.data[7] ^= 0x5A
            self.bus.send(c.msg)
        if not self.drop_pressure:
            c = self._pres
            v = c.values
            v[c.index("P_A")] = self.p_a
            v[c.index("P_B")] = self.p_b
            v[c.index("P_S")] = self.p_s
            c.pack(k8)
            self.bus.send(c.msg)
        if self.syncs % self.status_every == 0:
            self.send_valve_status()

    def send_valve_status(self) -> None:
        c = self._vstat
        v = c.values
        if self.valve_fault:
            self._latched = True
        if self._latched:
            state = ValveState.FAULT_DISABLED
        else:
            state = _DEVICE_FOR_WORD.get(self._word, ValveState.INIT)
        v[c.index("DeviceState")] = int(state)
        v[c.index("FaultCode")] = self.valve_fault if self._latched else 0
        c.pack(self._vcount)
        self._vcount = (self._vcount + 1) & 0xFF
        self.bus.send(c.msg)

    def _run(self) -> None:
        recv = self.bus.recv
        period = self.cyclic_period_s
        due = time.monotonic() + (period or 0.0)
        while not self._stop.is_set():
            if period is not None:  # cyclic sensors: own timer, own counter
                now = time.monotonic()
                if now >= due:
                    self.cyclic_sample()
                    due = max(due + period, now)
                msg = recv(max(0.0, min(0.05, due - time.monotonic())))
            else:
                msg = recv(0.05)
            if msg is not None:
                self.handle(msg)

    def cyclic_sample(self) -> None:
        """Cyclic sensors: one sample on their own timer, under their own counter."""
        self.syncs += 1
        self.answer(self.cyclic_counter)
        self.cyclic_counter = (self.cyclic_counter + 1) & 0xFF

    def handle(self, msg: Any, later: list[int] | None = None) -> None:
        """One frame from the controller: a SYNC is answered (``answer_delay_s`` late: in
        this thread it sleeps that long; with ``later`` its counter is appended there for
        the caller to answer after the loop's window), a Valve_Command is logged and
        moves the valve's state."""
        fid = msg.arbitration_id
        if fid == self._sync_id:
            self.last_sync = msg.data[0]
            if self.cyclic_period_s is None:
                self.syncs += 1
                if self.answer_delay_s > 0.0:
                    if later is not None:
                        later.append(msg.data[0])
                        return
                    time.sleep(self.answer_delay_s)
                self.answer(msg.data[0])
        elif fid == self._cmd_id:
            c = self._cmd
            if c.unpack(msg.data) == 0:
                v = c.values
                word = int(v[c.index("ControlWord")])
                if word & 8 and not self._word & 8 and not self.valve_fault:
                    self._latched = False  # R bit edge clears the latch
                self._word = word
                self.commands.append((self.last_sync, word, float(v[c.index("SpoolSetpoint")]),
                                      float(v[c.index("HoldSetpoint")])))


class SynchronousNodesBus:
    """The loop's bus with :class:`ScriptedNodes` served in the loop's own thread: each
    frame the loop sends goes straight to :meth:`ScriptedNodes.handle`, so the answers to
    SYNC(k) are queued before the loop starts receiving. No second thread, so nothing
    depends on how the machine schedules one; with a
    :class:`~ehs_rt.timing.clock.VirtualClock` as the loop's clock a run is the same on
    any machine under any load. With ``answer_delay_s`` set, the answers to SYNC(k) go out
    when the loop sends its next frame (its command, after the sample window): late
    frames, as a slow node's, in every cycle. Cyclic sensors (``cyclic_period_s``) send,
    whenever the loop sends a frame, every sample that fell due by ``now_ns()`` (the
    loop's clock [ns])."""

    def __init__(self, bus: Any, nodes: ScriptedNodes, now_ns: Any = None) -> None:
        self.bus = bus
        self.nodes = nodes
        self._later: list[int] = []
        self._now_ns = now_ns
        self._due_ns: int | None = None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        nodes, later = self.nodes, self._later
        while later:
            nodes.answer(later.pop(0))
        period = nodes.cyclic_period_s
        if period is not None and self._now_ns is not None:
            now = self._now_ns()
            if self._due_ns is None:
                self._due_ns = now
            while self._due_ns <= now:  # the sensors' own timer, its own counter
                nodes.cyclic_sample()
                self._due_ns += round(period * 1e9)
        nodes.handle(msg, later)

    def recv(self, timeout: float | None = None) -> Any:
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


class ScriptedRig:
    """A :class:`~ehs_rt.runtime.loop.ControlLoop` closed on :class:`ScriptedNodes` over a
    private virtual channel, recording every cycle in memory (tests, ``bench loop``).

    :param config: a parsed TOML document for the daemon (``[loop]``, ``[safety]``, ...);
        ``[safety] plausibility`` is off unless it says otherwise (the nodes are no plant).
    :param controller: any name of :func:`ehs_rt.control.make_controller`, or an object
        with the controller interface (e.g. a wrapper that injects a slow or NaN step).
    :param clock: the loop's :class:`ehs_rt.timing.clock.Clock` (None: the real one).
    :param codecs: the loop's codecs (None: the DBC's; the loop bench passes the CANopen
        profile's), with ``peers``: their peers (``ControlLoop``'s ``profile``).
    :param synchronous: serve the nodes in the loop's thread (:class:`SynchronousNodesBus`)
        instead of a thread of their own (cyclic sensors on the loop's ``clock``); with a
        ``VirtualClock`` the run is then independent of the machine's load.
    """

    _n = 0

    def __init__(self, config: dict | None = None, controller: Any = "cfvftc-adc",
                 start_nodes: bool = True, clock: Any = None, codecs: Any = None,
                 peers: Any = None, synchronous: bool = False, **node_kw: Any) -> None:
        import os

        import can

        from ehs_rt.can import FrameValidator, load_codecs
        from ehs_rt.runtime.daemon import build_loop, control_setup, expected_frames
        from ehs_rt.runtime.loop import COLUMNS, ControlLoop
        from ehs_rt.runtime.recorder import Recorder
        from ehs_rt.runtime.settings import settings_from_dict

        ScriptedRig._n += 1
        ch = f"ehs-rig-{os.getpid()}-{ScriptedRig._n}"
        config = dict(config or {})
        # scripted nodes are no plant: their position stands still while the reference
        # moves, which the plausibility monitors rightly call frozen; off unless asked for
        config["safety"] = {"plausibility": False, **(config.get("safety") or {})}
        self.settings = settings_from_dict(config)
        self.setup = control_setup(self.settings, controller if isinstance(controller, str)
                                   else "cfvftc-adc")
        self.codecs = codecs if codecs is not None else load_codecs()
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.node_bus = can.Bus(interface="virtual", channel=ch)
        self.nodes = ScriptedNodes(self.node_bus, load_codecs(), **node_kw)
        loop_bus: Any = self.bus
        if synchronous:
            from ehs_rt.timing.clock import SYSTEM_CLOCK

            c = clock if clock is not None else SYSTEM_CLOCK
            # a VirtualClock is looked at without moving it (a reading advances it)
            now_ns = (lambda: c.now_ns) if hasattr(c, "now_ns") else c.monotonic_ns
            loop_bus = SynchronousNodesBus(self.bus, self.nodes, now_ns)
        self.validator = FrameValidator(self.codecs, expected=expected_frames(self.settings))
        self.recorder = Recorder(None, COLUMNS, capacity=1 << 17)
        extra = {} if peers is None else {"profile": peers}
        if isinstance(controller, str):
            self.loop = build_loop(loop_bus, self.codecs, self.validator, self.settings,
                                   self.setup, sink=self.recorder, clock=clock, **extra)
        else:
            self.loop = ControlLoop(loop_bus, self.codecs, self.validator, controller,
                                    self.setup.reference, self.settings, self.setup.axis.model,
                                    sink=self.recorder, clock=clock, **extra)
        if start_nodes and not synchronous:
            self.nodes.start()
        self._data: dict | None = None

    def run(self, max_cycles: int | None = None, duration_s: float | None = None,
            hook: Any = None) -> Any:
        """Run the loop; ``hook(loop, nodes)`` after every cycle (in the loop thread)."""
        if hook is not None:
            nodes = self.nodes
            self.loop.on_cycle = lambda loop: hook(loop, nodes)
        try:
            return self.loop.run(duration_s=duration_s, max_cycles=max_cycles)
        finally:
            self.loop.shutdown_command()

    def close(self) -> dict:
        """Stop the nodes, close the buses and the recorder; returns the recorded columns."""
        if self._data is None:
            self.nodes.stop()
            self.recorder.close()
            self.bus.shutdown()
            self.node_bus.shutdown()
            self._data = self.recorder.data()
        return self._data
