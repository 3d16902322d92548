"""``ehs-rt identify`` without the command line: the experiment (or a recording), the fit,
the table, the axis file with the identified ``[model]``.

    res = identify_emulated(load_toml("rig.toml"), "rig.toml")
    res.fit.params["m"]                       # kg
    tables = identified_tables(raw, res)      # write_axis_file("axis.toml", tables)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ehs_rt.commission.experiment import (Experiment, bus_experiment, emulated_experiment,
                                          identify_settings)
from ehs_rt.axis.config import AxisConfig, axis_config
from ehs_rt.commission.fit import PARAMS, UNITS, FitResult, fit_recording
from ehs_rt.commission.noise import estimate_noise
from ehs_rt.commission.recording import samples_from_recording
from ehs_rt.physics.params import PlantParams
from ehs_rt.runtime.options import BusRunOptions
from ehs_rt.physics.sensor import DBC_POSITION_LSB_M, DBC_PRESSURE_LSB_PA


@dataclass
class Identified:
    """What ``identify`` found: the fit (None when the experiment faulted) and the run."""

    axis: AxisConfig              #: the nominal axis of the input file
    fit: FitResult | None
    experiment: Experiment | None  #: None for ``--from``
    source: str


def _fit(data: Mapping[str, Any], axis: AxisConfig, source: str,
         noise_window_s: float) -> FitResult:
    """The fit of the recording, and the sensors' noise over its first ``noise_window_s``
    (the experiment's settle phase: the axis held)."""
    smp = samples_from_recording(data, axis.model.u_max, source)
    fit = fit_recording(smp, axis.model, axis.model_valve)
    # what crossed the bus is quantised to the DBC's LSBs at least (and to the sensor's own)
    est = estimate_noise(smp, noise_window_s,
                         max(axis.sensors.position_lsb_m, DBC_POSITION_LSB_M),
                         max(axis.sensors.pressure_lsb_pa, DBC_PRESSURE_LSB_PA))
    if est is not None:
        fit.sensors = {"position_noise_m": est.position_m,
                       "position_noise_m_ci95": est.position_ci95,
                       "pressure_noise_pa": est.pressure_pa,
                       "pressure_noise_pa_ci95": est.pressure_ci95,
                       "window_samples": float(est.samples)}
    return fit


def identify_recording(data: Mapping[str, Any], raw: Mapping[str, Any],
                       source: str, base_dir: str | Path | None = None) -> Identified:
    """Fit an existing recording; ``raw`` (the axis file) gives the nominal model."""
    axis = axis_config(raw, base_dir)
    return Identified(axis, _fit(data, axis, source, identify_settings(raw).settle_s), None,
                      source)


def _after_run(exp: Experiment, raw: Mapping[str, Any], base_dir: Any, source: str) -> Identified:
    axis = axis_config(raw, base_dir)
    fit = None if exp.fault else _fit(exp.data, axis, source, exp.settings.settle_s)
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


#: the sensors' noise keys identify estimates (``[sensors]``, and ``[model_ranges]``)
NOISE_KEYS = ("position_noise_m", "pressure_noise_pa")


def fit_ranges(fit: FitResult, safety_factor: float) -> dict[str, Any]:
    """``[model_ranges]``: each identified parameter's value +- ``safety_factor`` x its 95 %
    half-interval (at least 0), as [lo, hi], and the factor."""
    out: dict[str, Any] = {"safety_factor": safety_factor}
    for k in PARAMS:
        v, ci = fit.params[k], fit.ci95[k]
        if math.isfinite(ci):
            out[k] = [float(max(v - safety_factor * ci, 0.0)), float(v + safety_factor * ci)]
    for k in NOISE_KEYS:
        if k in fit.sensors:
            v, ci = fit.sensors[k], fit.sensors[f"{k}_ci95"]
            out[k] = [float(max(v - safety_factor * ci, 0.0)), float(v + safety_factor * ci)]
    return out


def identified_tables(raw: Mapping[str, Any], res: Identified) -> dict[str, dict[str, Any]]:
    """The input file's tables with ``[model]`` the identified plant and valve (the known
    A, Vt, Ps, Pr, u_max and the valve's travel limits kept), ``[model_ranges]`` the
    ranges the fit's intervals justify (:func:`fit_ranges`, ``[identify]
    range_safety_factor``), ``[sensors]`` position_noise_m and pressure_noise_pa as
    estimated (:mod:`~ehs_rt.commission.noise`) and ``[controller] latency`` the
    identified latency; every other table as it was."""
    assert res.fit is not None
    plant: PlantParams = res.fit.plant(res.axis.model)
    valve = res.fit.valve(res.axis.model_valve)
    tables = {k: dict(v) for k, v in raw.items() if isinstance(v, Mapping)}
    tables["model"] = {**{k: getattr(plant, k) for k in PlantParams.__dataclass_fields__},
                       **valve.as_dict()}
    tables["model_ranges"] = fit_ranges(res.fit, identify_settings(raw).range_safety_factor)
    if res.fit.sensors:  # the sensors as measured: what tune scores on
        tables["sensors"] = {**tables.get("sensors", {}),
                             **{k: res.fit.sensors[k] for k in NOISE_KEYS}}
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
    sens = fit.sensors
    if sens:
        lines.append(f"  sensors (white noise over the first {int(sens['window_samples'])} "
                     f"periods, the axis held): position {sens['position_noise_m']:.3g} m "
                     f"RMS +- {sens['position_noise_m_ci95']:.2g}, pressure "
                     f"{sens['pressure_noise_pa']:.3g} Pa RMS +- "
                     f"{sens['pressure_noise_pa_ci95']:.2g} (each transducer)")
    res_line = (f"  residual: load pressure {f['pressure_rms_pa']:.0f} Pa RMS "
                f"({100 * f['pressure_nrmse']:.2f} % of its spread), position "
                f"{f['position_rms_m']:.3g} m RMS ({100 * f['position_nrmse']:.2f} %)")
    if "spool_rms_pct" in f:
        res_line += (f", reported spool {f['spool_rms_pct']:.3g} % RMS ({f['spool_samples']} "
                     f"reports, {f['spool_offset_periods']} period(s) late)")
    return "\n".join(lines + [res_line])
