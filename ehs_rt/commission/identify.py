"""``ehs-rt identify`` without the command line: the experiment (or a recording), the fit,
the table, the axis file with the identified ``[model]``.

    res = identify_emulated(load_toml("rig.toml"), "rig.toml")
    res.fit.params["m"]                       # kg
    tables = identified_tables(raw, res)      # write_axis_file("axis.toml", tables)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ehs_rt.commission.experiment import (Experiment, bus_experiment, emulated_experiment,
                                          identify_settings)
from ehs_rt.axis.config import AxisConfig, axis_config
from ehs_rt.commission.fit import PARAMS, UNITS, FitResult, fit_recording
from ehs_rt.commission.recording import samples_from_recording
from ehs_rt.physics.params import PlantParams
from ehs_rt.runtime.options import BusRunOptions


@dataclass
class Identified:
    """What ``identify`` found: the fit (None when the experiment faulted) and the run."""

    axis: AxisConfig              #: the nominal axis of the input file
    fit: FitResult | None
    experiment: Experiment | None  #: None for ``--from``
    source: str


def _fit(data: Mapping[str, Any], axis: AxisConfig, source: str) -> FitResult:
    smp = samples_from_recording(data, axis.model.u_max, source)
    return fit_recording(smp, axis.model, axis.model_valve)


def identify_recording(data: Mapping[str, Any], raw: Mapping[str, Any],
                       source: str, base_dir: str | Path | None = None) -> Identified:
    """Fit an existing recording; ``raw`` (the axis file) gives the nominal model."""
    axis = axis_config(raw, base_dir)
    return Identified(axis, _fit(data, axis, source), None, source)


def _after_run(exp: Experiment, raw: Mapping[str, Any], base_dir: Any, source: str) -> Identified:
    axis = axis_config(raw, base_dir)
    fit = None if exp.fault else _fit(exp.data, axis, source)
    return Identified(axis, fit, exp, source)


def identify_emulated(raw: Mapping[str, Any], config_path: str | Path | None = None, *,
                      record_path: str | Path | None = None,
                      progress: Callable[[str], None] | None = None) -> Identified:
    """The experiment on the in-process emulator of ``raw``'s rig, then the fit."""
    exp = emulated_experiment(raw, identify_settings(raw), config_path=config_path,
                              record_path=record_path, progress=progress)
    base = Path(config_path).parent if config_path else None
    return _after_run(exp, raw, base, f"emulated rig ({config_path or 'defaults'})")


def identify_bus(opts: BusRunOptions, raw: Mapping[str, Any],
                 record_path: str | Path | None = None) -> Identified:
    """The experiment on the CAN bus of ``opts`` (``ehs-rt run``'s bus and RT flags)."""
    exp = bus_experiment(opts, identify_settings(raw), record_path)
    base = Path(opts.config).parent if opts.config else None
    where = f"bus {opts.bus.interface or ''} {opts.bus.channel or ''}".strip()
    return _after_run(exp, raw, base, where)


def identified_tables(raw: Mapping[str, Any], res: Identified) -> dict[str, dict[str, Any]]:
    """The input file's tables with ``[model]`` the identified plant and valve (the known
    A, Vt, Ps, Pr, u_max and the valve's travel limits kept) and ``[controller] latency``
    the identified latency; every other table as it was."""
    assert res.fit is not None
    plant: PlantParams = res.fit.plant(res.axis.model)
    valve = res.fit.valve(res.axis.model_valve)
    tables = {k: dict(v) for k, v in raw.items() if isinstance(v, Mapping)}
    tables["model"] = {**{k: getattr(plant, k) for k in PlantParams.__dataclass_fields__},
                       **valve.as_dict()}
    tables["controller"] = {**tables.get("controller", {}),
                            "latency": res.fit.params["latency_s"]}
    return tables


def table_text(res: Identified) -> str:
    """The parameter table with 95 % intervals, the start values and the residuals."""
    fit = res.fit
    assert fit is not None
    rows = [("parameter", "value", "95 % interval", "unit", "start (equation error)")]
    for k in PARAMS:
        rows.append((k, f"{fit.params[k]:.5g}", f"+- {fit.ci95[k]:.2g}", UNITS[k],
                     f"{fit.start[k]:.4g}"))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    f = fit.fit
    res_line = (f"  residual: load pressure {f['pressure_rms_pa']:.0f} Pa RMS "
                f"({100 * f['pressure_nrmse']:.2f} % of its spread), position "
                f"{f['position_rms_m']:.3g} m RMS ({100 * f['position_nrmse']:.2f} %)")
    if "spool_rms_pct" in f:
        res_line += (f", reported spool {f['spool_rms_pct']:.3g} % RMS ({f['spool_samples']} "
                     f"reports, {f['spool_offset_periods']} period(s) late)")
    return "\n".join(lines + [res_line])
