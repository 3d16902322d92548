"""The controller daemon: everything around the loop that is not the cycle itself.

:func:`build_loop` wires one :class:`~ehs_rt.runtime.loop.ControlLoop` from validated
configuration (controller, reference, supervisor settings) onto an open bus;
:class:`Reporter` is the non-RT thread that prints the once-a-second statistics line,
overrun warnings (at most one a second) and state changes, so the loop never logs;
:func:`run_daemon` is ``ehs-rt run``: bus, optional candump logger and recorder, RT
settings, signals (SIGINT/SIGTERM stop, SIGUSR1 resets a latched fault), the run, and the
shutdown (DISABLED on the bus, recorder flushed, summary printed).
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from ehs_rt.axis.config import AxisConfig, axis_config
from ehs_rt.axis.plant import split_setpoint_trajectory
from ehs_rt.config import ConfigError
from ehs_rt.control import make_controller
from ehs_rt.reference import paper_reference
from ehs_rt.runtime.loop import COLUMNS, ControlLoop, LoopResult
from ehs_rt.runtime.options import DaemonOptions
from ehs_rt.runtime.setpoint import SetpointReference
from ehs_rt.runtime.settings import DaemonSettings
from ehs_rt.runtime.supervisor import Fault, State

log = logging.getLogger("ehs_rt.daemon")

#: frames the controller node consumes (kernel receive filters on socketcan)
RECEIVE_MESSAGES = ("LVDT_Position", "Pressure", "Valve_Status", "EStop", "Setpoint")
#: ``ehs-rt run`` gives up (exit :data:`EXIT_NO_ANSWER`) when, this long after its first
#: cycle [s of wall clock, at least :data:`NO_ANSWER_PERIODS` periods], the loop is still
#: in INIT and a node it waits for has sent no valid frame
NO_ANSWER_S = 3.0
NO_ANSWER_PERIODS = 50
#: the exit code of a run no node answered (the bus or the nodes are not there: an error
#: of the set-up, as a missing interface is)
EXIT_NO_ANSWER = 2
#: the nodes the loop waits for before READY: (name, the message it sends)
AWAITED_NODES = (("LVDT node", "LVDT_Position"), ("pressure node", "Pressure"),
                 ("valve node", "Valve_Status"))


@dataclass(frozen=True)
class ControlSetup:
    """What the loop controls with: the axis tables, the controller name, the reference."""

    axis: AxisConfig
    controller: str
    reference: Any
    reference_name: str


def control_setup(settings: DaemonSettings, controller: str = "cfvftc-adc",
                  case: int | None = None, gains: str = "default",
                  base_dir: str | Path | None = None, setpoints: bool = True) -> ControlSetup:
    """Axis tables and the reference from the daemon's configuration.

    ``[trajectory] kind = "setpoint"`` follows Setpoint frames (``[setpoint]`` limits);
    with ``setpoints=False`` (a run without a supervisor on the bus: ``ehs-rt demo``) the
    paper's ``case`` instead. Any other kind is the control core's
    :func:`ehs_rt.reference.make_reference`; without a ``[trajectory]`` table the paper's
    ``case`` (default 1).
    """
    raw, follow = split_setpoint_trajectory(settings.raw)
    axis = axis_config(raw, base_dir, gains)
    lp = settings.loop
    ref: Any
    if follow and not setpoints:
        ref, name = paper_reference(case or 1), (f"paper case {case or 1} (the file's "
                                                  "[trajectory] follows Setpoint frames, "
                                                  "which no supervisor sends here)")
    elif follow:
        ref = SetpointReference(settings.setpoint, lp.period_s, lp.period_s * lp.time_scale)
        name = "setpoint frames"
    elif axis.trajectory is not None:
        ref, name = axis.trajectory, f"[trajectory] {axis.trajectory.kind}"
    else:
        ref, name = paper_reference(case or 1), f"paper case {case or 1}"
    return ControlSetup(axis, controller, ref, name)


def build_loop(bus: Any, codecs: Any, validator: Any, settings: DaemonSettings,
               setup: ControlSetup, *, sink: Any = None, controller: Any = None,
               **loop_options: Any) -> ControlLoop:
    """A ready-to-run loop on ``bus`` (the controller is built and its rate checked).

    ``controller``: an object of the loop's ``Controller`` protocol to run instead of the
    one ``setup.controller`` names (e.g. the identification experiment's).
    ``loop_options``: the keyword arguments of :class:`ControlLoop` (``clock``,
    ``profile``)."""
    ctrl = controller if controller is not None else make_controller(
        setup.controller, n_axes=1, T=settings.loop.period_s, model=setup.axis.model,
        gains=setup.axis.gains, valve=setup.axis.model_valve)
    return ControlLoop(bus, codecs, validator, ctrl, setup.reference, settings,
                       setup.axis.model, sink=sink, **loop_options)


class Reporter(threading.Thread):
    """Non-RT thread (polls every 50 ms): faults as they latch, named with the stall they
    follow; recoveries; state changes; one statistics line every ``stats_interval_s``
    (overruns and stalls are in it); and a warning, at most once per
    ``warn_interval_s``, only when a budget is at risk: half the overrun budget in a row,
    a stall longer than the valve's command watchdog, the reject bucket over half its
    budget, bus errors. Reads the loop's counters; never touches the bus. When the loop
    stops, what it latched, recovered or put at risk since the last poll is reported
    before the summary (a run that ends within a poll of a stall still names it)."""

    #: wall-clock seconds between two looks at the loop's counters
    poll_s = 0.05

    def __init__(self, loop: ControlLoop, out: Callable[[str], None] | None = None,
                 give_up_s: float | None = None) -> None:
        super().__init__(name="ehs-reporter", daemon=True)
        self.loop = loop
        #: stop the loop when it is still in INIT this long [s] after its first cycle with
        #: a node it waits for silent (None: wait for ever); :attr:`silent` names them
        self.give_up_s = give_up_s
        self.silent: list[str] = []
        #: where the lines go: ``out(line)`` when given (a harness' progress), else the
        #: ``ehs_rt.daemon`` logger at each line's level
        self.out = out
        self._halt = threading.Event()
        self.lines = 0
        self._seen = {"faults": 0, "recoveries": 0, "risks": 0, "stalls": 0, "errors": 0}
        self._kept = ""
        self._said: dict[str, str] = {}
        self._bucket_high = False
        self._next_warn = 0.0

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=2.0)

    def run(self) -> None:
        lp = self.loop.settings.loop
        sv = self.loop.sv
        last_state = sv.state
        next_stats = time.monotonic() + lp.stats_interval_s
        blocked = sv.start_blocked
        give_up_at = None
        while not self._halt.wait(self.poll_s):
            now = time.monotonic()
            if self.give_up_s is not None:
                if give_up_at is None and self.loop.cycles:
                    give_up_at = now + self.give_up_s
                if sv.state != State.INIT:
                    self.give_up_s = None  # it got going: never give up later
                elif give_up_at is not None and now >= give_up_at:
                    self.give_up_s = None
                    self.silent = silent_nodes(self.loop)
                    if self.silent:
                        self.loop.stop()
            self._events()
            state = sv.state
            if blocked and not sv.start_blocked:
                blocked = False
                self._say(logging.INFO, f"reset at cycle {self.loop.k}: the valve is claimed and the loop "
                         "may start")
            if state != last_state:
                self._say(logging.INFO, f"state {last_state.name} -> {state.name} at cycle {self.loop.k}")
                last_state = state
            if now >= self._next_warn:
                warning = self._warning()
                if warning:
                    self._say(logging.WARNING, f"warning: {warning}")
                    self._next_warn = now + lp.warn_interval_s
            if lp.stats_interval_s > 0 and now >= next_stats:
                next_stats = now + lp.stats_interval_s
                self._say(logging.INFO, f"{state.name} | {self.loop.stats.summary_line()} | stalls "
                         f"{self.loop.log.stalls.total} | rejects {self.loop.validator.rejected_total}")
                self.lines += 1
        self._events()  # what the last cycles latched or recovered, before the summary
        while warning := self._warning():  # and each budget they put at risk, however soon
            self._say(logging.WARNING, f"warning: {warning}")

    def _say(self, level: int, line: str) -> None:
        if self.out is not None:
            self.out(line)
        else:
            log.log(level, line)

    def _events(self) -> None:
        """Faults, recoveries and a latch that waits for an operator, as they happen."""
        loop, sv, seen = self.loop, self.loop.sv, self._seen
        while seen["faults"] < len(loop.log.faults):
            ev = loop.log.faults[seen["faults"]]
            seen["faults"] += 1
            self._say(logging.ERROR, f"FAULT {ev.text()} at cycle {ev.k} (safe command: "
                     f"{sv.safety.safe_state.upper()}; {latch_text(sv)})")
        while seen["recoveries"] < len(loop.log.recoveries):
            self._say(logging.WARNING, f"recovered from {loop.log.recoveries[seen['recoveries']].text()}")
            seen["recoveries"] += 1
        if sv.keep_latched != self._kept:
            self._kept = sv.keep_latched
            if self._kept and sv.safety.auto_reset and sv.state == State.FAULT:
                self._say(logging.ERROR, f"FAULT stays latched: {self._kept}; reset: "
                          f"{sv.reset_by()}")
        for attr in ("reset_refused", "valve_wait"):
            text = getattr(sv, attr)
            if text != self._said.get(attr, "") and text:
                self._say(logging.WARNING,
                          f"{'reset refused' if attr == 'reset_refused' else 'held'}: {text}")
            self._said[attr] = text

    def _warning(self) -> str:
        """The first budget at risk since the last look ('' if none)."""
        loop, seen = self.loop, self._seen
        safety = loop.sv.safety
        if loop.overrun_risks > seen["risks"]:
            seen["risks"] = loop.overrun_risks
            return (f"{loop.overrun_risk_at} overruns in a row (OVERRUN_BUDGET after "
                    f"{safety.overrun_budget}; longest run of missed deadlines "
                    f"{loop.stats.longest_miss_run})")
        stall = loop.log.stalls.last
        if loop.log.stalls.total > seen["stalls"]:
            seen["stalls"] = loop.log.stalls.total
            watchdog = loop.log.valve_watchdog_s
            if stall is not None and watchdog and stall.length_ms > watchdog * 1e3:
                return (f"{stall.text()}, longer than the valve's {watchdog * 1e3:g} ms "
                        f"command watchdog ({stall.skipped} deadlines skipped)")
        high = loop.sv.reject_bucket > 0.5 * safety.e2e_budget
        if high and not self._bucket_high:
            self._bucket_high = True
            return (f"rejected frames: {loop.sv.reject_bucket:.0f} in the bucket, E2E_BUDGET "
                    f"above {safety.e2e_budget}")
        self._bucket_high = high
        errs = loop.port.tx_errors + loop.port.rx_errors
        if errs > seen["errors"]:
            seen["errors"] = errs
            return (f"bus errors: {loop.port.tx_errors} send, {loop.port.rx_errors} receive (ENOBUFS "
                    f"or interface down?)")
        return ""


def silent_nodes(loop: ControlLoop) -> list[str]:
    """The nodes the loop waits for that have sent no valid frame yet, each as "the LVDT
    node (LVDT_Position 0x190: nothing received)" or with the count of its rejected
    frames (the valve node only with ``[safety] require_valve_status``)."""
    out = []
    for name, message in AWAITED_NODES:
        if message == "Valve_Status" and not loop.sv.safety.require_valve_status:
            continue
        st = loop.validator.stats(message)
        if st["accepted"]:
            continue
        rejected = sum(st["rejects"].values())
        what = f"{rejected} frames rejected" if rejected else "no valid frame"
        out.append(f"the {name} ({message} 0x{loop.validator.codec(message).frame_id:03X}: "
                   f"{what})")
    return out


def latch_text(sv: Any) -> str:
    """What ends a latched fault: the operator's reset, or auto_reset and its limits."""
    if not sv.safety.auto_reset:
        return f"latched until reset: {sv.reset_by()}"
    if sv.keep_latched:
        return f"latched until reset ({sv.keep_latched}): {sv.reset_by()}"
    return "auto_reset: reset once its cause has cleared"


def summary(result: LoopResult, loop: ControlLoop, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The run's figures as JSON-able values (printed at exit, ``--json``)."""
    m = result.metrics
    d: dict[str, Any] = {
        "cycles": result.cycles,
        "elapsed_s": result.elapsed_s,
        "state": result.state.name,
        "faults": result.fault_count,
        "last_fault": Fault(result.last_fault).name,
        "overruns": result.stats.overruns,
        "missed_cycles": result.stats.missed_cycles,
        "rx_rejects": result.rejects,
        "predicted_cycles": loop.sv.predicted,
        "skip_predicted": loop.phase.skip_predicted,
        "valve_fault_code": valve_fault_name(loop),
        "late_frames": loop.sampling.late_frames,
        "tx_errors": loop.port.tx_errors,
        "rx_errors": loop.port.rx_errors,
        "rms": m["rms"],
        "max_abs": m["max_abs"],
        "rms_after_3s": m["rms_after_3s"],
        "active_cycles": m["active_cycles"],
        "auto_reset": loop.sv.safety.auto_reset,
        "stall_ms": loop.log.stalls.threshold_ms,
        "stalls_total": loop.log.stalls.total,
        "stalls": [st.as_dict() for st in loop.log.stalls.stalls()],
        "fault_events": [_fault_dict(ev, loop) for ev in loop.log.faults],
        "recoveries": [r.as_dict() for r in loop.log.recoveries],
        "latched_because": loop.sv.waiting_for()
                           if result.state == State.FAULT else None,
        "held_because": (loop.sv.waiting_for() or None)
                        if result.state != State.FAULT else None,
        "stats": result.stats.as_dict(),
    }
    if extra:
        d.update(extra)
    return d


def _fault_dict(ev: Any, loop: ControlLoop) -> dict[str, Any]:
    """A fault event with the recovery that ended it (None: reset by hand or latched)."""
    d = ev.as_dict()
    rec = next((r for r in loop.log.recoveries if r.fault is ev), None)
    d["recovered"] = None if rec is None else {"t_s": round(rec.t_s, 6), "cycles": rec.cycles}
    return d


def valve_fault_name(loop: ControlLoop) -> str:
    """The valve's last reported ``Valve_Status.FaultCode`` by its DBC name (e.g.
    COMMAND_WATCHDOG after a stall past its command watchdog, SPOOL_STUCK)."""
    return loop.valve.fault_code_name(int(loop.sv.valve_code))


def summary_text(d: Mapping[str, Any]) -> str:
    """A short table of a run's figures."""
    def f(x: Any) -> str:
        return "-" if x is None else (f"{x:.3e}" if isinstance(x, float) else str(x))

    def us(x: Any) -> str:
        return "-" if x is None else f"{x:.0f}"

    st = d["stats"]
    rows = [
        ("cycles", f(d["cycles"])),
        ("final state", f"{d['state']} (faults {d['faults']}, last {d['last_fault']}"
                        + (f", valve {d['valve_fault_code']})" if d.get("valve_fault_code",
                                                                      "NONE") != "NONE" else ")")),
        *_event_rows(d),
        ("e1 RMS [m]", f(d["rms"])),
        ("e1 RMS after 3 s [m]", f(d["rms_after_3s"])),
        *([("  offline [m]", f"{f(d['offline_rms_after_3s'])} (this run: "
                             f"{d['offline_ratio']:.2f}x)")] if d.get("offline_ratio") else []),
        ("e1 max |.| [m]", f(d["max_abs"])),
        ("overruns", f"{d['overruns']} (missed {d['missed_cycles']})"),
        ("rx rejects", f(d["rx_rejects"])),
        ("predicted cycles", f(d["predicted_cycles"])),
        ("predicted skipped deadlines", f(d.get("skip_predicted"))),
        ("cycle p50/p99/max [us]", "/".join(us(st["cycle_us"][q]) for q in ("p50", "p99", "max"))),
        ("SYNC->command p50/p99 [us]", "/".join(us(st["s2c_us"][q]) for q in ("p50", "p99"))),
        ("late sensor frames", f(d.get("late_frames"))),
    ]
    if "stalls_total" in d:  # after the overruns
        longest = max(d["stalls"], key=lambda s: s["length_ms"], default=None)
        rows.insert([r[0] for r in rows].index("overruns") + 1, (
            f"stalls > {d['stall_ms']:g} ms", "none" if longest is None else
            f"{d['stalls_total']} (longest {longest['length_ms']:.1f} ms at t = "
            f"{longest['t_s']:.3f} s, {longest['skipped']} deadlines skipped)"))
    for key in ("frames_tx", "frames_rx"):
        if key in d:
            rows.append((key.replace("_", " "), f(d[key])))
    for key, what in (("recording", "rows"), ("candump", "frames")):
        out = d.get(key)
        if out:
            state = "" if out["complete"] else "INCOMPLETE, "
            rows.append((key, f"{out['path']} ({state}{out[what]} {what})"))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


#: fault lines listed in the summary table (the JSON has them all)
MAX_FAULT_ROWS = 6


def _event_rows(d: Mapping[str, Any]) -> list[tuple[str, str]]:
    """One row per fault of the run: what it was, the stall it followed, how it ended."""
    rows = []
    events = d.get("fault_events", ())
    for i, ev in enumerate(events[:MAX_FAULT_ROWS]):
        rec = ev.get("recovered")
        if rec is not None:
            ending = f"recovered in {rec['cycles']} cycles (ACTIVE again at t = {rec['t_s']:.3f} s)"
        elif i < len(events) - 1:
            ending = "reset"
        else:
            ending = "latched" + (f" ({d['latched_because']})" if d.get("latched_because")
                                  else "")
        rows.append((f"fault {i + 1}", f"{ev['text']}; {ending}"))
    if len(events) > MAX_FAULT_ROWS:
        rows.append(("", f"... {len(events) - MAX_FAULT_ROWS} more (JSON: fault_events)"))
    return rows


def install_signals(loop: ControlLoop) -> Callable[[], None]:
    """SIGINT/SIGTERM stop the loop after its current cycle; SIGUSR1 resets a latched fault.
    Returns a function that restores the previous handlers."""
    old = {}

    def stop(signum, frame):  # noqa: ARG001
        loop.stop()

    def reset(signum, frame):  # noqa: ARG001
        loop.request_reset()

    for sig, fn in ((signal.SIGINT, stop), (signal.SIGTERM, stop), (signal.SIGUSR1, reset)):
        old[sig] = signal.signal(sig, fn)

    def restore() -> None:
        for sig, fn in old.items():
            signal.signal(sig, fn)

    return restore


def _warn(line: str) -> None:
    log.warning("warning: %s", line)


def run_daemon(opts: DaemonOptions) -> int:
    """``ehs-rt run``: see :mod:`ehs_rt.cli.run` for the flags and the exit codes."""
    from ehs_rt.can import FrameValidator, check_bus_load, load_codecs
    from ehs_rt.outputs import EXIT_OUTPUT_LOST, check_output_file, write_json
    from ehs_rt.runtime.candump import CandumpWriter, check_log_path
    from ehs_rt.runtime.loop import CODEC_NEEDS
    from ehs_rt.runtime.profile import open_profile, profile_name
    from ehs_rt.runtime.recorder import Recorder
    from ehs_rt.runtime.settings import load_settings
    from ehs_rt.runtime.unclean import RunMarker, last_run_latch, last_run_unclean
    from ehs_rt.timing.rt import apply_rt, rt_section

    if opts.duration is not None and not 0 < opts.duration < math.inf:
        raise ConfigError(f"--duration {opts.duration!r} is invalid; valid: a finite "
                          "number of seconds > 0 (without it the daemon runs until stopped)")
    overrides = {}
    if opts.rate is not None:
        overrides["rate_hz"] = opts.rate
    if opts.time_scale is not None:
        overrides["time_scale"] = opts.time_scale
    settings = load_settings(opts.config, overrides)
    base = Path(opts.config).parent if opts.config else None
    setup = control_setup(settings, opts.controller, gains=opts.gains, base_dir=base)
    rt = opts.rt
    codecs = load_codecs(opts.dbc, CODEC_NEEDS, "the controller")
    check_bus_load(codecs, settings.loop.rate_hz / settings.loop.time_scale,
                   opts.bus.effective_bitrate)
    for flag, path in (("--record", opts.record), ("--candump", opts.candump),
                       ("--json", opts.json), ("--run-marker", opts.run_marker)):
        check_output_file(flag, path)
    if opts.candump:
        check_log_path(opts.candump)
    # kernel receive filters on socketcan; elsewhere python-can filters in software, and a
    # filtered frame at the head of the queue ends a non-blocking recv(0) early, so the
    # loop (which ignores and counts foreign ids) gets everything
    iface = opts.bus.resolved()
    profile = profile_name(settings, opts.profile)
    receive_ids = (codecs.ids(RECEIVE_MESSAGES) if iface.get("interface") == "socketcan"
                   else None)  # (the same ids under both profiles)
    unclean = last_run_unclean(opts.record, opts.run_marker)
    latched = last_run_latch(opts.run_marker)
    # the signal handlers stay until the summary is written: a second SIGINT/SIGTERM while
    # the recorder flushes or the summary is written does not kill the process
    with contextlib.ExitStack() as on_exit:
        recorder = None
        if opts.record:
            recorder = Recorder(opts.record, COLUMNS, capacity=settings.loop.record_capacity,
                                on_error=lambda m: _warn(f"{m}; the loop goes on without "
                                                         "recording"))
            for old, new in recorder.kept:
                log.info("ehs-rt run: kept the earlier %r as %r", str(old), str(new))
        marker = RunMarker(opts.run_marker, latched)
        bus = opts.bus.open(receive_ids=receive_ids)
        dump_bus = candump = None
        bus_profile = None
        try:
            if opts.candump:
                dump_bus = opts.bus.open(receive_ids=None)
                candump = CandumpWriter(dump_bus, opts.candump,
                                        on_error=lambda m: _warn(f"{m}; the loop goes on"))
                for old, new in candump.kept:
                    log.info("ehs-rt run: kept the earlier %r as %r", str(old), str(new))
            # the profile's start-up (CANopen: NMT, SDO) on a bus object of its own; a
            # start-up error ends the run here, before any valve command
            bus_profile = open_profile(profile, settings, codecs,
                                       lambda: opts.bus.open(receive_ids=None), base)
            codecs = bus_profile.codecs
            validator = FrameValidator(codecs, expected=expected_frames(settings))
            loop = build_loop(bus, codecs, validator, settings, setup, sink=recorder,
                              profile=bus_profile.peers)
            loop.on_cycle = bus_profile.on_cycle
            log.info(f"ehs-rt run: {setup.controller} at {settings.loop.rate_hz:g} Hz "
                     f"(wall-clock cycle {settings.loop.wall_period_ns / 1e6:g} ms), reference "
                     f"{setup.reference_name}, {settings.loop.mode} mode, {profile} profile; "
                     f"Ctrl-C or SIGTERM stops, SIGUSR1 resets a fault")
            if latched:
                loop.sv.block_start(Fault.__members__.get(latched, Fault.NONE))
                log.warning(f"ehs-rt run: the last run ended with {latched} latched: the valve "
                            "stays DISABLED until an operator's reset (SIGUSR1; an EStop RESET "
                            "frame only for a fault the bus may clear, docs/safety.md)")
            elif unclean and settings.safety.start_disabled_after_crash:
                loop.sv.block_start()
                log.warning(f"ehs-rt run: the last run ended uncleanly ({unclean}): the valve "
                            "stays DISABLED until a reset (SIGUSR1 or an EStop RESET frame), "
                            "auto_start or not ([safety] start_disabled_after_crash = false "
                            "starts by itself)")
            on_exit.callback(install_signals(loop))
            give_up = max(NO_ANSWER_S, NO_ANSWER_PERIODS * settings.loop.wall_period_ns * 1e-9)
            reporter = Reporter(loop, give_up_s=give_up)
            try:
                for line in apply_rt(rt):
                    log.log(logging.WARNING if line.startswith("warning") else logging.INFO,
                            "rt: %s", line)
                reporter.start()
                with rt_section():
                    result = loop.run(duration_s=opts.duration)
            finally:
                loop.shutdown_command()
                reporter.stop()
        finally:
            if candump is not None:
                candump.stop()  # writes what is queued (the shutdown commands), closes the log
            if dump_bus is not None:
                dump_bus.shutdown()
            if bus_profile is not None:
                bus_profile.close()
            bus.shutdown()
            if recorder is not None:
                recorder.close()
        d = summary(result, loop, {"recorded": recorder.count if recorder else None,
                                   "recording": recorder.summary() if recorder else None,
                                   "candump": None if candump is None else {
                                       "path": opts.candump, "frames": candump.frames,
                                       "complete": candump.complete,
                                       "error": candump.error},
                                   "unclean_start": unclean, "latched_at_start": latched,
                                   "profile": profile,
                                   **bus_profile.summary()})
        print(summary_text(d), file=sys.stderr, flush=True)
        lost = [x.error for x in (recorder, candump) if x is not None and x.error]
        if not write_json("--json", opts.json, d, sys.stderr, "ehs-rt run"):
            lost.append(f"--json {opts.json!r}")
        for what in lost:
            log.error("ehs-rt run: incomplete output: %s", what)
        _end_marker(marker, loop, result)
        if reporter.silent:
            where = " ".join(str(iface.get(k)) for k in ("interface", "channel") if iface.get(k))
            log.error(f"ehs-rt run: error: no answer on {where} in {give_up:g} s from "
                      f"{', '.join(reporter.silent)}: is the rig (or ehs-plant) on this bus "
                      "and running?")
            return EXIT_NO_ANSWER
        return (1 if result.state == State.FAULT else 0) | (EXIT_OUTPUT_LOST if lost else 0)


def _end_marker(marker: Any, loop: ControlLoop, result: LoopResult) -> None:
    """A run ending with a fault latched keeps its marker with the fault in it, one still
    holding its start keeps the marker as it was (either way the next start holds the
    valve); only a run that ends free removes it."""
    sv = loop.sv
    if result.state == State.FAULT:
        marker.latch(Fault(sv.fault).name, latch_text(sv))
    elif not sv.start_blocked:
        marker.clear()  # a clean end: the next start is a normal one


def expected_frames(settings: DaemonSettings) -> dict[str, float | None]:
    """Frames the controller's validator expects and their nominal period [s] (wall clock;
    None for event messages)."""
    P = settings.loop.period_s * settings.loop.time_scale
    return {"LVDT_Position": P, "Pressure": P, "Valve_Status": 0.01, "EStop": None,
            "Setpoint": None}
