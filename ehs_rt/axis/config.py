"""The axis tables of a TOML configuration: the rig's (:mod:`ehs_rt.axis.plant`) and
``[controller]`` (the gains), loaded into one validated :class:`AxisConfig`.

Shared by ``ehs-rt sim``, the daemon, ``ehs-rt demo`` and the commissioning commands.
Other programs add tables of their own (``[loop]``, ``[safety]``, ``[emulator]``, ...), so
unknown *tables* are not refused here; :data:`AXIS_TABLES` is the set this loader reads.
Unknown *keys* inside these tables are refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_rt.axis.plant import PLANT_TABLES, plant_config, toml_table, trajectory_config
from ehs_rt.config import ConfigError, from_table, load_toml
from ehs_rt.control.gains import ControllerGains, design_gains, paper_gains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.reference import Reference

#: the top-level tables this loader reads (registered in pyproject.toml:
#: ``ehs_rt.config.known_tables``)
AXIS_TABLES = PLANT_TABLES + ("controller",)


@dataclass(frozen=True)
class AxisConfig:
    """One axis: true plant and valve, the controller's nominal plant and valve,
    disturbance, gains, trajectory, sensors.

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
    sensors: SensorParams = SensorParams()


def controller_gains(config: Mapping[str, Any], model_valve: ValveParams,
                     gains: str = "default", sensors: SensorParams | None = None
                     ) -> ControllerGains:
    """``[controller]`` over the base gains: the paper's, or those designed for the
    nominal valve, the latency [s] the table assumes (if that value is valid) and the
    sensors (``[sensors]``; None: the default sensor).

    :raises ConfigError: naming the key and its valid range.
    """
    ctrl_t = toml_table(config, "controller") or {}
    if gains == "paper":
        base = paper_gains()
    else:  # derived from the nominal valve and the latency the file assumes (if it is valid)
        lat = ctrl_t.get("latency")
        ok = isinstance(lat, (int, float)) and not isinstance(lat, bool) and 0 <= lat < 0.1
        base = design_gains(model_valve, float(lat) if ok and lat is not None else None,
                            sensors)
    merged = {**{k: getattr(base, k) for k in base.__dataclass_fields__}, **ctrl_t}
    return from_table(ControllerGains, merged, "controller")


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
    # the tables in the order their errors are reported: the rig, the gains, the trajectory
    rig = plant_config(config, ideal_valve=gains == "paper", with_trajectory=False)
    gain_obj = controller_gains(config, rig.model_valve, gains, rig.sensors)
    traj = trajectory_config(config, base_dir)
    return AxisConfig(rig.plant, rig.model, rig.disturbance, gain_obj, traj, rig.valve,
                      rig.model_valve, rig.sensors)


def load_axis_config(path: str | Path | None, gains: str = "default") -> AxisConfig:
    """Read a TOML file (None: all defaults) into an :class:`AxisConfig`."""
    config = load_toml(path)
    base = Path(path).parent if path is not None else None
    return axis_config(config, base, gains)
