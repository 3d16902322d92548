"""The search behind ``SPOOL_DESIGNS`` (ehs_rt/control/gains.py), reproducible.

A seeded local search over one design (the keys of a ``SPOOL_DESIGNS`` row: random steps
on the log of each key, one batch of candidates around the current best per iteration),
scored by the batched simulator (``ehs_rt.sim.batch``) at the default 150 Hz, zeta 0.7
nominal valve, 1 kHz and the bus latency ``--latency-us`` (default 400), on a sensor of
``--noise-um`` um RMS white position noise with the default sensor's rest (10 kPa RMS per
pressure, the DBC's LSBs, the paper's signal, seed 0):

- objective: the mean over cases 1 and 2 of the nominal axis's RMS of e1 [m] (an
  infeasible design scores 1 + its violation: the relative excess of each corner's command
  noise and RMS ratio over their limits, 1 per corner that saturated or diverged, so a
  search started infeasible walks into the feasible set);
- constraint (every corner below, both cases): ran to the end, finite, no saturation after
  0.5 s, ``du_rms_after_1s`` <= ``--du-max`` [V]; each grid corner's RMS within
  ``--ratio`` x the nominal's, each faster valve's within ``--faster-ratio`` x.

The corners: tests/test_sim_valve.py's robustness grid (true spool 105 / 195 Hz, zeta 0.5 /
0.9, latency 0.2 / 0.8 ms, mass +20 %, leakage x3, d1 x2, all at once slow and fast) and
true spools of 210, 300, 1000, 5000 Hz. ``--nominal-iterations`` first search the nominal
axis alone (cheap, and the constraint on it only), then ``--iterations`` search the whole
set. A candidate is accepted when it is feasible and better; the step shrinks by
``--shrink`` after an iteration without one (floor 0.01). Same arguments, same design:
the candidates come from ``--seed``, and the simulation is deterministic.

Prints progress per iteration (to stderr) and the design found as a ``SPOOL_DESIGNS`` row
(stdout), with its figures. Ctrl-C stops the search and prints the best design so far.

    python tools/design_search.py --noise-um 1 --start 5e-7 --du-max 0.10 --iterations 30
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from ehs_rt.control.gains import SPOOL_DESIGNS, SPOOL_LATENCY, spool_gains
from ehs_rt.physics import PlantParams
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.sim.robustness import GRID, faster_corner, grid_corner
from ehs_rt.sim.tracking import Tracking

#: the true spools faster than the nominal 150 Hz the search checks [Hz] (the robustness
#: grid's FASTER_HZ without 250 Hz, which the tests check)
FASTER_HZ = (210.0, 300.0, 1000.0, 5000.0)
CASES = (1, 2)
#: candidates per iteration
BATCH = 12


def corners(latency: float, full: bool) -> tuple[list[Corner], int]:
    """The nominal corner first, then (``full``) the grid, then the faster valves; and the
    index of the first faster valve."""
    out = [Corner("nominal", PlantParams(), ValveParams(), latency)]
    if full:
        out += [grid_corner(name, latency) for name in GRID]
    first_faster = len(out)
    if full:
        out += [faster_corner(f, latency) for f in FASTER_HZ]
    return out, first_faster


class Scorer:
    """Scores designs on one corner set, both cases."""

    def __init__(self, sensors: SensorParams, latency: float, full: bool, args) -> None:
        self.latency = latency
        self.args = args
        cs, self.first_faster = corners(latency, full)
        self.sims = [BatchSim("cfvftc-adc", PlantParams(), ValveParams(), cs,
                              Tracking(case=c, sensors=sensors)) for c in CASES]

    def score(self, designs: list[dict[str, float]]) -> tuple[np.ndarray, list[str]]:
        """(objective [m] per design, inf when infeasible; the worst figure of each)."""
        a = self.args
        gains = [spool_gains(d, ValveParams(), self.latency) for d in designs]
        obj = np.zeros(len(designs))
        worst = [""] * len(designs)
        for sim in self.sims:
            r = sim.run(gains, stop_dead=True, threads=a.threads, du_max=a.du_max)
            nom = r.rms[:, :1]
            ratio = r.rms / nom
            limit = np.full(ratio.shape[1], a.ratio)
            limit[0] = math.inf
            limit[self.first_faster:] = a.faster_ratio
            # violation: 1 per corner that saturated, diverged or stopped dead, else the
            # relative excess of its command noise and of its RMS ratio
            broken = ~(r.completed & r.finite & (r.saturated_after == 0.0))
            excess = (np.maximum(r.du_rms_after_1s / a.du_max - 1.0, 0.0)
                      + np.maximum(ratio / limit - 1.0, 0.0))
            viol = np.where(broken | ~np.isfinite(excess), 1.0, excess).sum(axis=1)
            for b in range(len(designs)):
                if not r.feasible[b]:
                    obj[b] = math.inf
                elif viol[b] > 0 or obj[b] >= 1.0:
                    obj[b] = max(obj[b], 1.0) + viol[b]
                else:
                    obj[b] += r.rms[b, 0] / len(self.sims)
                if np.all(np.isfinite(r.du_rms_after_1s[b])):
                    worst[b] = (f"du {np.max(r.du_rms_after_1s[b]):.3f} V, "
                                f"ratio {np.nanmax(ratio[b]):.2f}")
        return obj, worst


def perturb(rng: np.random.Generator, d: dict[str, float], step: float) -> dict[str, float]:
    """``d`` with every key moved by a random log-normal factor of width ``step`` (the
    fixed keys kept); delta11 and spool_model_scale kept in their valid range."""
    out = {}
    for k, v in d.items():
        if k == "tau3":
            out[k] = v          # the searched designs share tau3 (interpolated across)
            continue
        out[k] = v * math.exp(step * rng.standard_normal())
    out["spool_model_scale"] = min(out["spool_model_scale"], 1.9)
    return out


def search(scorer: Scorer, start: dict[str, float], iterations: int, rng: np.random.Generator,
           step: float, label: str) -> tuple[dict[str, float], float, float]:
    a = scorer.args
    best = dict(start)
    best_obj, worst = scorer.score([best])
    best_obj = float(best_obj[0])
    print(f"[{label}] start: {best_obj:.4e} m ({worst[0]})", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        for it in range(iterations):
            cands = [perturb(rng, best, step) for _ in range(BATCH)]
            obj, worst = scorer.score(cands)
            j = int(np.argmin(obj))
            if obj[j] < best_obj:
                best, best_obj = cands[j], float(obj[j])
            else:
                step = max(step * a.shrink, 0.01)
            print(f"[{label}] {it + 1}/{iterations} best {best_obj:.4e} m, step {step:.3f}, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"[{label}] interrupted: the best so far", file=sys.stderr)
        raise _Stopped(best, best_obj, step) from None
    return best, best_obj, step


class _Stopped(Exception):
    def __init__(self, best: dict[str, float], obj: float, step: float) -> None:
        super().__init__("interrupted")
        self.best, self.obj, self.step = best, obj, step


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0 or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example: python tools/design_search.py --noise-um 1 "
                                       "--start 5e-7 --du-max 0.10 --iterations 30")
    p.add_argument("--noise-um", type=float, required=True,
                   help="white position noise RMS of the sensor [um]")
    p.add_argument("--start", type=float, default=5e-7,
                   help="the SPOOL_DESIGNS key [m] to start from (default 5e-7)")
    p.add_argument("--latency-us", type=float, default=SPOOL_LATENCY * 1e6)
    p.add_argument("--du-max", type=_positive, default=0.05, help="[V], default 0.05")
    p.add_argument("--ratio", type=_positive, default=2.4,
                   help="grid corners' RMS within this x nominal (default 2.4)")
    p.add_argument("--faster-ratio", type=_positive, default=1.4,
                   help="faster valves' RMS within this x nominal (default 1.4)")
    p.add_argument("--nominal-iterations", type=int, default=0)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--step", type=_positive, default=0.1, help="initial log step (0.1)")
    p.add_argument("--shrink", type=_positive, default=0.8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    if a.start not in SPOOL_DESIGNS:
        print(f"design_search: --start {a.start!r} is not a SPOOL_DESIGNS key; valid: "
              + ", ".join(f"{k:g}" for k in SPOOL_DESIGNS), file=sys.stderr)
        return 2
    if a.noise_um < 0:
        print(f"design_search: --noise-um {a.noise_um!r} must be >= 0", file=sys.stderr)
        return 2
    sensors = SensorParams(position_noise_m=a.noise_um * 1e-6)
    latency = a.latency_us * 1e-6
    rng = np.random.default_rng(a.seed)
    d, step, obj = dict(SPOOL_DESIGNS[a.start]), a.step, math.inf
    t0 = time.perf_counter()
    try:
        if a.nominal_iterations:
            d, obj, step = search(Scorer(sensors, latency, False, a), d, a.nominal_iterations,
                                  rng, step, "nominal")
        if a.iterations:
            d, obj, step = search(Scorer(sensors, latency, True, a), d, a.iterations, rng,
                                  step, "all corners")
    except _Stopped as s:
        d, obj = s.best, s.obj
    row = ", ".join(f'"{k}": {v:.4g}' for k, v in d.items())
    print(f"# {a.noise_um:g} um, mean nominal e1 RMS {obj:.4e} m "
          f"({time.perf_counter() - t0:.0f} s)")
    print(f"{a.noise_um * 1e-6:g}: {{{row}}},")
    return 0 if math.isfinite(obj) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
