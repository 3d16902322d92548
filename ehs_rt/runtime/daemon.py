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
import json
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ehs_rt.config import ConfigError
from ehs_rt.control import make_controller
from ehs_rt.reference import paper_reference
from ehs_rt.runtime.loop import COLUMNS, ControlLoop, LoopResult
from ehs_rt.runtime.settings import DaemonSettings
from ehs_rt.runtime.setpoint import SetpointReference
from ehs_rt.runtime.supervisor import Fault, State
from ehs_rt.sim.config import AxisConfig, axis_config

log = logging.getLogger("ehs_rt.daemon")

#: frames the controller node consumes (kernel receive filters on socketcan)
RECEIVE_MESSAGES = ("LVDT_Position", "Pressure", "Valve_Status", "EStop", "Setpoint")


@dataclass(frozen=True)
class ControlSetup:
    """What the loop controls with: the axis tables, the controller name, the reference."""

    axis: AxisConfig
    controller: str
    reference: Any
    reference_name: str


def control_setup(settings: DaemonSettings, controller: str = "cfvftc-adc",
                  case: int | None = None, gains: str = "default",
                  base_dir: str | Path | None = None) -> ControlSetup:
    """Axis tables and the reference from the daemon's configuration.

    ``[trajectory] kind = "setpoint"`` follows Setpoint frames (``[setpoint]`` limits);
    any other kind is the control core's :func:`ehs_rt.reference.make_reference`; without
    a ``[trajectory]`` table the paper's ``case`` (default 1).
    """
    raw = dict(settings.raw)
    traj = raw.get("trajectory")
    follow = isinstance(traj, dict) and traj.get("kind") == "setpoint"
    if follow:
        if set(traj) != {"kind"}:
            extra = sorted(set(traj) - {"kind"})[0]
            raise ConfigError(f"[trajectory] kind = 'setpoint' takes no other keys (got "
                              f"{extra!r}); its limits are in [setpoint]")
        raw.pop("trajectory")
    axis = axis_config(raw, base_dir, gains)
    lp = settings.loop
    if follow:
        ref: Any = SetpointReference(settings.setpoint, lp.period_s, lp.period_s * lp.time_scale)
        name = "setpoint frames"
    elif axis.trajectory is not None:
        ref, name = axis.trajectory, f"[trajectory] {axis.trajectory.kind}"
    else:
        ref, name = paper_reference(case or 1), f"paper case {case or 1}"
    return ControlSetup(axis, controller, ref, name)


def build_loop(bus: Any, codecs: Any, validator: Any, settings: DaemonSettings,
               setup: ControlSetup, *, sink: Any = None, extra_columns: Sequence[str] = (),
               probe: Callable | None = None, stats: Any = None,
               controller: Any = None) -> ControlLoop:
    """A ready-to-run loop on ``bus`` (the controller is built and its rate checked).

    ``controller``: an object of the loop's ``Controller`` protocol to run instead of the
    one ``setup.controller`` names (e.g. the identification experiment's)."""
    ctrl = controller if controller is not None else make_controller(
        setup.controller, n_axes=1, T=settings.loop.period_s, model=setup.axis.model,
        gains=setup.axis.gains, valve=setup.axis.model_valve)
    return ControlLoop(bus, codecs, validator, ctrl, setup.reference, settings,
                       setup.axis.model, sink=sink, extra_columns=extra_columns, probe=probe,
                       stats=stats)


class Reporter(threading.Thread):
    """Non-RT thread: state changes and faults as they happen (polled every 50 ms), one
    statistics line every ``stats_interval_s`` and overrun warnings at most once per
    ``warn_interval_s``. Reads the loop's counters; never touches the bus."""

    def __init__(self, loop: ControlLoop, out: Callable[[str], None] | None = None) -> None:
        super().__init__(name="ehs-reporter", daemon=True)
        self.loop = loop
        self.out = out or (lambda line: print(line, file=sys.stderr, flush=True))
        self._halt = threading.Event()
        self.lines = 0

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=2.0)

    def run(self) -> None:
        lp = self.loop.settings.loop
        sv = self.loop.sv
        last_state = sv.state
        last_faults = 0
        warned_overruns = 0
        next_stats = time.monotonic() + lp.stats_interval_s
        next_warn = 0.0
        last_errors = 0
        next_err = 0.0
        while not self._halt.wait(0.05):
            now = time.monotonic()
            state = sv.state
            if sv.fault_count != last_faults:
                last_faults = sv.fault_count
                self.out(f"FAULT {Fault(sv.last_fault).name} at cycle {sv.fault_cycle} "
                         f"(safe command: {sv.safety.safe_state.upper()}; latched until "
                         f"reset: EStop RESET frame or SIGUSR1)")
            if state != last_state:
                self.out(f"state {last_state.name} -> {state.name} at cycle {self.loop.k}")
                last_state = state
            errs = self.loop.tx_errors + self.loop.rx_errors
            if errs > last_errors and now >= next_err:
                self.out(f"warning: bus errors: {self.loop.tx_errors} send, "
                         f"{self.loop.rx_errors} receive (ENOBUFS or interface down?)")
                last_errors = errs
                next_err = now + 1.0
            stats = self.loop.stats
            if stats.overruns > warned_overruns and now >= next_warn and lp.warn_interval_s > 0:
                self.out(f"warning: {stats.overruns - warned_overruns} overrun(s) "
                         f"(missed {stats.missed_cycles} deadlines in total, longest run "
                         f"{stats.longest_miss_run}, last at cycle {stats.last_overrun_cycle})")
                warned_overruns = stats.overruns
                next_warn = now + lp.warn_interval_s
            if lp.stats_interval_s > 0 and now >= next_stats:
                next_stats = now + lp.stats_interval_s
                self.out(f"{state.name} | {stats.summary_line()} | rejects "
                         f"{self.loop.validator.rejected_total}")
                self.lines += 1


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
        "skip_predicted": loop.skip_predicted,
        "valve_fault_code": valve_fault_name(loop),
        "late_frames": loop.late_frames,
        "tx_errors": loop.tx_errors,
        "rx_errors": loop.rx_errors,
        "rms": m["rms"],
        "max_abs": m["max_abs"],
        "rms_after_3s": m["rms_after_3s"],
        "active_cycles": m["active_cycles"],
        "stats": result.stats.as_dict(),
    }
    if extra:
        d.update(extra)
    return d


def valve_fault_name(loop: ControlLoop) -> str:
    """The valve's last reported ``Valve_Status.FaultCode`` by its DBC name (e.g.
    COMMAND_WATCHDOG after a stall past its command watchdog, SPOOL_STUCK)."""
    code = int(loop.sv.valve_code)
    spec = loop.c_vstat.signals[loop.i_vcode]
    return spec.choices.get(code, str(code))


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
        ("e1 RMS [m]", f(d["rms"])),
        ("e1 RMS after 3 s [m]", f(d["rms_after_3s"])),
        ("e1 max |.| [m]", f(d["max_abs"])),
        ("overruns", f"{d['overruns']} (missed {d['missed_cycles']})"),
        ("rx rejects", f(d["rx_rejects"])),
        ("predicted cycles", f(d["predicted_cycles"])),
        ("predicted skipped deadlines", f(d.get("skip_predicted"))),
        ("cycle p50/p99/max [us]", "/".join(us(st["cycle_us"][q]) for q in ("p50", "p99", "max"))),
        ("SYNC->command p50/p99 [us]", "/".join(us(st["s2c_us"][q]) for q in ("p50", "p99"))),
        ("late sensor frames", f(d.get("late_frames"))),
    ]
    for key in ("frames_tx", "frames_rx"):
        if key in d:
            rows.append((key.replace("_", " "), f(d[key])))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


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


def run_daemon(args: Any) -> int:
    """``ehs-rt run``: see :mod:`ehs_rt.cli.run` for the flags."""
    from ehs_rt.can import (FrameValidator, bus_from_args, check_bus_load, effective_bitrate,
                            load_codecs, resolve_config)
    from ehs_rt.runtime.recorder import Recorder
    from ehs_rt.runtime.rt import apply_rt, rt_options_from_args, rt_section
    from ehs_rt.runtime.settings import load_settings

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration {args.duration!r} is invalid; valid: > 0 s")
    overrides = {}
    if args.rate is not None:
        overrides["rate_hz"] = args.rate
    if args.time_scale is not None:
        overrides["time_scale"] = args.time_scale
    settings = load_settings(args.config, overrides)
    base = Path(args.config).parent if args.config else None
    setup = control_setup(settings, args.controller, gains=args.gains, base_dir=base)
    rt = rt_options_from_args(args)
    codecs = load_codecs(args.dbc)
    check_bus_load(codecs, settings.loop.rate_hz / settings.loop.time_scale,
                   effective_bitrate(args))
    # kernel receive filters on socketcan; elsewhere python-can filters in software, and a
    # filtered frame at the head of the queue ends a non-blocking recv(0) early, so the
    # loop (which ignores and counts foreign ids) gets everything
    iface = resolve_config(args.interface, args.channel, getattr(args, "bitrate", None))
    receive_ids = (codecs.ids(RECEIVE_MESSAGES) if iface.get("interface") == "socketcan"
                   else None)
    # the signal handlers stay until the summary is written: a second SIGINT/SIGTERM while
    # the recorder flushes or the summary is written does not kill the process
    with contextlib.ExitStack() as on_exit:
        recorder = None
        if args.record:
            recorder = Recorder(args.record, COLUMNS, capacity=settings.loop.record_capacity)
        bus = bus_from_args(args, receive_ids=receive_ids)
        dump_bus = notifier = None
        try:
            if args.candump:
                dump_bus = bus_from_args(args, receive_ids=None)
                notifier = CandumpWriter(dump_bus, args.candump)
            validator = FrameValidator(codecs, expected=expected_frames(settings))
            loop = build_loop(bus, codecs, validator, settings, setup, sink=recorder)
            print(f"ehs-rt run: {setup.controller} at {settings.loop.rate_hz:g} Hz "
                  f"(wall-clock cycle {settings.loop.wall_period_ns / 1e6:g} ms), reference "
                  f"{setup.reference_name}, {settings.loop.mode} mode; Ctrl-C or SIGTERM stops, "
                  f"SIGUSR1 resets a fault", file=sys.stderr, flush=True)
            on_exit.callback(install_signals(loop))
            reporter = Reporter(loop)
            try:
                for line in apply_rt(rt):
                    print(f"rt: {line}", file=sys.stderr)
                reporter.start()
                with rt_section():
                    result = loop.run(duration_s=args.duration)
            finally:
                loop.shutdown_command()
                reporter.stop()
        finally:
            if notifier is not None:
                notifier.stop()  # drains what is queued (the shutdown commands), closes the log
            if dump_bus is not None:
                dump_bus.shutdown()
            bus.shutdown()
            if recorder is not None:
                recorder.close()
        d = summary(result, loop, {"recorded": recorder.count if recorder else None})
        print(summary_text(d), file=sys.stderr)
        if args.json:
            Path(args.json).write_text(json.dumps(d, indent=2))
        return 1 if result.state == State.FAULT else 0


class CandumpWriter:
    """``--candump FILE``: every frame on a second bus object into ``can.Logger(FILE)``,
    from a thread of its own (not the loop's). Unlike ``can.Notifier``, :meth:`stop`
    first drains what is still queued, so the log ends with the shutdown commands."""

    def __init__(self, bus: Any, path: str, poll_s: float = 0.1) -> None:
        self.bus = bus
        import can

        self.writer = can.Logger(path)
        self.poll_s = poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ehs-candump", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        recv, write = self.bus.recv, self.writer
        while True:
            msg = recv(self.poll_s)
            if msg is not None:
                write(msg)
            elif self._stop.is_set():
                return  # stopped and nothing left to read

    def stop(self, timeout: float = 5.0) -> None:
        """Write what is queued, then close the log (idempotent)."""
        self._stop.set()
        self._thread.join(timeout)
        self.writer.stop()


def expected_frames(settings: DaemonSettings) -> dict[str, float | None]:
    """Frames the controller's validator expects and their nominal period [s] (wall clock;
    None for event messages)."""
    P = settings.loop.period_s * settings.loop.time_scale
    return {"LVDT_Position": P, "Pressure": P, "Valve_Status": 0.01, "EStop": None,
            "Setpoint": None}
