"""The paper's position-sensor noise signals (section 4), added to the measured y [m].

Deterministic functions of time, as in the paper's Simulink model; the emulator's LVDT
node and the offline simulation use the same ones.
"""

from __future__ import annotations

import math

from ehs_rt._jit import njit


@njit
def paper_noise_value(case: int, t: float) -> float:
    """:func:`paper_noise` for numba kernels: NaN for a case other than 1 or 2."""
    if case == 1:
        return 1e-6 * math.atan(math.sin(math.pi * t)) * (1.0 - math.exp(-0.5 * t)) / 0.7854
    if case == 2:
        return 1e-7 * math.sin(5.0 * math.pi * t) * (1.0 - math.exp(-2.0 * t))
    return math.nan


def paper_noise(case: int, t: float) -> float:
    """Position noise [m] of the paper's case 1 or case 2 at time ``t`` [s]."""
    if case not in (1, 2):
        raise ValueError(f"noise case must be 1 or 2, got {case!r}")
    return paper_noise_value.py_func(case, t)
