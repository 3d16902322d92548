"""Filtering-error compensation xi1..xi3 (eq. 24, 28, 32).

Each xi_j' = -k_j xi_j + v_j is advanced with v_j held over the period by its exact
exponential solution, so the bookkeeping is stable for any k_j T. The control law (26, 30,
34) uses e_j; z_j = e_j - xi_j are the compensated errors of the stability proof, exposed
for diagnostics.
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit


@njit
def _decay(x, k, v, T):
    """Exact period of x' = -k x + v with v held: x e^{-kT} + v (1 - e^{-kT}) / k."""
    e = np.exp(-k * T)
    return x * e + v * (1.0 - e) / k


@njit
def xi_advance(xi1, xi2, xi3, alpha1, alpha1_f, alpha2, alpha2_f, k1, k2, k3, T):
    """Advance (xi1 [m], xi2 [m/s], xi3 [m/s^2]) one period T [s]; returns the new triple."""
    n1 = _decay(xi1, k1, (alpha1_f - alpha1) + xi2, T)  # (24)
    n2 = _decay(xi2, k2, (alpha2_f - alpha2) - xi1 + xi3, T)  # (28)
    n3 = _decay(xi3, k3, -xi2, T)  # (32)
    return n1, n2, n3
