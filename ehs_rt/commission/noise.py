"""The sensors' white noise from a recording: the position's and the pressures' RMS.

While the axis is held (the experiment's settle phase, ``[identify] settle_s``), a sample
is a slow motion (a leaky axis under load drifts centimetres while its hold loop takes
it up) plus the sensor's white noise and its quantisation. The third difference d_k =
x_{k+2} - 3 x_{k+1} + 3 x_k - x_{k-1} removes the motion up to its acceleration (what is
left is of order its jerk x T^3, under a nanometre; the second difference would leave
the acceleration x T^2, 0.15 um on examples/rig.toml) and keeps 20 sigma^2 of variance
from white noise of RMS sigma; the quantisation's LSB^2 / 12 is taken off. The load
pressure P_A - P_B carries both transducers' noise (2 sigma_p^2): the estimate is that of
one transducer.

The 95 % interval: the d_k are correlated (a moving average of order 3, lag correlations
-15/20, 6/20, -1/20), so the mean of d_k^2 over n samples has a relative variance of
(2 / n) (1 + 2 (0.75^2 + 0.3^2 + 0.05^2)) = 4.62 / n, and sigma (its square root) half
of that relative spread (+-9.4 % over 500 samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehs_rt.commission.fit import Z95
from ehs_rt.commission.recording import Samples

#: relative variance x n of the mean of squared third differences of white noise
MA3_VARIANCE = 2.0 * (1.0 + 2.0 * (0.75 ** 2 + 0.3 ** 2 + 0.05 ** 2))
#: fewest samples in the window
MIN_SAMPLES = 50


@dataclass(frozen=True)
class NoiseEstimate:
    """RMS of the white noise [m] / [Pa] and their 95 % half-intervals, from ``samples``
    periods of the window."""

    position_m: float
    position_ci95: float
    pressure_pa: float
    pressure_ci95: float
    samples: int


def white_rms(x: np.ndarray, lsb: float = 0.0) -> tuple[float, float]:
    """The white noise's RMS in ``x`` (slow motion removed by the third difference, the
    quantisation ``lsb`` taken off) and its 95 % half-interval."""
    d = x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]
    n = d.size
    var = float(np.mean(d * d)) / 20.0 - lsb * lsb / 12.0
    sigma = math.sqrt(max(var, 0.0))
    return sigma, sigma * Z95 * 0.5 * math.sqrt(MA3_VARIANCE / max(n, 1))


def estimate_noise(smp: Samples, window_s: float, position_lsb_m: float = 0.0,
                   pressure_lsb_pa: float = 0.0) -> NoiseEstimate | None:
    """The noise over the first ``window_s`` of ``smp`` (where the axis is held); None when
    the window has fewer than :data:`MIN_SAMPLES` fresh samples."""
    n = min(int(round(window_s / smp.T)), smp.n)
    ok = smp.ok[:n] > 0
    if n < MIN_SAMPLES or not ok.all():
        # a stale sample repeats the last one: only a run of fresh ones tells the noise
        run = np.flatnonzero(~ok)
        n = int(run[0]) if run.size else n
    if n < MIN_SAMPLES:
        return None
    y, ey = white_rms(smp.y[:n], position_lsb_m)
    pl, epl = white_rms(smp.pl[:n], math.sqrt(2.0) * pressure_lsb_pa)
    return NoiseEstimate(y, ey, pl / math.sqrt(2.0), epl / math.sqrt(2.0), n)
