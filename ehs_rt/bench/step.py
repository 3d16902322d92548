"""``ehs-rt bench step``: microseconds per controller step, numba kernel and numpy path.

Times ``Controller.step`` (the call the daemon makes: Python method + kernel) for 1, 8 and
64 axes on recorded case-1 signals; prints median and p99 per path and axis count.

Examples:
  ehs-rt bench step
  ehs-rt bench step --controller cftc --steps 20000 --json step.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ehs_rt._jit import HAVE_NUMBA
from ehs_rt.config import ConfigError
from ehs_rt.control import CONTROLLERS, make_controller

HELP = "us per controller step (median, p99) for 1, 8, 64 axes, numba and numpy paths"
AXES = (1, 8, 64)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=tuple(CONTROLLERS), default="cfvftc-adc")
    parser.add_argument("--steps", type=int, default=10000, help="timed steps per case (default 10000)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def time_steps(name: str, n_axes: int, backend: str, steps: int) -> dict[str, float]:
    """Median and p99 wall time [us] of ``steps`` calls of ``Controller.step``."""
    ctrl = make_controller(name, n_axes=n_axes, backend=backend)
    t = np.arange(steps + 200) * 1e-3
    yk = 0.1 * np.sin(np.pi * t)
    vk = 0.1 * np.pi * np.cos(np.pi * t)
    y, x3, x1d, x1dd = (np.zeros(n_axes) for _ in range(4))
    have = np.ones(n_axes, dtype=np.bool_)
    dt = np.empty(steps)
    clock = time.perf_counter_ns
    for k in range(t.size):
        y[:] = yk[k]
        x1d[:] = yk[k]
        x1dd[:] = vk[k]
        t0 = clock()
        ctrl.step(y, x3, x1d, x1dd, have, have)
        t1 = clock()
        if k >= 200:
            dt[k - 200] = (t1 - t0) * 1e-3
    return {"median_us": float(np.median(dt)), "p99_us": float(np.percentile(dt, 99))}


def run(args: argparse.Namespace) -> int:
    if args.steps < 100:
        raise ConfigError(f"--steps {args.steps} is invalid; valid: >= 100")
    backends = ("numba", "numpy") if HAVE_NUMBA else ("numpy",)
    if not HAVE_NUMBA:
        print("numba is not available: timing the numpy path only")
    out: dict[str, dict[str, dict[str, float]]] = {}
    print(f"controller {args.controller}, {args.steps} steps each: us per step")
    print(f"{'path':<6} {'axes':>4} {'median':>9} {'p99':>9}")
    for backend in backends:
        out[backend] = {}
        for n in AXES:
            steps = args.steps if backend == "numba" else max(100, args.steps // 5)
            r = time_steps(args.controller, n, backend, steps)
            out[backend][str(n)] = r
            print(f"{backend:<6} {n:>4} {r['median_us']:>9.2f} {r['p99_us']:>9.2f}")
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {args.json!r}: cannot write ({exc.strerror})") from None
    return 0
