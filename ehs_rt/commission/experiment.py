"""The identification experiment through the real control loop: against a CAN bus, or
against the in-process emulator in lockstep on python-can's virtual bus.

Either way the loop, its frame validation and its safety supervisor are those of
``ehs-rt run``; the controller is :class:`~ehs_rt.commission.excitation.ExcitationController`
on a hold reference. The run ends when the excitation has run out, or at the first fault:
the supervisor has then sent its safe command (HOLD or DISABLED, ``[safety] safe_state``)
from the cycle it detected the fault in, and the loop stops with DISABLED on the bus. The
recording (the loop's columns) is all the fit sees.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ehs_rt.commission.excitation import ExcitationController, Hold, IdentifySettings
from ehs_rt.config import from_table
from ehs_rt.runtime.settings import DaemonSettings, LimitsSettings
from ehs_rt.runtime.options import BusRunOptions
from ehs_rt.runtime.supervisor import Fault, State

#: control time [s] the loop gets on top of ``duration_s`` to reach ACTIVE (sensors fresh,
#: valve healthy, arming: about 25 periods at 1 kHz)
START_MARGIN_S = 0.25
#: the supervisor's Valve_Status timeout [s] in the lockstep experiment (see there)
LOCKSTEP_STATUS_S = 3600.0


@dataclass
class Experiment:
    """A finished excitation run: the recorded columns and how it ended."""

    data: dict[str, np.ndarray]
    settings: IdentifySettings
    fault: str | None = None            #: the supervisor's fault, None for a clean run
    message: str = ""                   #: one line on a fault: what tripped and what to do
    summary: dict[str, Any] = field(default_factory=dict)
    paused_cycles: int = 0              #: periods the stroke guard held the excitation off


def identify_settings(raw: Mapping[str, Any]) -> IdentifySettings:
    """``[identify]`` of a parsed TOML document (defaults without the table)."""
    return from_table(IdentifySettings, raw.get("identify"), "identify")


def _done(loop: Any) -> bool:
    """The experiment is over: the excitation ran out, or the supervisor latched a fault."""
    return loop.sv.state == State.FAULT or loop.ctrl.finished


def fault_message(loop: Any, limits: LimitsSettings, safe_state: str) -> str:
    """One line on the fault that stopped the experiment: which, when, the last samples
    and the limits, the safe command that went out, what to change."""
    sv = loop.sv
    name = Fault(sv.last_fault).name
    t_active = (loop.cycles - loop.phase.n_active) * loop.T  # the cycles run in ACTIVE
    return (f"the experiment tripped {name} at cycle {sv.fault_cycle} ({t_active:.3f} s after "
            f"ACTIVE; y = {loop.sensors.y:.4f} m, P_A = {loop.sensors.p_a / 1e6:.3f} MPa, P_B = "
            f"{loop.sensors.p_b / 1e6:.3f} MPa; [limits] stroke {limits.stroke_min:g} .. "
            f"{limits.stroke_max:g} m, pressure_max {limits.pressure_max / 1e6:g} MPa): the "
            f"supervisor commanded {safe_state.upper()} and the experiment stopped; lower "
            f"[identify] chirp_amplitude_v / prbs_amplitude_v or band_m, or widen [limits]")


def _finish(loop: Any, data: dict[str, np.ndarray], settings: IdentifySettings,
            daemon: DaemonSettings, summary: dict[str, Any]) -> Experiment:
    ctrl = loop.ctrl
    fault = None
    message = ""
    if loop.sv.fault_count:
        fault = Fault(loop.sv.last_fault).name
        message = fault_message(loop, daemon.limits, daemon.safety.safe_state)
    return Experiment(data, settings, fault, message, summary, ctrl.paused)


def emulated_experiment(raw: Mapping[str, Any], settings: IdentifySettings, *,
                        config_path: str | Path | None = None,
                        record_path: str | Path | None = None,
                        progress: Callable[[str], None] | None = None) -> Experiment:
    """The experiment against the in-process emulator (lockstep, virtual bus), whose true
    plant, valve, disturbance and command latency are the file's ``[plant]``, ``[valve]``,
    ``[disturbance]`` and ``[emulator] latency_s``.

    :raises ConfigError: bad configuration (any table the loop or the emulator reads).
    """
    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback

    def make(setup: Any, daemon: DaemonSettings) -> ExcitationController:
        return ExcitationController(settings, daemon.loop.period_s, setup.axis.model)

    def on_cycle(loop: Any, emulator: Any) -> None:
        if _done(loop):
            loop.stop()

    raw = dict(raw)
    if "valve_status_timeout_s" not in (raw.get("safety") or {}):
        # lockstep: the emulator's Valve_Status comes every 10 SYNCs whatever the wall
        # clock, while the supervisor counts deadlines; a loop that skips deadlines on a
        # busy machine would see a silent valve that is not (the emulator's own command
        # watchdog counts SYNCs and stays armed)
        raw["safety"] = {**(raw.get("safety") or {}), "valve_status_timeout_s": LOCKSTEP_STATUS_S}
    raw["safety"] = {"following_error_max": experiment_following_error(settings),
                     **(raw.get("safety") or {})}
    options = LoopbackOptions(rate_hz=None, config=raw, config_path=config_path,
                              controller=make, reference=Hold(), mode="lockstep",
                              synchronous=True, record_path=record_path, on_cycle=on_cycle,
                              progress=progress)
    res = run_loopback(settings.duration_s + START_MARGIN_S, options)
    return _finish(res.loop, res.data, settings, res.loop.settings, res.summary)


class _StopWhenDone(threading.Thread):
    """Polls the loop (not in its thread) and stops it once the experiment is over."""

    def __init__(self, loop: Any, poll_s: float = 0.005) -> None:
        super().__init__(name="ehs-identify-stop", daemon=True)
        self.loop = loop
        self.poll_s = poll_s
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.poll_s):
            if _done(self.loop):
                self.loop.stop()
                return

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=1.0)


def experiment_following_error(settings: IdentifySettings) -> float:
    """The experiment's ``[safety] following_error_max`` unless the file sets it [m]: the
    excitation moves the axis up to ``band_m`` (and its overshoot) from the hold position
    on purpose, so twice that (docs/safety.md)."""
    return 2.0 * settings.band_m


def bus_experiment(opts: BusRunOptions, settings: IdentifySettings,
                   record_path: str | Path | None = None) -> Experiment:
    """The experiment on a CAN bus (the bus, RT settings, axis file, rate and DBC of
    ``opts``), in real time; the recording also goes to ``record_path`` when given.

    :raises ConfigError: bad configuration, interface or DBC.
    """
    from ehs_rt.can import FrameValidator, check_bus_load, load_codecs
    from ehs_rt.runtime.daemon import (RECEIVE_MESSAGES, Reporter, build_loop, control_setup,
                                       expected_frames, install_signals, summary)
    from ehs_rt.runtime.loop import COLUMNS
    from ehs_rt.runtime.recorder import Recorder
    from ehs_rt.runtime.settings import load_settings
    from ehs_rt.timing.rt import apply_rt, rt_section

    overrides = {} if opts.rate is None else {"rate_hz": opts.rate}
    daemon = load_settings(opts.config, overrides)
    if "following_error_max" not in (daemon.raw.get("safety") or {}):
        daemon = dataclasses.replace(daemon, safety=dataclasses.replace(
            daemon.safety, following_error_max=experiment_following_error(settings)))
    base = Path(opts.config).parent if opts.config else None
    setup = dataclasses.replace(control_setup(daemon, "custom", base_dir=base),
                                reference=Hold(), reference_name="hold")
    ctrl = ExcitationController(settings, daemon.loop.period_s, setup.axis.model)
    codecs = load_codecs(opts.dbc)
    check_bus_load(codecs, daemon.loop.rate_hz, opts.bus.effective_bitrate)
    iface = opts.bus.resolved()
    receive_ids = (codecs.ids(RECEIVE_MESSAGES) if iface.get("interface") == "socketcan"
                   else None)
    n = int(round((settings.duration_s + START_MARGIN_S) * daemon.loop.rate_hz))
    recorder = Recorder(record_path, COLUMNS, capacity=n + 1024)
    bus = opts.bus.open(receive_ids=receive_ids)
    try:
        validator = FrameValidator(codecs, expected=expected_frames(daemon))
        loop = build_loop(bus, codecs, validator, daemon, setup, sink=recorder, controller=ctrl)
        restore = install_signals(loop)
        reporter, stopper = Reporter(loop), _StopWhenDone(loop)
        try:
            apply_rt(opts.rt)
            reporter.start()
            stopper.start()
            with rt_section():
                result = loop.run(duration_s=settings.duration_s + START_MARGIN_S)
        finally:
            loop.shutdown_command()
            stopper.stop()
            reporter.stop()
            restore()
    finally:
        bus.shutdown()
        recorder.close()
    data = recorder.data()
    return _finish(loop, data, settings, daemon, summary(result, loop))
