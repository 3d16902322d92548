"""Controller and plant emulator in one process on python-can's ``virtual`` bus.

The loop runs in the calling thread exactly as ``ehs-rt run`` runs it (same
:class:`~ehs_rt.runtime.loop.ControlLoop`, same codecs, validator and supervisor); the
emulator (:class:`firmware_sim.emulator.Emulator`) serves its own bus object on the same
virtual channel in its own thread. Used by ``ehs-rt demo``, by the loop and daemon tests
and by ``ehs-rt bench jitter``.

The tracking error is reported twice: ``rms`` / ``max_abs`` / ``rms_after_3s`` from the
emulator's true position at each SYNC (as ``ehs-rt sim`` reports it: e1 = x1 - x1d), and
``measured`` from the LVDT frames the controller received (noise and quantisation
included).

Example::

    res = run_loopback(10.0)                         # paper case 1, emulator in real time
    res = run_loopback(2.0, LoopbackOptions(mode="lockstep", synchronous=True))
    print(res.summary["rms_after_3s"], res.stats.summary_line())
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, cast

import numpy as np

from ehs_rt.config import ConfigError, check_known_tables, load_toml
from ehs_rt.runtime.daemon import ControlSetup, build_loop, control_setup, expected_frames, summary
from ehs_rt.runtime.loop import CODEC_NEEDS, COLUMNS, ControlLoop, LoopResult
from ehs_rt.runtime.settings import settings_from_dict
from ehs_rt.runtime.stats import LoopStats

_channels = itertools.count()
#: GIL switch interval while loop and emulator share the interpreter (Python's default is
#: 5 ms: a thread that wants the GIL would wait up to that long for the other to yield)
SWITCH_INTERVAL_S = 2e-4


@dataclass
class LoopbackResult:
    """One loopback run: the loop's result and statistics, the recording, the emulator."""

    result: LoopResult
    stats: LoopStats
    summary: dict[str, Any]
    data: dict[str, np.ndarray]          #: recorded columns (ehs_rt.runtime.loop.COLUMNS)
    trace: np.ndarray                    #: emulator trace rows (firmware_sim TRACE_COLUMNS)
    loop: ControlLoop
    emulator: Any
    setup: ControlSetup
    extra: dict[str, Any] = field(default_factory=dict)


def _aligned_x1(data: Mapping[str, np.ndarray], trace: np.ndarray) -> np.ndarray | None:
    """The emulator's true x1 for each recorded cycle (one SYNC per cycle), or None."""
    n = len(data["k"])
    if n == 0 or trace.shape[0] == 0:
        return None
    # one trace row per SYNC the emulator handled, in order; the loop sends one per cycle
    # (the emulator may stop before it handled the last SYNCs: those rows get NaN)
    x1 = np.full(n, np.nan)
    m = min(n, trace.shape[0])
    x1[:m] = trace[:m, 1]
    return x1


def _add_true_state(path: Path, data: Mapping[str, np.ndarray]) -> None:
    """Rewrite the finished recording ``path`` with the emulator's true state (x1, x2,
    x3_true) as columns of their own, through a temporary file that is renamed (on a
    failure the recording stays as the loop wrote it)."""
    from ehs_rt.runtime.recfiles import format_of, load_recording, write_csv

    columns = load_recording(path)
    columns.update({k: data[k] for k in ("x1", "x2", "x3_true")})
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    try:
        if format_of(path) == ".npz":
            np.savez(tmp, **columns)  # type: ignore[arg-type]
        else:
            write_csv(tmp, list(columns), columns)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()


def _true_error(data: Mapping[str, np.ndarray], x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t since ACTIVE [s], x1 - x1d [m]) over the ACTIVE cycles with a true x1 [m]."""
    active = (data["state"] == 2) & np.isfinite(x1)
    if not active.any():
        return np.zeros(0), np.zeros(0)
    t = data["t"][active] - data["t"][active][0]
    return t, x1[active] - data["x1d"][active]


def _metrics(t: np.ndarray, e: np.ndarray, after: float = 3.0) -> dict[str, Any]:
    if e.size == 0:
        return {"rms": None, "max_abs": None, "rms_after_3s": None}
    late = e[t >= after]
    return {"rms": float(np.sqrt(np.mean(e * e))), "max_abs": float(np.max(np.abs(e))),
            "rms_after_3s": float(np.sqrt(np.mean(late * late))) if late.size else None}


class SynchronousEmulatorBus:
    """The loop's bus, with the emulator driven in the loop's own thread: every frame the
    loop sends is handed to the emulator at once, so its answers are queued before the
    loop starts receiving. No thread scheduling between the two nodes: deterministic in
    lockstep, and in real time the emulator sees each frame at its true send time, without
    the GIL hand-offs that a second thread costs (on a loaded machine long enough to miss
    the sample window: docs/daemon.md, ``--emulator-thread``).

    The loop and the emulator are the only nodes on their private virtual channel, so the
    loop's frames go straight to :meth:`Emulator.handle` (which reads a frame while it
    handles it and keeps no reference): not through the virtual bus, whose deep copy of a
    plain ``can.Message`` and the emulator-side receive would add to every cycle only
    because both nodes share a process (docs/firmware_sim.md has the copy's cost). The emulator's frames still reach the
    loop over the virtual bus (the emulator's own bus object, on the same channel)."""

    def __init__(self, bus: Any, emulator: Any, now_s: Callable[[], float] | None = None) -> None:
        self.bus = bus
        self.emulator = emulator
        self.now_s = now_s or time.monotonic  #: the loop's clock [s]
        self.sync_id = emulator.sync_id

    def send(self, msg: Any, timeout: float | None = None) -> None:
        # the instant the loop hands the frame over; a SYNC carries the loop's own reading
        # of it in its timestamp (the sensors' sample instant, the one the loop corrects
        # the position for): a clock read here, microseconds later and varying, would add
        # sample-time jitter, 0.1-0.4 um of position noise at 0.1-0.4 m/s
        stamp = msg.timestamp
        self.emulator.handle(msg, stamp if stamp and msg.arbitration_id == self.sync_id
                             else self.now_s())

    def recv(self, timeout: float | None = None) -> Any:
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def warm_up_emulator(emulator_cls: Any, codecs: Any, period: float) -> None:
    """Drive a throwaway emulator through start-up and closed-loop commands on a private
    channel, synchronously, so the run's emulator thread pays no first-call costs (numba
    loading of the plant and valve kernels) in its first ACTIVE cycles."""
    import can

    ch = f"ehs-warmup-{os.getpid()}-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=ch)
    try:
        emu = emulator_cls(bus, mode="lockstep", period=period, codecs=codecs)
        sync, cmd = codecs["SYNC"], codecs["Valve_Command"]
        i_word, i_spool = cmd.index("ControlWord"), cmd.index("SpoolSetpoint")
        words = (1, 9, 1, 3, 7, 7, 7, 7, 1)
        for k, word in enumerate(words):
            sync.pack(k)
            emu.handle(sync.msg, k * period)
            cmd.values[i_word] = word
            cmd.values[i_spool] = 5.0 if word == 7 else 0.0
            cmd.pack(k)
            emu.handle(cmd.msg, k * period + 0.3 * period)
    finally:
        bus.shutdown()


@dataclass(frozen=True)
class LoopbackOptions:
    """How :func:`run_loopback` builds and runs the rig (every knob has its default).

    ``controller`` is a controller's name, or a function ``(setup, settings)`` that builds
    an object of the loop's ``Controller`` protocol (the identification experiment's);
    ``controller.name`` then names it in the summary.

    ``synchronous`` drives the emulator in the loop's thread
    (:class:`SynchronousEmulatorBus`): every frame the loop sends is handled at once, at
    its wall-clock send time. In lockstep that is deterministic under any load; in real
    time the plant still advances with the wall clock (a late command or a stalled cycle
    costs what it would on the rig) and the emulator's timers (watchdog, Valve_Status,
    heartbeats) are served, at their due times, on the next frame. Otherwise the emulator
    serves its bus in its own thread, as a separate node would, and the two share the
    interpreter's GIL.
    """

    #: control rate [Hz] (overrides ``[loop] rate_hz``; None keeps the file's)
    rate_hz: float | None = 1000.0
    #: :class:`ehs_rt.timing.rt.RtOptions` applied to the loop thread (None: none)
    rt: Any = None
    #: a parsed TOML document: all tables of the daemon, the control core and the emulator
    config: Mapping[str, Any] | None = None
    #: a TOML file to read instead of ``config`` (its directory resolves relative paths)
    config_path: str | Path | None = None
    #: a controller's name, or a builder ``(setup, settings) -> controller`` (see above)
    controller: str | Callable[[ControlSetup, Any], Any] = "cfvftc-adc"
    #: base gains: ``"default"`` or ``"paper"``
    gains: str = "default"
    #: the paper case (trajectory and noise) when the file has no ``[trajectory]``
    case: int = 1
    #: the trajectory to follow instead of the configuration's (None: the configuration's)
    reference: Any = None
    #: emulator time mode, ``"realtime"`` or ``"lockstep"``
    mode: str = "realtime"
    #: emulator fault specs (strings as ``ehs-plant --fault``, or parsed)
    faults: Sequence[Any] = ()
    #: wall-clock stretch of the cycle (overrides ``[loop] time_scale``; None keeps it)
    time_scale: float | None = None
    #: further ``[loop]`` values that replace the file's
    loop_overrides: Mapping[str, Any] | None = None
    #: also write the recording to this file (.npz or .csv; None: memory only)
    record_path: str | Path | None = None
    #: DBC file (None: the shipped one)
    dbc: str | Path | None = None
    #: lockstep command latency [s] (overrides ``[emulator] latency_s``)
    latency_s: float | None = None
    #: seed of the emulator's random faults and white noise (overrides ``[emulator] seed``)
    seed: int | None = None
    #: drive the emulator in the loop's thread (see above)
    synchronous: bool = False
    #: SIGINT/SIGTERM end the run after the current cycle (the result is complete),
    #: SIGUSR1 resets a latched fault (``ehs-rt demo``; main thread only)
    stop_on_signals: bool = False
    #: test hook called in the loop thread after every cycle with ``(loop, emulator)``
    #: (e.g. to kill the emulator or send an EStop at some cycle)
    on_cycle: Callable[[ControlLoop, Any], None] | None = None
    #: called with the reporter's lines (statistics once a second, state changes, faults,
    #: recoveries, warnings) and with the recorder's notes (earlier files kept, a write
    #: that failed)
    progress: Callable[[str], None] | None = None
    #: the loop's clock, an object with ``monotonic_ns()`` and
    #: ``sleep_until_ns(deadline_ns, spin_ns)`` (e.g.
    #: :class:`ehs_rt.timing.clock.VirtualClock`); the synchronous emulator reads it too.
    #: None: the real clock
    clock: Any = None
    #: bus profile, ``"dbc"`` or ``"canopen"`` (None: the file's ``[bus] profile``); with
    #: canopen the emulator serves its rig as CANopen devices (firmware_sim.canopen_rig) and
    #: the controller starts them up with the canopen library before the loop
    profile: str | None = None


def _close_rig(emu: Any, *buses: Any) -> None:
    getattr(emu, "power_off", emu.stop)()
    for b in buses:
        b.shutdown()


def run_loopback(duration_s: float, options: LoopbackOptions | None = None) -> LoopbackResult:
    """Run controller + emulator for ``duration_s`` seconds of control time.

    :param options: how to build and run the rig (None: every default).
    :raises ConfigError: bad configuration, fault spec or DBC.
    """
    opts = options or LoopbackOptions()
    import can

    from ehs_rt.can import FrameValidator, load_codecs
    from ehs_rt.runtime.daemon import Reporter, install_signals
    from ehs_rt.runtime.recorder import Recorder
    from ehs_rt.timing.rt import apply_rt, rt_section
    from firmware_sim.config import load_emulator_config, load_plant_config
    from firmware_sim.emulator import CODEC_NEEDS as EMULATOR_NEEDS
    from firmware_sim.emulator import Emulator
    from firmware_sim.faults import parse_fault

    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ConfigError(f"duration {duration_s!r} s is invalid; valid: > 0 s")
    if opts.mode not in ("realtime", "lockstep"):
        raise ConfigError(f"emulator mode {opts.mode!r} is invalid; valid: 'realtime', 'lockstep'")
    raw = dict(opts.config) if opts.config is not None else load_toml(opts.config_path)
    check_known_tables(raw, str(opts.config_path or "config"))  # its shape, before any read
    overrides = dict(opts.loop_overrides or {})
    if opts.rate_hz is not None:
        overrides["rate_hz"] = float(opts.rate_hz)
    if opts.time_scale is not None:
        overrides["time_scale"] = float(opts.time_scale)
    if opts.mode == "lockstep" and "reference_time" not in (raw.get("loop") or {}):
        overrides.setdefault("reference_time", "cycle")  # plant time = SYNCs sent
    if (opts.synchronous and opts.mode == "lockstep"
            and "overrun_budget" not in (raw.get("safety") or {})):
        # the plant moves one period per SYNC, not with the wall clock: a late cycle
        # endangers nothing, so the consecutive-overrun budget is off unless configured
        raw["safety"] = {**(raw.get("safety") or {}), "overrun_budget": 1_000_000_000}
    settings = settings_from_dict(raw, str(opts.config_path or "config"), overrides)
    base = Path(opts.config_path).parent if opts.config_path else None
    by_name = isinstance(opts.controller, str)
    name = opts.controller if isinstance(opts.controller, str) else "custom"
    setup = control_setup(settings, name, case=opts.case,
                          gains=opts.gains, base_dir=base,
                          setpoints=False)  # no supervisor here: a setpoint file runs a case
    if opts.reference is not None:
        setup = dataclasses.replace(setup, reference=opts.reference,
                                    reference_name=getattr(opts.reference, "kind", "custom"))
    ctrl = None if isinstance(opts.controller, str) else opts.controller(setup, settings)
    lp = settings.loop

    n_cycles = int(round(duration_s * lp.rate_hz))
    emu_overrides: dict[str, Any] = {"trace_capacity": min(n_cycles + 16, 1 << 24)}
    if opts.latency_s is not None:
        emu_overrides["latency_s"] = opts.latency_s
    if opts.seed is not None:
        emu_overrides["seed"] = opts.seed
    emu_cfg = load_emulator_config(raw, **emu_overrides)
    # the emulator's spool is the axis's true valve (the ideal one for --gains paper)
    emu_cfg = emu_cfg.replace(valve=dataclasses.replace(emu_cfg.valve,
                                                        **cast(dict[str, Any],
                                                               setup.axis.valve.as_dict())))
    plant, disturbance = load_plant_config(raw)
    parsed = [parse_fault(f) if isinstance(f, str) else f for f in opts.faults]
    codecs = load_codecs(opts.dbc, CODEC_NEEDS, "the controller")
    emu_codecs = load_codecs(opts.dbc, EMULATOR_NEEDS, "the plant emulator")

    channel = f"ehs-loopback-{os.getpid()}-{next(_channels)}"
    # no receive filters: python-can filters a virtual bus in software, and a filtered
    # frame at the head of the queue makes a non-blocking recv(0) return None (the loop's
    # polls would stop early); the loop ignores (and counts) ids it does not consume
    bus = can.Bus(interface="virtual", channel=channel)
    emu_bus = can.Bus(interface="virtual", channel=channel)
    from ehs_rt.runtime.profile import open_profile, profile_name

    profile = profile_name(settings, opts.profile)

    def make_emulator(on_bus: Any) -> Any:
        return Emulator(on_bus, config=emu_cfg, plant_params=plant, disturbance=disturbance,
                        mode=opts.mode, period=lp.period_s, faults=parsed, codecs=emu_codecs)

    if profile == "canopen":
        from firmware_sim.canopen_rig import CanopenRig

        emu = CanopenRig(emu_bus, make_emulator)  # the rig as CANopen devices
        emu.boot()
        emu.start()  # serves the start-up's SDO and NMT in its own thread
    else:
        emu = make_emulator(emu_bus)
    warm_up_emulator(Emulator, load_codecs(opts.dbc), lp.period_s)
    try:
        bus_profile = open_profile(profile, settings, codecs, lambda: can.Bus(
            interface="virtual", channel=channel), base)
    except BaseException:
        _close_rig(emu, bus, emu_bus)
        raise
    if profile == "canopen" and opts.synchronous:
        emu.stop()  # from here driven frame by frame in the loop's thread
    codecs = bus_profile.codecs
    say = opts.progress or (lambda line: None)
    recorder = Recorder(opts.record_path, COLUMNS, capacity=min(max(n_cycles + 16, 1024), 1 << 20),
                        on_error=lambda m: say(f"warning: {m}; the loop goes on without "
                                               "recording"))
    for old, new in recorder.kept:
        say(f"kept the earlier {str(old)!r} as {str(new)!r}")
    validator = FrameValidator(codecs, expected=expected_frames(settings))
    now_s = None
    if opts.clock is not None:
        now_s = lambda: opts.clock.monotonic_ns() * 1e-9  # noqa: E731
    loop_bus = SynchronousEmulatorBus(bus, emu, now_s) if opts.synchronous else bus
    from ehs_rt.runtime.profile import chain

    on_cycle = opts.on_cycle
    hook = chain(bus_profile.on_cycle,
                 None if on_cycle is None else (lambda lp: on_cycle(lp, emu)))
    loop = build_loop(loop_bus, codecs, validator, settings, setup, sink=recorder,
                      controller=ctrl, clock=opts.clock, profile=bus_profile.peers)
    loop.on_cycle = hook
    restore = install_signals(loop) if opts.stop_on_signals else None
    reporter = None
    if opts.progress is not None:
        reporter = Reporter(loop, out=opts.progress)
    result = None
    try:
        # RT settings first: the emulator thread started after them inherits the policy
        applied = apply_rt(opts.rt) if opts.rt is not None else []
        if not opts.synchronous:
            emu.start()
        if reporter is not None:
            reporter.start()
        with rt_section(switch_interval_s=SWITCH_INTERVAL_S):
            result = loop.run(duration_s=duration_s)
        loop.shutdown_command()
    finally:
        if restore is not None:
            restore()
        if reporter is not None:
            reporter.stop()
        recorder.close()
        bus_profile.close()
        _close_rig(emu, bus, emu_bus)
    data = recorder.data()  # from memory, the file, or what the part file kept
    trace = emu.trace_array()
    # the trace has one row per sensor sample: per SYNC, except with cyclic sensors
    # (an incomplete recording, a full disk: its rows are not the run; the loop's own
    # figures from the LVDT frames cover every cycle)
    x1 = (_aligned_x1(data, trace) if emu_cfg.sensors.trigger == "sync" and recorder.complete
          else None)
    if x1 is not None:  # the plant's true state at each cycle's sample instant
        n = len(data["k"])
        m = min(n, trace.shape[0])
        data["x1"] = x1
        for column, col in (("x2", 2), ("x3_true", 3)):  # (not `name`: the controller's)
            data[column] = np.full(n, np.nan)
            data[column][:m] = trace[:m, col]
        if opts.record_path is not None and recorder.saved_path == Path(opts.record_path):
            _add_true_state(Path(opts.record_path), data)
    d = summary(result, loop, {"recording": recorder.summary()})
    d["measured"] = {k: d[k] for k in ("rms", "max_abs", "rms_after_3s")}
    if x1 is not None:  # the emulator's true position (else the LVDT's figures stay)
        d.update(_metrics(*_true_error(data, x1)))
    d["e1_source"] = "true x1 (emulator)" if x1 is not None else "measured y (LVDT)"
    d.update({
        "controller": name if by_name else getattr(ctrl, "name", name),
        "case": opts.case if setup.reference_name.startswith("paper") else setup.reference_name,
        "reference": setup.reference_name, "duration_s": duration_s, "rate_hz": lp.rate_hz,
        "time_scale": lp.time_scale, "emulator_mode": opts.mode,
        "emulator_latency_us": emu_cfg.latency_s * 1e6 if opts.mode == "lockstep" else None,
        "emulator_thread": not opts.synchronous,
        "faults_injected": [str(f) for f in opts.faults],
        "frames_tx": int(emu.stats.frames_in), "frames_rx": int(emu.stats.frames_out),
        "emulator_rejects": int(emu.stats.rejected_total),
        "rt": list(applied),
        "profile": profile,
    })
    d.update(bus_profile.summary())
    return LoopbackResult(result, loop.stats, d, data, trace, loop, emu, setup)
