"""The daemon's configuration tables ``[loop]``, ``[safety]``, ``[limits]``, ``[setpoint]``
and the validation of a whole ``--config`` TOML file at start-up.

Each table is a frozen dataclass validated once at construction (:mod:`ehs_rt.config`);
the loop reads plain attributes and never validates. The axis tables (``[plant]``,
``[valve]``, ``[model]``, ``[disturbance]``, ``[trajectory]``, ``[controller]``) are loaded
by :mod:`ehs_rt.axis.config`; the other programs' tables (``[emulator]``, ``[sensors]``,
``[identify]``, ...) are accepted and ignored here: every package registers the tables it
reads (:func:`ehs_rt.config.known_tables`), and a table none registers is refused.

Example ``axis.toml``::

    [loop]
    rate_hz = 1000
    sample_window = 0.4      # of the period
    time_scale = 1.0         # wall-clock stretch (5.0 = five times slower)

    [safety]
    max_missing = 3          # predicted cycles before SENSOR_TIMEOUT
    safe_state = "hold"      # or "disabled"

    [limits]
    stroke_min = -1.2
    stroke_max = 1.2
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from ehs_rt.config import (ConfigError, check_known_tables, from_table, load_toml, param,
                           validate)


@dataclass(frozen=True)
class LoopSettings:
    """``[loop]``: rate, sample window, mode and pacing of the fixed-rate loop (docs/design.md)."""

    rate_hz: float = param(1000.0, "Hz", ge=1, le=10000, doc="control rate 1/T")
    sample_window: float = param(0.4, "periods", gt=0, lt=1,
                                 doc="sensor frames are collected until t_k + window*T")
    mode: str = param("sync", choices=("sync", "cyclic"),
                      doc="sync: sensors answer SYNC(k); cyclic: sensors on their own timers")
    stale_periods: float = param(3.0, "periods", gt=0,
                                 doc="cyclic mode: a sample older than this is stale")
    time_scale: float = param(1.0, "", ge=1, le=1000,
                              doc="wall-clock cycle = time_scale * T; the control law keeps T")
    reference_time: str = param("deadline", choices=("deadline", "cycle"),
                                doc="trajectory time and --duration: deadlines x T (real "
                                    "plant), or cycles run x T (lockstep emulator: one T of "
                                    "plant time per SYNC); default cycle when time_scale > 1. "
                                    "deadline: the trajectory is taken at SYNC's send instant")
    status_every: int = param(10, "cycles", ge=1, le=1000,
                              doc="Controller_Status / Controller_Estimates every N cycles")
    stats_interval_s: float = param(1.0, "s", ge=0, doc="one stats line this often (0 = off)")
    warn_interval_s: float = param(1.0, "s", ge=0, doc="overrun warnings at most this often")
    record_capacity: int = param(65536, "cycles", ge=16, le=1 << 24,
                                 doc="recorder ring size (flushed by a non-RT thread; "
                                     "8 bytes per recorded column and cycle)")
    spin_us: float = param(100.0, "us", ge=0,
                           doc="wake this long before each deadline and busy-wait the rest "
                               "(0 = pure sleep); more spin trades CPU for wake-up precision "
                               "on hosts whose timer wake-ups are late (VMs)")
    stall_ms: float = param(5.0, "ms", gt=0,
                            doc="a gap between two valve commands longer than this is a "
                                "stall of this process: listed in the summary and the JSON, "
                                "named by the faults that follow it")

    def __post_init__(self) -> None:
        validate(self, "loop")
        if self.spin_us * 1e3 >= self.wall_period_ns:
            raise ConfigError(
                f"[loop] spin_us = {self.spin_us:g} must be below the wall-clock period "
                f"({self.wall_period_ns / 1e3:g} us): a loop that never sleeps is throttled "
                "under SCHED_FIFO")

    @property
    def period_s(self) -> float:
        """Control period T [s] (the control law's dt)."""
        return 1.0 / self.rate_hz

    @property
    def wall_period_ns(self) -> int:
        """Wall-clock cycle [ns]: T stretched by ``time_scale``."""
        return int(round(1e9 * self.time_scale / self.rate_hz))

    @property
    def spin_ns(self) -> int:
        """Busy-wait before each deadline [ns]."""
        return int(round(self.spin_us * 1e3))

    @property
    def window_ns(self) -> int:
        """Wall-clock sample window [ns] after the deadline."""
        return int(round(self.sample_window * self.wall_period_ns))


@dataclass(frozen=True)
class SafetySettings:
    """``[safety]``: fault budgets, the safe command, start-up and reset behaviour (docs/design.md)."""

    max_missing: int = param(3, "cycles", ge=0, le=1000,
                             doc="consecutive cycles predicted without a sample, then SENSOR_TIMEOUT")
    ready_cycles: int = param(20, "cycles", ge=1,
                              doc="consecutive fresh cycles of both sensors before READY")
    e2e_budget: int = param(20, "frames", ge=1,
                            doc="rejected frames in the leaky bucket before E2E_BUDGET")
    e2e_leak_cycles: int = param(100, "cycles", ge=1,
                                 doc="the reject bucket loses one frame every N cycles")
    overrun_budget: int = param(10, "cycles", ge=1,
                                doc="consecutive overruns before OVERRUN_BUDGET")
    safe_state: str = param("hold", choices=("hold", "disabled"),
                            doc="valve command on FAULT: HOLD with hold_setpoint, or DISABLED")
    hold_setpoint: float = param(0.0, "%", ge=-100, le=100, doc="spool setpoint used in HOLD")
    auto_start: bool = param(True, doc="READY -> ACTIVE by itself once sensors are fresh")
    arm_cycles: int = param(2, "cycles", ge=0, le=100,
                            doc="HOLD commands sent between READY and ACTIVE (CiA 408 D->H->M)")
    valve_status_timeout_s: float = param(0.1, "s", gt=0,
                                          doc="no Valve_Status for this long (control time, "
                                              "cycles x T) in ACTIVE: VALVE_FAULT")
    require_valve_status: bool = param(True, doc="READY needs a healthy Valve_Status")
    auto_reset: bool = param(False, doc="reset a latched fault by itself once its cause has "
                                        "cleared (never after ESTOP, a stroke or pressure "
                                        "limit or NON_FINITE); on in ehs-rt demo")
    auto_reset_per_minute: int = param(3, "resets", ge=1, le=100,
                                       doc="auto_reset: at most this many in any 60 s of "
                                           "control time; the next fault stays latched")
    start_disabled_after_crash: bool = param(
        True, doc="the last run ended uncleanly (its recording's .part left behind, or the "
                  "--run-marker file): keep the valve DISABLED until a reset (EStop RESET, "
                  "SIGUSR1), whatever auto_start says")

    bus_reset_clears_limits: bool = param(
        False, doc="an EStop RESET frame from the bus may also clear STROKE_LIMIT and "
                   "PRESSURE_LIMIT (docs/safety.md, \"Who may clear what\"); SIGUSR1 always may")
    # ---- plausibility monitors (ehs_rt.runtime.plausibility, docs/safety.md) ----------
    plausibility: bool = param(True, doc="the plausibility monitors of the sensors' values "
                                         "(each also has its own off switch: 0)")
    moving_velocity: float = param(2e-3, "m/s", ge=0,
                                   doc="the axis must move: |x1d'| or |x2^| at least this "
                                       "(frozen position and frozen pressure)")
    plausibility_settle_cycles: int = param(5, "cycles", ge=0, le=1000,
                                            doc="innovation not judged this long after ACTIVE "
                                                "(the observer was just seeded)")
    frozen_position_cycles: int = param(4, "cycles", ge=0, le=1000,
                                        doc="POSITION_FROZEN after this many exact repeats of "
                                            "the LVDT value while moving; 0 = off")
    innovation_max: float = param(2e-4, "m", ge=0,
                                  doc="POSITION_INNOVATION: |y - x1^| (the observer's "
                                      "prediction) above this; 0 = off")
    acceleration_max: float = param(50.0, "m/s^2", ge=0,
                                    doc="POSITION_INNOVATION's bound grows by a dt (dt + dt') "
                                        "/ 2 over the gaps dt, dt' between samples (a stall)")
    sample_jitter: float = param(1e-3, "s", ge=0,
                                 doc="POSITION_INNOVATION's bound grows by |v| times this: "
                                     "a sample taken that far off the instant the loop "
                                     "assumes (SYNC's send)")
    drift_window_cycles: int = param(20, "cycles", ge=1, le=10000,
                                     doc="the innovation's mean over this many cycles ...")
    drift_max: float = param(0.0, "m", ge=0,
                             doc="... above this: POSITION_INNOVATION (a drift); 0 = off")
    following_error_max: float = param(20e-3, "m", ge=0,
                                       doc="FOLLOWING_ERROR: |y - x1d| above this; 0 = off")
    frozen_pressure_cycles: int = param(40, "cycles", ge=0, le=1000,
                                        doc="PRESSURE_FROZEN after this many exact repeats of "
                                            "both P_A and P_B while moving; 0 = off")
    supply_min: float = param(3.5e6, "Pa", ge=0,
                              doc="PRESSURE_IMPLAUSIBLE: P_S below this (half the 7 MPa "
                                  "supply); 0 = off")
    chamber_margin: float = param(1.5e6, "Pa", ge=0,
                                  doc="PRESSURE_IMPLAUSIBLE: P_A or P_B above P_S + this; "
                                      "0 = off")

    def __post_init__(self) -> None:
        validate(self, "safety")


@dataclass(frozen=True)
class LimitsSettings:
    """``[limits]``: stroke and pressure limits that trip STROKE_LIMIT / PRESSURE_LIMIT."""

    stroke_min: float = param(-1.2, "m", ge=-2, le=2, doc="lowest allowed rod position")
    stroke_max: float = param(1.2, "m", ge=-2, le=2, doc="highest allowed rod position")
    pressure_max: float = param(10e6, "Pa", gt=0, doc="highest allowed chamber pressure P_A, P_B")

    def __post_init__(self) -> None:
        validate(self, "limits")
        if not self.stroke_min < self.stroke_max:
            raise ConfigError(
                f"[limits] stroke_min = {self.stroke_min!r} must be below "
                f"stroke_max = {self.stroke_max!r}"
            )


@dataclass(frozen=True)
class SetpointSettings:
    """``[setpoint]``: Setpoint frames from a supervisor (``[trajectory] kind = "setpoint"``)."""

    position_min: float = param(-1.0, "m", ge=-2, le=2, doc="setpoints are clamped to this")
    position_max: float = param(1.0, "m", ge=-2, le=2, doc="setpoints are clamped to this")
    max_velocity: float = param(0.5, "m/s", gt=0, le=3.2767, doc="reference rate limit")
    timeout_s: float = param(0.05, "s", gt=0, doc="no valid Setpoint for this long: SETPOINT_TIMEOUT")

    def __post_init__(self) -> None:
        validate(self, "setpoint")
        if not self.position_min < self.position_max:
            raise ConfigError(
                f"[setpoint] position_min = {self.position_min!r} must be below "
                f"position_max = {self.position_max!r}"
            )


#: the valve's command watchdog [s] when the configuration does not give one (the
#: emulated G761's default)
DEFAULT_VALVE_WATCHDOG_S = 0.01


def valve_watchdog_s(raw: Mapping[str, Any]) -> float | None:
    """The valve's command watchdog [s] to explain faults with: ``[valve] watchdog_s`` of
    the rig's file (the table ``ehs-plant`` reads), else :data:`DEFAULT_VALVE_WATCHDOG_S`;
    None when the file turns it off (0)."""
    table = raw.get("valve")
    value = table.get("watchdog_s") if isinstance(table, dict) else None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return DEFAULT_VALVE_WATCHDOG_S
    return float(value) if value > 0 else None


#: tables read by the daemon itself (registered in pyproject.toml; the other programs'
#: tables are accepted through :func:`ehs_rt.config.known_tables`)
DAEMON_TABLES = ("loop", "safety", "limits", "setpoint")


@dataclass(frozen=True)
class DaemonSettings:
    """The daemon's own tables, validated together; ``raw`` keeps the whole file."""

    loop: LoopSettings
    safety: SafetySettings
    limits: LimitsSettings
    setpoint: SetpointSettings
    raw: Mapping[str, Any]
    source: str = "defaults"


def settings_from_dict(config: Mapping[str, Any], source: str = "config",
                       loop_overrides: Mapping[str, Any] | None = None) -> DaemonSettings:
    """Validate the daemon's tables of an already-parsed TOML document.

    :param loop_overrides: command-line values that replace ``[loop]`` keys (e.g. ``rate_hz``).
    :raises ConfigError: unknown table or key, wrong type, value out of range.
    """
    check_known_tables(config, source)
    for name in DAEMON_TABLES:
        if name in config and not isinstance(config[name], dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
    overrides = dict(loop_overrides or {})
    loop = from_table(LoopSettings, config.get("loop"), "loop", **overrides)
    if (loop.time_scale > 1.0 and "reference_time" not in (config.get("loop") or {})
            and "reference_time" not in overrides):
        # a stretched cycle serves a lockstep emulator (one T of plant time per SYNC): the
        # trajectory follows the SYNCs sent, not the deadlines (a skipped one sends none)
        loop = dataclasses.replace(loop, reference_time="cycle")
    safety = from_table(SafetySettings, config.get("safety"), "safety")
    limits = from_table(LimitsSettings, config.get("limits"), "limits")
    setpoint = from_table(SetpointSettings, config.get("setpoint"), "setpoint")
    return DaemonSettings(loop=loop, safety=safety, limits=limits, setpoint=setpoint,
                          raw=dict(config), source=source)


def load_settings(path: str | Path | None,
                  loop_overrides: Mapping[str, Any] | None = None) -> DaemonSettings:
    """Read and validate ``--config FILE`` (``None``: every default)."""
    raw = load_toml(path)
    return settings_from_dict(raw, str(path) if path else "defaults", loop_overrides)
