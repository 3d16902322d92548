"""Virtual controls and the valve command of the command-filtered backstepping (eq. 26, 30, 34).

Pure arithmetic on numbers or ``(n_axes,)`` arrays (the numpy step calls ``.py_func``).
``Bm`` = B/m [1/s] (f1 = -Bm x2, eq. 6), ``theta1`` = 4 beta_e A^2 / (m Vt) [1/s^2]
(f3 = -theta1 x2).
"""

from __future__ import annotations

from ehs_rt._jit import njit


@njit
def alpha1_law(e1, x1d_dot, k1):
    """alpha1 = -k1 e1 + x1d' [m/s] (26)."""
    return -k1 * e1 + x1d_dot  # (26)


@njit
def alpha2_law(e1, e2, x2_hat, xe1_hat, alpha1_f_dot, k2, Bm):
    """alpha2 = -k2 e2 - f1(x2^) - xe1^ + alpha1f' - e1 [m/s^2] (30), f1(x2^) = -Bm x2^."""
    return -k2 * e2 + Bm * x2_hat - xe1_hat + alpha1_f_dot - e1  # (30)


@njit
def u_numerator(e2, e3, x2_hat, xe2_hat, alpha2_f_dot, k3, theta1):
    """f2 (ua + us) = -f3(x2^) - xe2^ + alpha2f' - e2 - k3 e3 [m/s^3] (34)."""
    return theta1 * x2_hat - xe2_hat + alpha2_f_dot - e2 - k3 * e3  # (34)
