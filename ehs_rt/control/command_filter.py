"""First-order command filter (eq. 21), discretised exactly.

alpha_f' = -tau (alpha_f - alpha) with alpha held over a sample period T has the exact
solution alpha_f+ = alpha + (alpha_f - alpha) exp(-tau T). Explicit Euler instead has its
pole at 1 - tau T, which is -1 for tau = 2000 at 1 kHz (a 500 Hz oscillation).
The derivative the control law uses is the one consistent with that update,
(alpha_f+ - alpha_f) / T: the continuous formula tau (alpha - alpha_f) overestimates it
2.3x at 1 kHz and drives u into a limit cycle (docs/control.md, eq. 21).

The errors e2, e3 (eq. 22) take the filter output at mid-period, (alpha_f(t_k) +
alpha_f(t_k + T)) / 2: for a ramp the discrete filter then lags its input by 0.66 T,
close to the continuous 1/tau = 0.5 T, where alpha_f(t_k) alone lags 1.16 T. Measured
(paper gains, no latency): the 1 kHz loop's RMS is within 2 % (case 1) and 5 % (case 2) of
the 20 kHz loop's, against 3 % and 11 % with alpha_f(t_k). alpha_f(t_k + T) alone (lag
0.16 T) puts the paper's gains into a +-10 V limit cycle at 1 kHz: rejected.
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit


@njit
def filter_advance(alpha, alpha_f, decay, T):
    """One exact period of eq. (21). Returns (alpha_f at t+T, consistent alpha_f' over T).

    Units follow ``alpha`` (m/s for alpha1, m/s^2 for alpha2); ``decay`` = exp(-tau T)
    (precomputed, see :func:`filter_decay`), ``T`` in s.
    """
    alpha_f_next = alpha + (alpha_f - alpha) * decay  # (21), exact
    return alpha_f_next, (alpha_f_next - alpha_f) / T


def filter_decay(tau: float, T: float) -> float:
    """exp(-tau T): the exact per-period decay of eq. (21) (tau [1/s], T [s])."""
    return float(np.exp(-tau * T))
