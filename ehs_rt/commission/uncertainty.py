"""``[tune]``: the uncertainty set around the nominal model, the search space, the budget.

The uncertainty set is a box of multipliers on the nominal model (the axis file's
``[model]``, e.g. what ``ehs-rt identify`` wrote): the spool's natural frequency, the
latency, the mass and the leakage Ct. The corners a candidate is checked on are the
nominal model and the 2^k vertices of the box (k: the ranges that are not a single
value; 16 with the defaults).

The search space is a list of :class:`~ehs_rt.control.gains.ControllerGains` fields (and
two groups: ``tau`` sets tau1 = tau2, ``sigma_max`` scales delta11, delta31, delta12,
delta32 together, i.e. both observers' top bandwidth); each is searched log-uniformly
from ``start / span`` to ``start * span`` around the start gains unless ``range_<name> =
[lo, hi]`` gives its range (``lookahead``, ``latency`` and ``spool_coupling`` have
absolute default ranges: they may start at 0).

Example::

    [tune]
    trials = 1000                # this run's trials (split over its worker processes)
    workers = 2                  # processes on this machine
    timeout_s = 140              # s, no trial starts after it
    objective = "nominal"        # or "worst": the score of the worst corner
    spool_frequency = [0.7, 1.3] # x nominal natural frequency
    latency = [0.5, 1.5]         # x nominal latency (latency_s, else [controller] latency)
    mass = [1.0, 1.2]            # x nominal m
    leakage = [1.0, 3.0]         # x nominal Ct
    search = ["k1", "k2", "k3", "k4", "omega01", "tau", "tau3", "latency"]
    range_k1 = [20.0, 400.0]     # 1/s
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ehs_rt.config import ConfigError, from_table, param, validate
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim.batch import Corner

#: groups of gains searched as one: name -> (fields, how the value maps onto them)
GROUPS = {"tau": ("tau1", "tau2"), "sigma_max": ("delta11", "delta31", "delta12", "delta32")}
#: absolute default ranges of gains that may start at 0 [their unit]
ABSOLUTE = {"lookahead": (0.0, 3e-3), "latency": (0.0, 3e-3), "spool_coupling": (0.0, 1.0)}
#: the gains of the default search
DEFAULT_SEARCH = ("k1", "k2", "k3", "k4", "omega01", "tau", "sigma_max", "lookahead",
                  "latency")
#: the uncertainty ranges (multipliers) of the box
BOX = ("spool_frequency", "latency", "mass", "leakage")
SEARCHABLE = tuple(f for f in ControllerGains.__dataclass_fields__) + tuple(GROUPS)


@dataclass(frozen=True)
class TuneSettings:
    """``[tune]`` (see the module doc)."""

    trials: int = param(1000, "trials", ge=1, le=100000, doc="trials this run (all its workers)")
    timeout_s: float = param(140.0, "s", ge=0, doc="no new trial after this long (0: none)")
    workers: int = param(2, "processes", ge=1, le=64,
                         doc="worker processes on this machine sharing the study")
    sampler: str = param("tpe", choices=("tpe", "cmaes", "random"), doc="Optuna sampler")
    seed: int = param(0, "", ge=0, doc="the sampler's seed")
    objective: str = param("nominal", choices=("nominal", "worst"),
                           doc="score of the nominal model, or of the worst corner")
    du_rms_max: float = param(0.02, "V", gt=0, doc="smooth: RMS of u[k] - u[k-1] after 1 s at most")
    saturation_after_s: float = param(0.5, "s", ge=0, doc="smooth: no saturated command after")
    white_noise_m: float = param(0.0, "m", ge=0, le=1e-3,
                                 doc="the sensor's white position noise in the search (the "
                                     "paper's smooth noise alone: 0; ehs-rt sim --white-noise-um)")
    plant_substep_s: float = param(5e-4, "s", gt=0, le=1e-3,
                                   doc="the plant's longest RK4 sub-step in the search (ehs-rt "
                                       "sim: 1e-4 s; 5e-4 s moves a smooth run's RMS by ~1e-6 "
                                       "of it at twice the speed)")
    span: float = param(4.0, "", gt=1, le=1000, doc="default range: start / span .. start * span")
    spool_frequency: tuple = param((0.7, 1.3), "x nominal", doc="spool natural frequency range")
    latency: tuple = param((0.5, 1.5), "x nominal", doc="latency range")
    mass: tuple = param((1.0, 1.2), "x nominal", doc="moving mass range")
    leakage: tuple = param((1.0, 3.0), "x nominal", doc="internal leakage Ct range")
    latency_s: float = param(-1.0, "s", doc="nominal latency; default [controller] latency")
    search: tuple = param(DEFAULT_SEARCH, "", doc="the gains searched")

    def __post_init__(self) -> None:
        validate(self, "tune")
        for name in BOX:
            _check_range(name, getattr(self, name), positive=True)
        if self.latency_s != -1.0 and not (0.0 <= self.latency_s < 0.1):
            raise ConfigError(f"[tune] latency_s = {self.latency_s!r} is invalid; valid: 0 to 0.1 s")
        for name in self.search:
            if name not in SEARCHABLE:
                raise ConfigError(f"[tune] search: unknown gain {name!r}; valid: "
                                  + ", ".join(SEARCHABLE))
        if not self.search:
            raise ConfigError("[tune] search = [] is empty; name at least one gain")


def _check_range(name: str, rng: Any, positive: bool) -> tuple[float, float]:
    """``[lo, hi]`` with lo <= hi, both finite and >= 0 (> 0 for multipliers)."""
    where = f"[tune] {name}"
    if (not isinstance(rng, (tuple, list)) or len(rng) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rng)):
        shown = list(rng) if isinstance(rng, tuple) else rng  # as the TOML array it was
        raise ConfigError(f"{where} = {shown!r} must be an array of two numbers [lo, hi]")
    lo, hi = float(rng[0]), float(rng[1])
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or (positive and lo <= 0) or lo > hi:
        need = "> 0" if positive else ">= 0"
        raise ConfigError(f"{where} = [{lo:g}, {hi:g}] is invalid; valid: {need} and lo <= hi")
    return lo, hi


def tune_settings(raw: Mapping[str, Any]) -> tuple[TuneSettings, dict[str, tuple[float, float]]]:
    """``[tune]`` of a parsed TOML document, and its ``range_<gain>`` overrides.

    :raises ConfigError: an unknown key (with the valid ones), a bad value or range.
    """
    table = raw.get("tune") or {}
    if not isinstance(table, Mapping):
        raise ConfigError("[tune] must be a table")
    ranges: dict[str, tuple[float, float]] = {}
    rest: dict[str, Any] = {}
    for key, value in table.items():
        if not key.startswith("range_"):
            rest[key] = value
        elif key[6:] in SEARCHABLE:
            ranges[key[6:]] = _check_range(key, value, positive=key[6:] not in ABSOLUTE)
        else:
            raise ConfigError(f"[tune] unknown key {key!r}: range_<gain> takes a gain of "
                              f"{', '.join(SEARCHABLE)}")
    return from_table(TuneSettings, rest, "tune"), ranges


def nominal_latency(s: TuneSettings, gains: ControllerGains) -> float:
    """The nominal latency [s]: ``[tune] latency_s``, else the gains' ``latency``."""
    return s.latency_s if s.latency_s >= 0.0 else gains.latency


def corners(s: TuneSettings, model: PlantParams, valve: ValveParams, latency: float,
            disturbance: DisturbanceParams) -> list[Corner]:
    """The nominal model first, then the vertices of the box (a range that is one value
    gives one side), the hardest first: the slowest spool, the longest latency, the
    heaviest mass and the least leakage (the most phase lag, the least damping)."""
    out = [Corner("nominal", model, valve, latency, disturbance)]
    sides = [sorted(set(getattr(s, name))) for name in BOX]
    sides[0].sort()            # spool frequency: low first
    sides[1].sort(reverse=True)  # latency: long first
    sides[2].sort(reverse=True)  # mass: heavy first
    sides[3].sort()            # leakage: least first
    for fw, fl, fm, fc in itertools.product(*sides):
        plant = dataclasses.replace(model, m=model.m * fm, Ct=model.Ct * fc)
        v = valve if valve.ideal else dataclasses.replace(
            valve, natural_frequency_hz=valve.natural_frequency_hz * fw)
        name = f"spool x{fw:g} latency x{fl:g} mass x{fm:g} leakage x{fc:g}"
        out.append(Corner(name, plant, v, latency * fl, disturbance))
    return out


def search_space(s: TuneSettings, ranges: Mapping[str, tuple[float, float]],
                 start: ControllerGains) -> dict[str, tuple[float, float, bool]]:
    """``{name: (lo, hi, log)}`` of every searched gain (log: searched log-uniformly)."""
    space = {}
    for name in s.search:
        first = GROUPS.get(name, (name,))[0]
        value = 1.0 if name == "sigma_max" else getattr(start, first)
        if name in ranges:
            lo, hi = ranges[name]
        elif name in ABSOLUTE:
            lo, hi = ABSOLUTE[name]
        else:
            lo, hi = value / s.span, value * s.span
        space[name] = (lo, hi, lo > 0.0)
    return space


def apply(start: ControllerGains, values: Mapping[str, float]) -> ControllerGains:
    """``start`` with the searched ``values`` set (groups expanded).

    :raises ConfigError: a combination the gains refuse (e.g. delta1k >= delta3k).
    """
    kw: dict[str, float] = {}
    for name, v in values.items():
        if name == "sigma_max":
            for f in GROUPS[name]:
                kw[f] = getattr(start, f) * v
        else:
            for f in GROUPS.get(name, (name,)):
                kw[f] = v
    return dataclasses.replace(start, **kw)
