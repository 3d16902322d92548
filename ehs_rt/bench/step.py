"""``ehs-rt bench step``: microseconds per controller step, numba kernel and numpy path.

For 1, 8 and 64 axes on case-1 signals, three timings per path, median and p99 each:

- ``step``: ``Controller.step_in_place()`` on inputs already in the block: the step
  itself, the figure the targets are judged on (``median_us``, ``p99_us`` in the JSON);
- ``write+step``: the six input writes (``ctrl.y_in[0] = y`` ... for one axis, a scalar
  fill of each input row for more) plus ``step_in_place()``, timed together: the call the
  daemon makes with the in-place API;
- ``step(...)``: ``Controller.step(y, x3, x1d, x1d_dot, have_y, have_x3)`` with arrays,
  which copies them into the block (the call of the array API).

Each timing includes one ``perf_counter_ns`` pair (a fraction of a microsecond). A
calibration line gives what one ``np.add`` on one-element arrays costs during the same run:
the machine's load moves every figure, the numpy path's most.

Examples:
  ehs-rt bench step
  ehs-rt bench step --controller cftc --steps 20000 --json step.json
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehs_rt._jit import HAVE_NUMBA
from ehs_rt.axis.config import axis_config
from ehs_rt.config import ConfigError
from ehs_rt.control import make_controller

HELP = "us per controller step (median, p99) for 1, 8, 64 axes, numba and numpy paths"
AXES = (1, 8, 64)
WARM_UP = 200


def _stats(dt_ns: np.ndarray, key: str) -> dict[str, float]:
    us = dt_ns[WARM_UP:] * 1e-3
    return {f"{key}median_us": float(np.median(us)), f"{key}p99_us": float(np.percentile(us, 99))}


def time_steps(name: str, n_axes: int, backend: str, steps: int) -> dict[str, float]:
    """Median and p99 wall time [us] of ``steps`` steps, three ways (see the module doc):
    keys ``median_us``/``p99_us`` (step), ``write_step_*`` and ``call_*``."""
    axis = axis_config({})  # the default axis: Table 1, shipped gains, default valve
    ctrl = make_controller(name, n_axes=n_axes, model=axis.model, gains=axis.gains,
                           backend=backend, valve=axis.model_valve)
    t = np.arange(steps + WARM_UP) * 1e-3
    yk = 0.1 * np.sin(np.pi * t)
    vk = 0.1 * np.pi * np.cos(np.pi * t)
    y, x3, x1d, x1dd = (np.zeros(n_axes) for _ in range(4))
    have = np.ones(n_axes, dtype=np.bool_)
    bare, written, called = (np.empty(t.size) for _ in range(3))
    clock = time.perf_counter_ns
    step = ctrl.step_in_place
    ins = (ctrl.y_in, ctrl.x3_in, ctrl.x1d_in, ctrl.x1d_dot_in, ctrl.have_y_in, ctrl.have_x3_in)
    y_in, x3_in, x1d_in, x1dd_in, hy_in, hx_in = ins
    at = 0 if n_axes == 1 else slice(None)
    for k in range(t.size):  # the three ways interleaved: same load for each
        a, v = float(yk[k]), float(vk[k])
        y_in[at] = a
        x3_in[at] = 0.0
        x1d_in[at] = a
        x1dd_in[at] = v
        t0 = clock()
        step()
        t1 = clock()
        bare[k] = t1 - t0
        t0 = clock()
        y_in[at] = a
        x3_in[at] = 0.0
        x1d_in[at] = a
        x1dd_in[at] = v
        hy_in[at] = 1.0
        hx_in[at] = 1.0
        step()
        t1 = clock()
        written[k] = t1 - t0
        y[:] = a
        x1d[:] = a
        x1dd[:] = v
        t0 = clock()
        ctrl.step(y, x3, x1d, x1dd, have, have)
        t1 = clock()
        called[k] = t1 - t0
    return _stats(bare, "") | _stats(written, "write_step_") | _stats(called, "call_")


def np_add_us(n: int = 20000) -> float:
    """Median [us] of one ``np.add(a, b)`` on one-element arrays (the calibration; the same
    statement as ``python -m timeit -s "import numpy as np; a=np.zeros(1); b=np.zeros(1)"
    "np.add(a, b)"``)."""
    a, b = np.zeros(1), np.zeros(1)
    add = np.add
    clock = time.perf_counter_ns
    dt = np.empty(n // 10)
    for k in range(dt.size):
        t0 = clock()
        for _ in range(10):
            add(a, b)
        dt[k] = (clock() - t0) / 10
    return float(np.median(dt)) * 1e-3


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench step``'s flags; the defaults are theirs)."""

    controller: str = "cfvftc-adc"
    steps: int = 10000
    json: str | None = None


def run(opts: Options) -> int:
    if opts.steps < 100:
        raise ConfigError(f"--steps {opts.steps} is invalid; valid: >= 100")
    backends = ("numba", "numpy") if HAVE_NUMBA else ("numpy",)
    if not HAVE_NUMBA:
        print("numba is not available: timing the numpy path only")
    out: dict[str, dict] = {}
    print(f"controller {opts.controller}, {opts.steps} steps each (numpy: a fifth): us per step")
    print(f"{'':<11} {'step (target)':>17} {'write+step':>17} {'step(...)':>17}")
    print(f"{'path':<6} {'axes':>4} {'median':>8} {'p99':>8} {'median':>8} {'p99':>8} "
          f"{'median':>8} {'p99':>8}")
    cal = [np_add_us()]
    for backend in backends:
        out[backend] = {}
        for n in AXES:
            steps = opts.steps if backend == "numba" else max(100, opts.steps // 5)
            r = time_steps(opts.controller, n, backend, steps)
            out[backend][str(n)] = r
            print(f"{backend:<6} {n:>4} {r['median_us']:>8.2f} {r['p99_us']:>8.2f} "
                  f"{r['write_step_median_us']:>8.2f} {r['write_step_p99_us']:>8.2f} "
                  f"{r['call_median_us']:>8.2f} {r['call_p99_us']:>8.2f}")
    cal.append(np_add_us())
    out["calibration"] = {"np_add_us": [round(c, 3) for c in cal]}
    print(f"calibration: np.add(a, b) on one-element arrays {cal[0]:.2f} us before, "
          f"{cal[1]:.2f} us after (the issue's figures assumed ~0.5 us)")
    if opts.json:
        try:
            Path(opts.json).write_text(json.dumps(out, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {opts.json!r}: cannot write ({exc.strerror})") from None
    return 0
