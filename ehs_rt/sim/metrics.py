"""Tracking metrics of Table 2/3: mean, median, RMS of e1 = x1 - x1d (true position) [m]."""

from __future__ import annotations

import numpy as np


def tracking_metrics(t: np.ndarray, e1: np.ndarray, settle: float = 3.0) -> dict[str, float]:
    """``{"mean", "median", "rms", "max_abs", "rms_after_3s"}`` of e1 [m] at times t [s].

    ``rms_after_3s`` covers t >= ``settle`` (3 s: after the AESO's gain transition).
    """
    late = e1[t >= settle]
    return {
        "mean": float(np.mean(e1)),
        "median": float(np.median(e1)),
        "rms": float(np.sqrt(np.mean(e1 * e1))),
        "max_abs": float(np.max(np.abs(e1))),
        "rms_after_3s": float(np.sqrt(np.mean(late * late))) if late.size else float("nan"),
    }


def limit_cycle_index(u: np.ndarray, u_max: float, t: np.ndarray | None = None,
                      after: float = 1.0) -> dict[str, float]:
    """Indicators of a +-u_max limit cycle in the command u [V] (one axis).

    ``saturated_fraction``: share of samples at the limit; ``du_rms``: RMS of the
    sample-to-sample change of u [V] (smooth tracking: well below 1 V; a 100+ Hz
    bang-bang limit cycle: several volts); with the sample times ``t`` [s] also
    ``du_rms_after_1s``: the RMS of u[k] - u[k-1] over t_k >= ``after`` (1 s: past the
    start-up transient), NaN if no sample is that late.
    """
    du = np.diff(u)
    out = {
        "saturated_fraction": float(np.mean(np.abs(u) >= u_max * (1.0 - 1e-9))),
        "du_rms": float(np.sqrt(np.mean(du * du))) if du.size else 0.0,
    }
    if t is not None:
        late = du[t[1:] >= after]
        out["du_rms_after_1s"] = float(np.sqrt(np.mean(late * late))) if late.size else float("nan")
    return out
