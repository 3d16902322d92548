"""The emulator's configuration: ``[emulator]``, ``[valve]`` and ``[sensors]`` TOML tables.

They live in the same file as ``ehs-rt sim``'s ``[plant]`` and ``[disturbance]`` (the true
plant the emulator integrates), so one file describes the rig for both programs::

    [plant]              # true plant (Table 1 defaults)
    m = 40.0
    [emulator]
    mode = "lockstep"    # or "realtime"
    period_s = 1e-3      # lockstep: simulated time per SYNC
    latency_s = 4e-4     # lockstep: Valve_Command(k) acts at t_k + latency_s
    [valve]              # the spool (as ehs-rt sim) and the valve-driver node
    spool_model = "second_order"   # or "ideal"
    natural_frequency_hz = 150.0
    damping = 0.7
    failsafe_pct = 0.0
    [sensors]            # the sensor model (ehs_rt.physics.sensor) and the nodes' trigger
    paper_noise = true
    noise_case = 1
    position_noise_m = 5e-7

Every value is checked once, at start-up (:class:`ehs_rt.config.ConfigError` names the key
and the valid range).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ehs_rt.axis.plant import plant_config, sensor_config, split_setpoint_trajectory
from ehs_rt.config import ConfigError, from_table, param, validate
from ehs_rt.physics import DisturbanceParams, PlantParams, ValveParams
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import VALVE_KEYS

#: TOML tables this package reads (besides ``[plant]`` and ``[disturbance]``; ``[valve]``
#: is shared with the axis tables: the true spool and this package's valve node);
#: registered in pyproject.toml (``ehs_rt.config.known_tables``)
TABLES = ("emulator", "valve", "sensors")


@dataclass(frozen=True)
class ValveConfig(ValveParams):
    """``[valve]``: the valve's spool (the :class:`ehs_rt.physics.ValveParams` keys, the
    model ``ehs-rt sim`` uses) and its driver node (G761 behind a CAN bridge, CiA 408
    meaning): fail-safe position, command watchdog, status period, spool monitor.

    The spool defaults to a G761-class valve: a second-order lag of 150 Hz, zeta 0.7 (its
    equivalent delay 2 zeta / wn is 1.5 ms); ``spool_model = "ideal"`` is the paper's
    static valve (spool = setpoint).
    """

    failsafe_pct: float = param(0.0, "%", ge=-100, le=100,
                                doc="spool position in INIT, DISABLED, FAULT_DISABLED")
    watchdog_s: float = param(0.01, "s", ge=0, doc="realtime: max gap between valid commands; 0 = off")
    watchdog_cycles: int = param(10, "SYNC cycles", ge=0, doc="lockstep: max SYNCs without a valid command; 0 = off")
    watchdog_reaction: str = param("fault_disabled", choices=("fault_disabled", "fault_hold"))
    status_period_s: float = param(0.01, "s", gt=0, doc="Valve_Status period (100 Hz)")
    deviation_limit_pct: float = param(10.0, "%", gt=0, doc="spool monitor: |setpoint - actual| limit")
    deviation_time_s: float = param(0.03, "s", ge=0,
                                    doc="spool monitor: time over the limit -> SPOOL_STUCK; "
                                        "0 = off (30 ms: the CiA 408 DelayTime default)")
    counter_check: bool = param(True, doc="reject a Valve_Command that repeats the last counter")


#: the node's own ``[valve]`` keys (the rest are the spool's)
NODE_KEYS = tuple(k for k in ValveConfig.__dataclass_fields__ if k not in VALVE_KEYS)


@dataclass(frozen=True)
class SensorConfig(SensorParams):
    """``[sensors]``: the sensor model (the :class:`ehs_rt.physics.sensor.SensorParams`
    keys, as ``ehs-rt sim`` measures) and the LVDT and pressure nodes' trigger.

    ``trigger = "sync"``: both sample when SYNC arrives and answer with its counter;
    ``"cyclic"``: they send on their own timer every ``cycle_time_s`` with their own counter
    (real-time mode only). ``noise_case``: which of the paper's noise signals the LVDT adds
    (with ``paper_noise``; ``ehs-rt sim`` adds its ``--case``'s).
    """

    trigger: str = param("sync", choices=("sync", "cyclic"))
    cycle_time_s: float = param(1e-3, "s", gt=0, le=1.0)
    noise_case: int = param(1, choices=(1, 2), doc="which of the paper's noise signals")

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass(frozen=True)
class EmulatorConfig:
    """The whole emulator: ``[emulator]`` plus the nested ``valve`` and ``sensors`` tables."""

    mode: str = param("realtime", choices=("realtime", "lockstep"))
    period_s: float = param(1e-3, "s", gt=0, le=1.0, doc="control period (lockstep: time per SYNC)")
    latency_s: float = param(4e-4, "s", ge=0, doc="lockstep: Valve_Command(k) acts at t_k + latency_s")
    heartbeat_period_s: float = param(0.1, "s", gt=0)
    max_substep_s: float = param(1e-4, "s", gt=0, le=1e-3, doc="longest RK4 sub-step")
    seed: int = param(0, "", ge=0, doc="random faults (the sensors' white noise: [sensors] seed)")
    trace_capacity: int = param(1 << 16, "samples", ge=0, le=1 << 24,
                                doc="ring of true states per SYNC (64 bytes each); 0 = off")
    valve: ValveConfig = field(default_factory=ValveConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self) -> None:
        validate(self, "emulator")
        if self.mode == "lockstep" and self.latency_s >= self.period_s:
            raise ConfigError(
                f"[emulator] latency_s = {self.latency_s!r} must be below period_s = "
                f"{self.period_s!r} (the command of cycle k acts before SYNC k+1)"
            )

    def replace(self, **changes: Any) -> "EmulatorConfig":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def load_emulator_config(cfg: Mapping[str, Any], **overrides: Any) -> EmulatorConfig:
    """Build :class:`EmulatorConfig` from a whole TOML document (its three tables).

    :param overrides: ``[emulator]`` values that replace the file's (e.g. from the CLI);
        ``seed`` replaces ``[sensors] seed`` too (random faults and white noise).
    :raises ConfigError: for an unknown key, a wrong type or a value out of range.
    """
    for name in TABLES:
        if name in cfg and not isinstance(cfg[name], Mapping):
            raise ConfigError(f"[{name}] must be a table")
    valve = from_table(ValveConfig, cfg.get("valve"), "valve")
    sensor_config(cfg)  # a renamed key is named as such
    sensors = from_table(SensorConfig, cfg.get("sensors"), "sensors")
    table = dict(cfg.get("emulator") or {})
    for nested in ("valve", "sensors"):
        if nested in table:
            raise ConfigError(f"[emulator] {nested!r} is its own table: write [{nested}]")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "seed" in overrides:  # a seed given here (--seed) seeds the white noise too
        sensors = sensors.replace(seed=overrides["seed"])
    return from_table(EmulatorConfig, table, "emulator", valve=valve, sensors=sensors, **overrides)


def load_plant_config(cfg: Mapping[str, Any], base_dir: str | None = None
                      ) -> tuple[PlantParams, DisturbanceParams]:
    """The true plant and disturbance from ``[plant]`` and ``[disturbance]``.

    Read by the same loader as ``ehs-rt sim`` (:func:`ehs_rt.axis.plant.plant_config`), so
    the rig's tables of a shared file (``[plant]``, ``[valve]``, ``[model]``,
    ``[disturbance]``, ``[trajectory]``) are validated the same way by both programs; the
    daemon's ``[trajectory] kind = "setpoint"`` is accepted (one file serves all programs).
    ``[controller]`` is the controller's: not read here.
    """
    rig = plant_config(split_setpoint_trajectory(cfg)[0], base_dir)
    return rig.plant, rig.disturbance
