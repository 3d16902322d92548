"""``ehs-rt bench sim``: simulations per second of the batched offline simulation.

Each simulation is a 20 s paper case-1 run at 1 kHz (20000 periods: controller step,
valve and RK4 plant, 0.5 ms latency) of one gain set on one plant, as ``ehs-rt tune``
runs them: ``--candidates`` gain sets (the default axis's gains, k1 spread by +-20 %) on
``--corners`` plants (mass 1.0 .. 1.2x) in one batch (:mod:`ehs_rt.sim.batch`), its
kernel calls split over ``--threads`` threads (the kernel releases the GIL). For
comparison, one ``simulate()`` of the same run through the single-axis loop is timed too.
The machine's load moves every figure: the line says the load average.

Examples:
  ehs-rt bench sim
  ehs-rt bench sim --candidates 64 --threads 2 --json sim.json
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass

import numpy as np

from ehs_rt.axis.config import axis_config
from ehs_rt.commission.axisfile import write_json
from ehs_rt.config import ConfigError
from ehs_rt.sim import simulate
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.sim.tracking import Tracking

HELP = "batched offline simulation: sims/s of 20 s case-1 runs at 1 kHz"
LATENCY_S = 0.5e-3


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench sim``'s flags; the defaults are theirs)."""

    candidates: int = 32
    corners: int = 2
    threads: int = 2
    substep_us: float = 500.0
    json: str | None = None


def run(opts: Options) -> int:
    for name in ("candidates", "corners", "threads"):
        v = getattr(opts, name)
        if not 1 <= v <= 4096:
            raise ConfigError(f"--{name} {v!r} is invalid; valid: 1 to 4096")
    if not 1.0 <= opts.substep_us <= 1000.0:
        raise ConfigError(f"--substep-us {opts.substep_us!r} is invalid; valid: 1 to 1000 us")
    axis = axis_config({})
    corners = [Corner(f"mass x{f:g}", dataclasses.replace(axis.plant, m=axis.plant.m * f),
                      axis.valve, LATENCY_S, axis.disturbance)
               for f in np.linspace(1.0, 1.2, opts.corners)]
    batch = BatchSim("cfvftc-adc", axis.model, axis.model_valve, corners,
                     Tracking(case=1), max_substep=opts.substep_us * 1e-6)
    gains = [dataclasses.replace(axis.gains, k1=axis.gains.k1 * f)
             for f in np.linspace(0.8, 1.2, opts.candidates)]
    batch.run(gains[:1])  # load (or compile) the kernel
    t0 = time.perf_counter()
    res = batch.run(gains, threads=opts.threads)
    wall = time.perf_counter() - t0
    single = simulate("cfvftc-adc", case=1, latency=LATENCY_S, config=axis)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    out = {"sims": res.sims, "seconds": wall, "sims_per_s": res.sims / wall,
           "ms_per_sim_per_thread": 1e3 * wall * opts.threads / res.sims,
           "threads": opts.threads, "candidates": opts.candidates, "corners": opts.corners,
           "substep_us": opts.substep_us,
           "single_loop_s": single.loop_s, "single_sims_per_s": 1.0 / single.loop_s,
           "load_average_1min": load}
    print(f"batched sim: {res.sims} runs of 20 s case 1 at 1 kHz ({opts.candidates} gain sets x "
          f"{opts.corners} plants, RK4 sub-steps <= {opts.substep_us:g} us) in {wall:.2f} s on "
          f"{opts.threads} thread(s): "
          f"{out['sims_per_s']:.1f} sims/s ({out['ms_per_sim_per_thread']:.1f} ms a run per thread)")
    print(f"one run through the single-axis loop (simulate): {single.loop_s * 1e3:.1f} ms "
          f"({out['single_sims_per_s']:.1f} sims/s); load average {load:.2f}")
    if opts.json:
        write_json(opts.json, out)
    return 0
