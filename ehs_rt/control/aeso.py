"""Cascaded adaptive extended state observer (eq. 11, 13-15) and its stability check.

Third order, on the measured position y:
    x1^'  = x2^ + l11 (y - x1^)                      l11 = 2 w1        (13)
    x2^'  = x3 + f1(x2^) + xe1^ + l12 (y - x1^)      l12 = 2 w1^2
    xe1^' = l13 (y - x1^)                            l13 = w1^3
second order, on x3 = A P_L / m from the pressures, fed x2^ from the first (the cascade):
    x3^'  = f2(x3, u) u + f3(x2^) + xe2^ + l21 (x3 - x3^)    l21 = 2 w2   (15)
    xe2^' = l22 (x3 - x3^)                                   l22 = w2^2
with w_k(t) = omega0k sigma_k(t) (eq. 12); constant w gives the LESO of CFVFTC-DC.
Discretised by forward Euler over the sample period T (stable for w1 T < 1, w2 T < 2 with
these gain forms; :func:`check_observer_rate` refuses the rest).
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.config import ConfigError


@njit
def aeso_advance(x1h, x2h, xe1h, x3h, xe2h, ey, e3o, x3m, f2u, w1, w2, Bm, theta1, T):
    """One Euler period of eq. (11)/(13) and (14)/(15). Returns the five new estimates.

    ``ey`` = y - x1^ [m] and ``e3o`` = x3 - x3^ [m/s^2] are the innovations (0 when the
    sample is missing: pure prediction); ``x3m`` [m/s^2] the measured x3 (or x3^);
    ``f2u`` = f2(x3, u) u [m/s^3] of the command on the valve; ``w1``, ``w2`` [rad/s];
    ``Bm`` = B/m [1/s]; ``theta1`` [1/s^2]; ``T`` [s].
    """
    n_x1h = x1h + T * (x2h + 2.0 * w1 * ey)  # (11), l11 = 2 w1
    n_x2h = x2h + T * (x3m - Bm * x2h + xe1h + 2.0 * w1 * w1 * ey)  # (11), l12 = 2 w1^2
    n_xe1h = xe1h + T * (w1 * w1 * w1 * ey)  # (11), l13 = w1^3
    n_x3h = x3h + T * (f2u - theta1 * x2h + xe2h + 2.0 * w2 * e3o)  # (14), l21 = 2 w2
    n_xe2h = xe2h + T * (w2 * w2 * e3o)  # (14), l22 = w2^2
    return n_x1h, n_x2h, n_xe1h, n_x3h, n_xe2h


def observer_spectral_radius(w1: float, w2: float, Bm: float, T: float) -> tuple[float, float]:
    """Spectral radii of the Euler-discretised error dynamics of both observers at w1, w2."""
    a3 = np.array([[-2.0 * w1, 1.0, 0.0], [-2.0 * w1**2, -Bm, 1.0], [-w1**3, 0.0, 0.0]])
    a2 = np.array([[-2.0 * w2, 1.0], [-w2**2, 0.0]])
    r3 = max(abs(np.linalg.eigvals(np.eye(3) + T * a3)))
    r2 = max(abs(np.linalg.eigvals(np.eye(2) + T * a2)))
    return float(r3), float(r2)


def check_observer_rate(w1_max: float, w2_max: float, Bm: float, T: float,
                        names: tuple[str, str]) -> None:
    """Refuse a sample period at which the discrete observer is unstable.

    :param names: how the user set w1 and w2 (e.g. ``("omega01 sigma1", "omega02 sigma2")``).
    :raises ConfigError: naming the bandwidth, the rate and the valid rates.
    """
    r3, r2 = observer_spectral_radius(w1_max, w2_max, Bm, T)
    rate = 1.0 / T
    if r3 >= 1.0:
        raise ConfigError(
            f"[controller] observer bandwidth w1 = {names[0]} = {w1_max:g} rad/s at rate "
            f"{rate:g} Hz gives w1*T = {w1_max * T:.3g}: the discrete third-order observer is "
            f"unstable; valid: w1*T < 1, i.e. rate > {w1_max:g} Hz (or a smaller omega)")
    if r2 >= 1.0:
        raise ConfigError(
            f"[controller] observer bandwidth w2 = {names[1]} = {w2_max:g} rad/s at rate "
            f"{rate:g} Hz gives w2*T = {w2_max * T:.3g}: the discrete second-order observer is "
            f"unstable; valid: w2*T < 2, i.e. rate > {w2_max / 2:g} Hz (or a smaller omega)")
