"""The smooth gain schedule of the adaptive ESO (eq. 12).

Written with numpy functions only, so the same source serves scalars inside numba kernels
and whole ``(n_axes,)`` arrays in the pure-numpy step (through ``.py_func``).
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit


@njit
def sigma(t, delta1, delta2, delta3, Tc):
    """sigma_k(t) = delta1k tanh(delta2k (t - Tc)) + delta3k, dimensionless (eq. 12).

    ``t`` and ``Tc`` in s, ``delta2`` in 1/s. With the paper's values it rises smoothly
    from 1 to 3 around t = Tc = 2 s, so omega1 goes 50 -> 150 rad/s.
    """
    return delta1 * np.tanh(delta2 * (t - Tc)) + delta3  # (12)


def sigma_max(delta1: float, delta3: float) -> float:
    """Upper bound of sigma over all t (eq. 12; tanh < 1): delta1 + delta3."""
    return delta1 + delta3
