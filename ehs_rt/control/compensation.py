"""Filtering-error compensation xi1..xi3 (eq. 24, 28, 32).

Each xi_j' = -k_j xi_j + v_j is advanced with v_j held over the period by its exact
exponential solution, so the bookkeeping is stable for any k_j T. The control law (26, 30,
34) uses e_j; z_j = e_j - xi_j are the compensated errors of the stability proof, exposed
for diagnostics.
"""

from __future__ import annotations

from ehs_rt._jit import njit


@njit
def xi_advance(xi1, xi2, xi3, alpha1, alpha1_f, alpha2, alpha2_f, k1, k2, k3, E1, E2, E3):
    """Advance (xi1 [m], xi2 [m/s], xi3 [m/s^2]) one period; returns the new triple.

    ``Ej`` = exp(-kj T), precomputed: x' = -k x + v over T gives x E + v (1 - E) / k.
    """
    v1 = (alpha1_f - alpha1) + xi2
    v2 = (alpha2_f - alpha2) - xi1 + xi3
    v3 = -xi2
    n1 = xi1 * E1 + v1 * (1.0 - E1) / k1  # (24)
    n2 = xi2 * E2 + v2 * (1.0 - E2) / k2  # (28)
    n3 = xi3 * E3 + v3 * (1.0 - E3) / k3  # (32)
    return n1, n2, n3
