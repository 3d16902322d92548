"""The axis tables of a TOML configuration: ``[plant]``, ``[valve]``, ``[model]``,
``[disturbance]``, ``[trajectory]``, ``[controller]``, loaded into validated objects.

Shared by ``ehs-rt sim``, the daemon and the emulator. Other programs add tables of their
own (``[loop]``, ``[safety]``, ``[emulator]``, ...), so unknown *tables* are not refused
here; :data:`AXIS_TABLES` is the set this loader reads, for a caller's ``check_sections``.
Unknown *keys* inside these tables are refused.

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

from ehs_rt.config import ConfigError, from_table, load_toml
from ehs_rt.control.gains import ControllerGains, design_gains, paper_gains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.valve import VALVE_KEYS, ValveParams
from ehs_rt.reference import Reference, make_reference

#: the top-level tables this loader reads
AXIS_TABLES = ("plant", "valve", "model", "disturbance", "trajectory", "controller")

#: ``[valve]`` keys of the emulator's valve-driver node (``firmware_sim.config.ValveConfig``
#: holds their types and ranges; its tests keep the two lists equal)
VALVE_NODE_KEYS = ("failsafe_pct", "watchdog_s", "watchdog_cycles", "watchdog_reaction",
                   "status_period_s", "deviation_limit_pct", "deviation_time_s",
                   "counter_check")

_PLANT_KEYS = tuple(PlantParams.__dataclass_fields__)

#: ``ideal`` true and nominal valve: the paper's setup (``--gains paper``, reproduce)
IDEAL_VALVE = ValveParams(spool_model="ideal")


@dataclass(frozen=True)
class AxisConfig:
    """One axis: true plant and valve, the controller's nominal plant and valve,
    disturbance, gains, trajectory.

    ``trajectory`` is None when the file has no ``[trajectory]`` table (callers then use
    their own default, e.g. the paper case of ``--case``).
    """

    plant: PlantParams
    model: PlantParams
    disturbance: DisturbanceParams
    gains: ControllerGains
    trajectory: Reference | None
    valve: ValveParams = ValveParams()
    model_valve: ValveParams = ValveParams()


def _table(config: Mapping[str, Any], name: str) -> dict[str, Any] | None:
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


def axis_config(config: Mapping[str, Any], base_dir: str | Path | None = None,
                gains: str = "default") -> AxisConfig:
    """Build an :class:`AxisConfig` from a parsed TOML mapping.

    :param gains: ``"default"`` (shipped, latency-robust) or ``"paper"`` as the base that
        ``[controller]`` keys override. ``"paper"`` is the paper's setup: its valve is
        the ideal one (true and nominal) unless the file sets ``spool_model``.
    :raises ConfigError: naming the table, key and valid range.
    """
    if gains not in ("default", "paper"):
        raise ConfigError(f"gains = {gains!r} is invalid; valid: 'default', 'paper'")
    plant_t = _table(config, "plant")
    plant = from_table(PlantParams, plant_t, "plant")
    valve_t = _table(config, "valve") or {}
    _check_keys(valve_t, "valve", VALVE_KEYS + VALVE_NODE_KEYS)
    valve_keys = _valve_keys(valve_t)
    if gains == "paper" and "spool_model" not in valve_keys:
        valve_keys["spool_model"] = "ideal"
    valve = from_table(ValveParams, valve_keys, "valve")
    model_t = _table(config, "model")
    model, model_valve = plant, valve
    if model_t is not None:
        _check_keys(model_t, "model", _PLANT_KEYS + VALVE_KEYS)
        model = _model({k: v for k, v in model_t.items() if k in _PLANT_KEYS})
        nominal = _valve_keys(model_t)
        if nominal:
            model_valve = from_table(ValveParams, {**valve.as_dict(), **nominal}, "model")
    dist = from_table(DisturbanceParams, _table(config, "disturbance"), "disturbance")
    ctrl_t = _table(config, "controller") or {}
    if gains == "paper":
        base = paper_gains()
    else:  # derived from the nominal valve and the latency the file assumes (if it is valid)
        lat = ctrl_t.get("latency")
        ok = isinstance(lat, (int, float)) and not isinstance(lat, bool) and 0 <= lat < 0.1
        base = design_gains(model_valve, float(lat) if ok else None)
    merged = {**{k: getattr(base, k) for k in base.__dataclass_fields__}, **ctrl_t}
    gain_obj = from_table(ControllerGains, merged, "controller")
    traj_t = _table(config, "trajectory")
    traj = None if traj_t is None else make_reference(traj_t, base_dir)
    return AxisConfig(plant, model, dist, gain_obj, traj, valve, model_valve)


def load_axis_config(path: str | Path | None, gains: str = "default") -> AxisConfig:
    """Read a TOML file (None: all defaults) into an :class:`AxisConfig`."""
    config = load_toml(path)
    base = Path(path).parent if path is not None else None
    return axis_config(config, base, gains)
