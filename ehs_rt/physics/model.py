"""Model functions of eq. (5)-(6), scalar and numba-compiled, over one parameter row ``p``.

States: x1 = y [m], x2 = y' [m/s], x3 = A P_L / m [m/s^2]; input u [V].
``p`` is one row of the packed parameter array (see :mod:`ehs_rt.physics.params`).
The same functions serve the true plant and the controller's nominal model.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics.params import P_A, P_B, P_BETA, P_KT, P_M, P_PR, P_PS, P_VT


@njit
def s(u: float) -> float:
    """Valve-opening direction s(u) of eq. (2): +1 for u >= 0, -1 otherwise."""
    return 1.0 if u >= 0.0 else -1.0


@njit
def f1(x2: float, p: np.ndarray) -> float:
    """f1(x2) = -(B/m) x2, viscous friction acceleration [m/s^2] (eq. 6)."""
    return -p[P_B] / p[P_M] * x2


@njit
def f2(x3: float, su: float, p: np.ndarray) -> float:
    """f2(x3, u) = 4 beta_e kt A sqrt(Ps - Pr - s(u) P_L) / (m Vt) [m/s^3 per V] (eq. 6).

    ``su`` is s(u). The root's argument is clamped at 0 (a chamber at supply pressure
    delivers no flow), which keeps f2 finite when P_L is driven to the supply pressure.
    """
    pl = p[P_M] * x3 / p[P_A]
    dp = p[P_PS] - p[P_PR] - su * pl
    if dp < 0.0:
        dp = 0.0
    return 4.0 * p[P_BETA] * p[P_KT] * p[P_A] * math.sqrt(dp) / (p[P_M] * p[P_VT])


@njit
def f3(x2: float, p: np.ndarray) -> float:
    """f3(x2) = -theta1 x2, theta1 = 4 beta_e A^2 / (m Vt) [m/s^3] (eq. 6)."""
    return -4.0 * p[P_BETA] * p[P_A] * p[P_A] / (p[P_M] * p[P_VT]) * x2


@njit
def load_pressure(x3: float, p: np.ndarray) -> float:
    """P_L = m x3 / A [Pa]."""
    return p[P_M] * x3 / p[P_A]


@njit
def chamber_pressures(x3: float, p: np.ndarray) -> tuple[float, float]:
    """Chamber pressures (P_A, P_B) [Pa] of a symmetric cylinder with load pressure P_L.

    P_A + P_B = Ps + Pr (symmetric valve, matched chambers) and P_A - P_B = P_L, clamped
    to [Pr, Ps] (Assumption 3).
    """
    pl = load_pressure(x3, p)
    mid = 0.5 * (p[P_PS] + p[P_PR])
    pa = min(max(mid + 0.5 * pl, p[P_PR]), p[P_PS])
    pb = min(max(mid - 0.5 * pl, p[P_PR]), p[P_PS])
    return pa, pb


@njit
def x3_from_pressures(pa: float, pb: float, p: np.ndarray) -> float:
    """x3 = A (P_A - P_B) / m [m/s^2] from the chamber pressures [Pa] (the controller's input)."""
    return p[P_A] * (pa - pb) / p[P_M]
