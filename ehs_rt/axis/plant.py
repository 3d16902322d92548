"""The rig's tables without the controller's gains: ``[plant]``, ``[valve]``, ``[model]``,
``[disturbance]``, ``[trajectory]`` and ``[sensors]``, loaded into validated objects.

Needs only :mod:`ehs_rt.config`, :mod:`ehs_rt.physics` and :mod:`ehs_rt.reference`: the
plant emulator reads its true plant here (:func:`plant_config`) without importing
control; :mod:`ehs_rt.axis.config` adds ``[controller]``. Other programs add tables of
their own (``[loop]``, ``[emulator]``, ...), so unknown *tables* are not refused here;
unknown *keys* inside these tables are.

``[valve]`` is one table for the whole rig: the true spool (:class:`ValveParams` keys)
and the settings of the emulator's valve-driver node (:data:`VALVE_NODE_KEYS`, read and
range-checked by ``ehs-plant``), so every program accepts the same file and refuses a
misspelt key. ``[model]`` takes the ``[plant]`` keys (the nominal plant; Table 1 for a key
it leaves out) and the :class:`ValveParams` keys (the nominal valve; ``[valve]``'s value
for a key it leaves out).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_rt.config import ConfigError, from_table
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.sensor import PAPER_SENSOR, RENAMED_KEYS, SENSOR_KEYS, SensorParams
from ehs_rt.physics.valve import VALVE_KEYS, ValveParams
from ehs_rt.reference import Reference, make_reference

#: the top-level tables :func:`plant_config` reads
PLANT_TABLES = ("plant", "valve", "model", "disturbance", "trajectory", "sensors")

#: ``[valve]`` keys of the emulator's valve-driver node (``firmware_sim.config.ValveConfig``
#: holds their types and ranges; its tests keep the two lists equal)
VALVE_NODE_KEYS = ("failsafe_pct", "watchdog_s", "watchdog_cycles", "watchdog_reaction",
                   "status_period_s", "deviation_limit_pct", "deviation_time_s",
                   "counter_check")
#: ``[sensors]`` keys of the emulator's sensor nodes (``firmware_sim.config.SensorConfig``
#: holds their types and ranges; its tests keep the two lists equal)
SENSOR_NODE_KEYS = ("trigger", "cycle_time_s", "noise_case")

_PLANT_KEYS = tuple(PlantParams.__dataclass_fields__)


@dataclass(frozen=True)
class PlantConfig:
    """The rig: true plant and valve, the controller's nominal plant and valve,
    disturbance, trajectory (None without a ``[trajectory]`` table), sensors."""

    plant: PlantParams
    model: PlantParams
    disturbance: DisturbanceParams
    trajectory: Reference | None
    valve: ValveParams = ValveParams()
    model_valve: ValveParams = ValveParams()
    sensors: SensorParams = SensorParams()


def toml_table(config: Mapping[str, Any], name: str) -> dict[str, Any] | None:
    """The top-level table ``name`` of a parsed TOML document (None if absent).

    :raises ConfigError: ``name`` is there but is not a table.
    """
    value = config.get(name)
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ConfigError(f"[{name}] must be a table, got {value!r}")
    return value


def _model(table: Mapping[str, Any]) -> PlantParams:
    """``[model]``: PlantParams validates itself as ``[plant]``; its errors name ``[model]``."""
    try:
        return from_table(PlantParams, table, "model")
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("[plant]", "[model]")) from None


def _check_keys(table: Mapping[str, Any], section: str, valid: tuple[str, ...]) -> None:
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ConfigError(f"[{section}] unknown key {unknown[0]!r}; valid keys: "
                          f"{', '.join(sorted(valid))}")


def _valve_keys(table: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in table.items() if k in VALVE_KEYS}


def sensor_config(config: Mapping[str, Any], paper: bool = False) -> SensorParams:
    """``[sensors]``: the sensor model's keys (the emulator's node keys are checked by it);
    ``paper``: a key the table leaves out is the paper's sensor's (:data:`PAPER_SENSOR`).

    :raises ConfigError: an unknown or renamed key, a value out of range.
    """
    table = toml_table(config, "sensors") or {}
    for old, new in RENAMED_KEYS.items():
        if old in table:
            raise ConfigError(f"[sensors] {old!r} is no longer a key; write {new}")
    _check_keys(table, "sensors", SENSOR_KEYS + SENSOR_NODE_KEYS)
    own = {k: v for k, v in table.items() if k in SENSOR_KEYS}
    return from_table(SensorParams, {**PAPER_SENSOR, **own} if paper else own, "sensors")


def split_setpoint_trajectory(config: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
    """``(config without [trajectory], True)`` for ``[trajectory] kind = "setpoint"``, else
    ``(config, False)``: the daemon follows Setpoint frames, a kind this loader (and so
    the emulator, which reads the plant with it) has no trajectory for; one file serves
    every program.

    :raises ConfigError: a setpoint trajectory with other keys (its limits are [setpoint]).
    """
    raw = dict(config)
    traj = raw.get("trajectory")
    if not (isinstance(traj, Mapping) and traj.get("kind") == "setpoint"):
        return raw, False
    if set(traj) != {"kind"}:
        extra = sorted(set(traj) - {"kind"})[0]
        raise ConfigError(f"[trajectory] kind = 'setpoint' takes no other keys (got "
                          f"{extra!r}); its limits are in [setpoint]")
    raw.pop("trajectory")
    return raw, True


def trajectory_config(config: Mapping[str, Any],
                      base_dir: str | Path | None = None) -> Reference | None:
    """``[trajectory]`` (None without the table); ``base_dir`` resolves a csv file's path.

    :raises ConfigError: naming the key and what is valid.
    """
    traj_t = toml_table(config, "trajectory")
    return None if traj_t is None else make_reference(traj_t, base_dir)


def plant_config(config: Mapping[str, Any], base_dir: str | Path | None = None, *,
                 ideal_valve: bool = False, with_trajectory: bool = True) -> PlantConfig:
    """Build a :class:`PlantConfig` from a parsed TOML mapping.

    :param ideal_valve: the paper's setup (``--gains paper``): the valve is the ideal one
        (true and nominal) unless the file sets ``spool_model``, the sensors the paper's
        for every ``[sensors]`` key the file leaves out.
    :param with_trajectory: False leaves ``[trajectory]`` unread (``trajectory`` None),
        for a caller that reads it after tables of its own.
    :raises ConfigError: naming the table, key and valid range.
    """
    plant = from_table(PlantParams, toml_table(config, "plant"), "plant")
    valve_t = toml_table(config, "valve") or {}
    _check_keys(valve_t, "valve", VALVE_KEYS + VALVE_NODE_KEYS)
    valve_keys = _valve_keys(valve_t)
    if ideal_valve and "spool_model" not in valve_keys:
        valve_keys["spool_model"] = "ideal"
    valve = from_table(ValveParams, valve_keys, "valve")
    model_t = toml_table(config, "model")
    model, model_valve = plant, valve
    if model_t is not None:
        _check_keys(model_t, "model", _PLANT_KEYS + VALVE_KEYS)
        model = _model({k: v for k, v in model_t.items() if k in _PLANT_KEYS})
        nominal = _valve_keys(model_t)
        if nominal:
            model_valve = from_table(ValveParams, {**valve.as_dict(), **nominal}, "model")
    dist = from_table(DisturbanceParams, toml_table(config, "disturbance"), "disturbance")
    sensors = sensor_config(config, paper=ideal_valve)
    traj = trajectory_config(config, base_dir) if with_trajectory else None
    return PlantConfig(plant, model, dist, traj, valve, model_valve, sensors)
