"""``[tune]`` and ``[model_ranges]``: the uncertainty set around the nominal model, the
search space, the budget.

The uncertainty set is a box of multipliers on the nominal model (the axis file's
``[model]``, e.g. what ``ehs-rt identify`` wrote): the spool's natural frequency, the
latency, the mass, the leakage Ct and the bulk modulus beta_e. Each side of the box is
what was measured times what no experiment can know:

- **the fit**: ``[model_ranges]``, written by ``ehs-rt identify`` next to ``[model]``: each
  identified parameter's value +- ``safety_factor`` (3 by default, ``[identify]
  range_safety_factor``) times its 95 % half-interval. The fit's interval is the
  uncertainty of one measurement at one operating point, so the drift multiplies it;
- **a model that was not identified** (no ``[model_ranges]``, e.g. a hand-written
  ``[model]``) gets :data:`UNIDENTIFIED` instead, a datasheet's spool frequency and an
  estimated latency, and each side is the *envelope* of it and the drift, not their
  product: a datasheet's spread is the spread over units and operating conditions (oil
  temperature, supply pressure, the bus's timing), the very changes the drift names, so
  multiplying them would count the same variation twice (spool x0.72-1.32, latency
  x0.48-1.56 instead of x0.8-1.2 and x0.6-1.3 with the defaults);
- **the drift** in ``[tune]``, what changes after commissioning: ``drift_mass`` (the
  payload), ``drift_leakage`` (seal wear, warm oil), ``drift_beta_e`` (oil temperature and
  entrained air), ``drift_latency`` (the bus and the loop's timing),
  ``drift_spool_frequency`` (oil temperature and supply pressure on the valve);
- ``[tune] spool_frequency``, ``latency``, ``mass``, ``leakage``, ``beta_e`` (multipliers
  [lo, hi]) replace a side as a whole.

The corners a candidate is checked on are the nominal model and the 2^k vertices of the
box (k: the sides that are not a single value; 32 with the defaults).

The search space is a list of :class:`~ehs_rt.control.gains.ControllerGains` fields (and
two groups: ``tau`` sets tau1 = tau2, ``sigma_max`` scales delta11, delta31, delta12,
delta32 together, i.e. both observers' top bandwidth); each is searched log-uniformly
from ``start / span`` to ``start * span`` around the start gains unless ``range_<name> =
[lo, hi]`` gives its range (``lookahead``, ``latency`` and ``spool_coupling`` have
absolute default ranges, widened to hold the start: they may start at 0; ``tau3`` has
one from 20 to 12000 /s, whatever the start: a noisy sensor wants it low, a quiet one
high). The default search moves the predictor's horizon through ``latency`` (the kernels
use latency + horizon; ``horizon`` stays the start's).

Example::

    [tune]
    trials = 600                 # this run's trials (the budget: the same on any machine)
    timeout_s = 600              # s, a guard: no trial starts after it (the result says so)
    threads = 2                  # the batched simulation's threads (one process)
    objective = "nominal"        # or "worst": the score of the worst corner
    drift_mass = [1.0, 1.2]      # x identified m (payload)
    drift_leakage = [1.0, 3.0]   # x identified Ct (wear)
    spool_frequency = [0.9, 1.1] # x nominal natural frequency, instead of fit x drift
    search = ["k1", "k2", "k3", "k4", "omega01", "tau", "tau3", "latency"]
    range_k1 = [20.0, 400.0]     # 1/s
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Sequence

from ehs_rt.config import ConfigError, from_table, param, validate
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim.batch import Corner

#: groups of gains searched as one: name -> (fields, how the value maps onto them)
GROUPS = {"tau": ("tau1", "tau2"), "sigma_max": ("delta11", "delta31", "delta12", "delta32")}
#: absolute default ranges of gains that may start at 0 [their unit]
#: (tau3: from a command filter that low-passes the spool demand under sensor noise,
#: ~70-95 /s, to one that passes it, ~3000 /s and above; the predictor's horizon and the
#: look-ahead up to 4 ms, what a filtered step 4 needs to take up its lag)
ABSOLUTE = {"lookahead": (0.0, 6e-3), "latency": (0.0, 4e-3), "horizon": (0.0, 6e-3),
            "spool_coupling": (0.0, 1.0), "tau3": (20.0, 12000.0)}
#: the gains of the default search
DEFAULT_SEARCH = ("k1", "k2", "k3", "k4", "omega01", "tau", "tau3", "sigma_max", "lookahead",
                  "latency")
#: the sides of the box (multipliers) and the [model_ranges] parameter each comes from
BOX = ("spool_frequency", "latency", "mass", "leakage", "beta_e")
FROM_FIT = {"spool_frequency": "natural_frequency_hz", "latency": "latency_s", "mass": "m",
            "leakage": "Ct", "beta_e": "beta_e"}
#: the fit's side of the box when [model] was not identified (no [model_ranges]): a
#: datasheet's spool frequency and an estimated latency, the rest as written
UNIDENTIFIED = {"spool_frequency": (0.8, 1.2), "latency": (0.6, 1.3), "mass": (1.0, 1.0),
                "leakage": (1.0, 1.0), "beta_e": (1.0, 1.0)}
#: the parameters of [model_ranges] (ehs-rt identify's), each [lo, hi] in its unit
RANGED = ("m", "B", "beta_e", "kt", "Ct", "natural_frequency_hz", "damping", "latency_s",
          "position_noise_m", "pressure_noise_pa")
SEARCHABLE = tuple(f for f in ControllerGains.__dataclass_fields__) + tuple(GROUPS)


@dataclass(frozen=True)
class TuneSettings:
    """``[tune]`` (see the module doc)."""

    trials: int = param(600, "trials", ge=1, le=100000,
                        doc="trials this run (all its workers): the budget")
    timeout_s: float = param(600.0, "s", ge=0,
                             doc="a guard: no new trial after this long (0: none); a result "
                                 "reached under it is marked as such")
    workers: int = param(1, "processes", ge=1, le=64,
                         doc="worker processes on this machine sharing the study (more than "
                             "one: the result depends on their timing)")
    threads: int = param(2, "threads", ge=1, le=64,
                         doc="threads of each process's batched simulation")
    batch: int = param(16, "trials", ge=1, le=1024,
                       doc="trials asked of the sampler at once and simulated as one batch")
    refine_share: float = param(0.4, "", ge=0, le=1,
                                doc="share of the sampler's trials spent on the local "
                                    "refinement around the best (after TPE)")
    sampler: str = param("tpe", choices=("tpe", "random"),
                         doc="Optuna sampler before the refinement")
    seed: int = param(0, "", ge=0, doc="the sampler's seed")
    objective: str = param("nominal", choices=("nominal", "worst"),
                           doc="score of the nominal model, or of the worst corner")
    du_rms_max: float = param(0.0, "V", ge=0,
                              doc="smooth: RMS of u[k] - u[k-1] after 1 s at most, on every "
                                  "plant (0: the nominal model 0.01 V and the corners 0.02 V "
                                  "on a sensor without white noise, 0.06 V and 0.07 V with it)")
    saturation_after_s: float = param(0.5, "s", ge=0, doc="smooth: no saturated command after")
    white_noise_m: float = param(0.0, "m", ge=0, le=1e-3,
                                 doc="the white position noise in the search instead of "
                                     "[sensors] position_noise_m (0: [sensors]'s; ehs-rt sim "
                                     "--white-noise-um)")
    plant_substep_s: float = param(5e-4, "s", gt=0, le=1e-3,
                                   doc="the plant's longest RK4 sub-step in the search (ehs-rt "
                                       "sim: 1e-4 s; 5e-4 s moves a smooth run's RMS by ~1e-6 "
                                       "of it at twice the speed)")
    span: float = param(4.0, "", gt=1, le=1000, doc="default range: start / span .. start * span")
    spool_frequency: tuple = param((), "x nominal",
                                   doc="spool natural frequency range (default: fit x drift)")
    latency: tuple = param((), "x nominal", doc="latency range (default: fit x drift)")
    mass: tuple = param((), "x nominal", doc="moving mass range (default: fit x drift)")
    leakage: tuple = param((), "x nominal", doc="internal leakage Ct range (default: fit x drift)")
    beta_e: tuple = param((), "x nominal", doc="bulk modulus range (default: fit x drift)")
    drift_spool_frequency: tuple = param((0.9, 1.1), "x",
                                         doc="drift of the spool frequency (oil temperature, "
                                             "supply pressure)")
    drift_latency: tuple = param((0.8, 1.2), "x", doc="drift of the latency (bus, loop timing)")
    drift_mass: tuple = param((1.0, 1.2), "x", doc="drift of the moving mass (payload)")
    drift_leakage: tuple = param((1.0, 3.0), "x", doc="drift of the leakage Ct (seal wear)")
    drift_beta_e: tuple = param((0.85, 1.0), "x",
                                doc="drift of the bulk modulus (oil temperature, entrained air)")
    latency_s: float = param(-1.0, "s", doc="nominal latency; default [controller] latency")
    search: tuple = param(DEFAULT_SEARCH, "", doc="the gains searched")

    def __post_init__(self) -> None:
        validate(self, "tune")
        for name in BOX:
            if getattr(self, name) != ():
                _check_range(name, getattr(self, name), positive=True)
            _check_range(f"drift_{name}", getattr(self, f"drift_{name}"), positive=True)
        if self.latency_s != -1.0 and not (0.0 <= self.latency_s < 0.1):
            raise ConfigError(f"[tune] latency_s = {self.latency_s!r} is invalid; valid: 0 to 0.1 s")
        for name in self.search:
            if name not in SEARCHABLE:
                raise ConfigError(f"[tune] search: unknown gain {name!r}; valid: "
                                  + ", ".join(SEARCHABLE))
        if not self.search:
            raise ConfigError("[tune] search = [] is empty; name at least one gain")


def _check_range(name: str, rng: Any, positive: bool, table: str = "tune") -> tuple[float, float]:
    """``[lo, hi]`` with lo <= hi, both finite and >= 0 (> 0 for multipliers)."""
    where = f"[{table}] {name}"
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


@dataclass(frozen=True)
class Side:
    """One side of the uncertainty box: multipliers [lo, hi] of the nominal value, and
    where they came from (for ``tune``'s print-out)."""

    name: str
    lo: float
    hi: float
    source: str

    def text(self) -> str:
        return f"{self.name} x{self.lo:.4g}-{self.hi:.4g} ({self.source})"


@dataclass(frozen=True)
class ModelRanges:
    """The identified parameters' ranges (``[model_ranges]``, ``ehs-rt identify``'s).

    Each [lo, hi] is the value +- ``safety_factor`` x its 95 % half-interval, in its unit.
    """

    safety_factor: float = param(3.0, "", gt=0, doc="the factor on the 95 % intervals")
    m: tuple = param((), "kg", doc="moving mass")
    B: tuple = param((), "N s/m", doc="viscous friction")
    beta_e: tuple = param((), "Pa", doc="bulk modulus")
    kt: tuple = param((), "m^4/(s V N^0.5)", doc="flow gain")
    Ct: tuple = param((), "m^5/(N s)", doc="internal leakage")
    natural_frequency_hz: tuple = param((), "Hz", doc="spool natural frequency")
    damping: tuple = param((), "", doc="spool damping")
    latency_s: tuple = param((), "s", doc="sample-to-command latency")
    position_noise_m: tuple = param((), "m", doc="RMS of the position's white noise")
    pressure_noise_pa: tuple = param((), "Pa", doc="RMS of each pressure's white noise")

    def __post_init__(self) -> None:
        validate(self, "model_ranges")
        for key in RANGED:
            if getattr(self, key) != ():
                _check_range(key, getattr(self, key), positive=False, table="model_ranges")


def model_ranges(raw: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """``[model_ranges]`` of a parsed TOML document (:class:`ModelRanges`) as
    ``{parameter: (lo, hi)}`` in the parameter's unit (the ones given).

    :raises ConfigError: an unknown key, a range that is not [lo, hi] with 0 <= lo <= hi.
    """
    table = raw.get("model_ranges") or {}
    if not isinstance(table, Mapping):
        raise ConfigError("[model_ranges] must be a table")
    mr = from_table(ModelRanges, table, "model_ranges")
    return {k: (float(getattr(mr, k)[0]), float(getattr(mr, k)[1])) for k in RANGED
            if getattr(mr, k) != ()}


def uncertainty_box(s: TuneSettings, fitted: Mapping[str, tuple[float, float]],
                    model: PlantParams, valve: ValveParams, latency: float) -> list[Side]:
    """The box's sides (:data:`BOX` order): ``[tune] <side>`` if given, else the fit's
    range (``fitted``, i.e. ``[model_ranges]``, relative to the nominal value) times
    ``[tune] drift_<side>``; without a fitted range the envelope of :data:`UNIDENTIFIED`
    and the drift (the module doc says why). The spool's side is one value on
    a static valve."""
    nominal: dict[str, float | None] = {
               "spool_frequency": None if valve.ideal else valve.natural_frequency_hz,
               "latency": latency, "mass": model.m, "leakage": model.Ct,
               "beta_e": model.beta_e}
    sides = []
    for name in BOX:
        given = getattr(s, name)
        if nominal[name] is None:
            sides.append(Side(name, 1.0, 1.0, "static valve"))
            continue
        if given != ():
            sides.append(Side(name, float(given[0]), float(given[1]), f"[tune] {name}"))
            continue
        key = FROM_FIT[name]
        value = nominal[name]
        assert value is not None
        dlo, dhi = getattr(s, f"drift_{name}")
        drift = f"drift x{dlo:g}-{dhi:g}"
        if key in fitted and value > 0:  # the fit times the drift
            flo, fhi = fitted[key][0] / value, fitted[key][1] / value
            sides.append(Side(name, max(flo, 0.0) * dlo, fhi * dhi,
                              f"fit x{flo:.4g}-{fhi:.4g}, {drift}"))
        elif key in fitted:  # a nominal latency of 0: the fit's range is absolute
            sides.append(Side(name, dlo, dhi, f"fit (nominal 0), {drift}"))
        else:  # a datasheet's spread holds the drift already: the two's envelope
            flo, fhi = UNIDENTIFIED[name]
            sides.append(Side(name, min(flo, dlo), max(fhi, dhi),
                              f"not identified x{flo:g}-{fhi:g}, {drift}: the envelope"))
    return sides


def corners(box: Sequence[Side], model: PlantParams, valve: ValveParams, latency: float,
            disturbance: DisturbanceParams) -> list[Corner]:
    """The nominal model first, then the vertices of the box (a side that is one value
    gives one), the hardest first: the slowest spool, the longest latency, the heaviest
    mass, the least leakage, the softest oil (the most phase lag, the least damping)."""
    out = [Corner("nominal", model, valve, latency, disturbance)]
    by = {side.name: side for side in box}
    hard_low = {"spool_frequency": True, "latency": False, "mass": False, "leakage": True,
                "beta_e": True}
    values = []
    for name in BOX:
        side = by[name]
        ends = sorted({side.lo, side.hi})
        values.append(ends if hard_low[name] else ends[::-1])
    for fw, fl, fm, fc, fb in itertools.product(*values):
        plant = dataclasses.replace(model, m=model.m * fm, Ct=model.Ct * fc,
                                    beta_e=model.beta_e * fb)
        v = valve if valve.ideal else dataclasses.replace(
            valve, natural_frequency_hz=valve.natural_frequency_hz * fw)
        name = (f"spool x{fw:.3g} latency x{fl:.3g} mass x{fm:.3g} leakage x{fc:.3g} "
                f"beta_e x{fb:.3g}")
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
        elif name in ABSOLUTE:  # and the start within it, whatever it is
            lo, hi = min(ABSOLUTE[name][0], value), max(ABSOLUTE[name][1], 2.0 * value)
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
