"""The axis tables of a TOML configuration: ``[plant]``, ``[model]``, ``[disturbance]``,
``[trajectory]``, ``[controller]``, loaded into validated objects.

Shared by ``ehs-rt sim``, the daemon and the emulator. Other programs add tables of their
own (``[loop]``, ``[safety]``, ``[emulator]``, ...), so unknown *tables* are not refused
here; :data:`AXIS_TABLES` is the set this loader reads, for a caller's ``check_sections``.
Unknown *keys* inside these tables are refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_rt.config import ConfigError, from_table, load_toml
from ehs_rt.control.gains import ControllerGains, paper_gains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.reference import Reference, make_reference

#: the top-level tables this loader reads
AXIS_TABLES = ("plant", "model", "disturbance", "trajectory", "controller")


@dataclass(frozen=True)
class AxisConfig:
    """One axis: true plant, the controller's nominal model, disturbance, gains, trajectory.

    ``trajectory`` is None when the file has no ``[trajectory]`` table (callers then use
    their own default, e.g. the paper case of ``--case``).
    """

    plant: PlantParams
    model: PlantParams
    disturbance: DisturbanceParams
    gains: ControllerGains
    trajectory: Reference | None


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


def axis_config(config: Mapping[str, Any], base_dir: str | Path | None = None,
                gains: str = "default") -> AxisConfig:
    """Build an :class:`AxisConfig` from a parsed TOML mapping.

    :param gains: ``"default"`` (shipped, latency-robust) or ``"paper"`` as the base that
        ``[controller]`` keys override.
    :raises ConfigError: naming the table, key and valid range.
    """
    if gains not in ("default", "paper"):
        raise ConfigError(f"gains = {gains!r} is invalid; valid: 'default', 'paper'")
    plant_t = _table(config, "plant")
    plant = from_table(PlantParams, plant_t, "plant")
    model_t = _table(config, "model")
    model = plant if model_t is None else _model(model_t)
    dist = from_table(DisturbanceParams, _table(config, "disturbance"), "disturbance")
    base = paper_gains() if gains == "paper" else ControllerGains()
    ctrl_t = _table(config, "controller") or {}
    merged = {**{k: getattr(base, k) for k in base.__dataclass_fields__}, **ctrl_t}
    gain_obj = from_table(ControllerGains, merged, "controller")
    traj_t = _table(config, "trajectory")
    traj = None if traj_t is None else make_reference(traj_t, base_dir)
    return AxisConfig(plant, model, dist, gain_obj, traj)


def load_axis_config(path: str | Path | None, gains: str = "default") -> AxisConfig:
    """Read a TOML file (None: all defaults) into an :class:`AxisConfig`."""
    config = load_toml(path)
    base = Path(path).parent if path is not None else None
    return axis_config(config, base, gains)
