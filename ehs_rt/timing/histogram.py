"""Fixed-bin latency histograms, O(1) and allocation-free per sample.

:class:`Histogram` counts samples (microseconds) in fixed bins: linear bins of ``bin_us``
from 0 to ``linear_hi_us``, then geometric bins, each ``rel`` (default 0.5 %) wider than
the one before, up to ``hi_us``, plus one overflow bin; it keeps the exact count, min, max
and mean. (Fine resolution where the loop lives, a long tail that still has bins: a
stalled machine's 20 ms wake-ups are measured, not lost in an overflow.) With
``linear_hi_us = hi_us`` (the default) the bins are all linear.

A percentile is read from the cumulative counts and reported as the upper edge of the
bin that holds it (capped at the exact max), so it is never below the exact sample
percentile and at most one bin above it; in the overflow bin it is the exact maximum.
Negative samples (a clock that stepped) are counted in bin 0; NaN samples in the overflow
bin (they count, but stay out of min, max and mean, which is then over the finite ones).

For a compiled caller that counts into its own arrays (the emulator's work per SYNC):
:func:`add_sample` on a ``(nbins + 1,)`` count row, its :func:`bin_edges` and an
accumulator row of ``N_ACC`` floats, which ``Histogram(..., counts=, acc=)`` then reads.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ehs_rt._jit import njit

#: percentiles reported by ``as_dict`` (key -> percentile)
PERCENTILES = {"p50": 50.0, "p99": 99.0, "p999": 99.9}

# columns of a histogram's accumulator row
_A_COUNT, _A_SUM, _A_MIN, _A_MAX = 0, 1, 2, 3
_A_INVBIN, _A_NLIN, _A_LINHI, _A_INVLOGR, _A_NBINS, _A_NAN = 4, 5, 6, 7, 8, 9
N_ACC = 10


@njit
def add_sample(counts: np.ndarray, edges: np.ndarray, acc: np.ndarray, x: float) -> None:
    """One sample into one histogram: counts (>= nbins + 1), edges (>= nbins + 1), acc."""
    nb = int(acc[8])
    if x != x:  # NaN: counted (in the overflow bin), kept out of min/max/mean
        counts[nb] += 1
        acc[0] += 1.0
        acc[9] += 1.0
        return
    if x >= edges[nb]:
        i = nb  # overflow
    elif x <= 0.0:
        i = 0
    else:
        if x < acc[6]:  # linear part
            i = int(x * acc[4])
        else:  # geometric part: O(1) by the logarithm
            i = int(acc[5]) + int(math.log(x / acc[6]) * acc[7])
        if i >= nb:
            i = nb - 1
        # the edges are authoritative: correct the rounding of the index by one bin
        if x < edges[i]:
            i -= 1
        elif x >= edges[i + 1]:
            i += 1
    counts[i] += 1
    acc[0] += 1.0
    acc[1] += x
    if x < acc[2]:
        acc[2] = x
    if x > acc[3]:
        acc[3] = x


def _n_linear(hi_us: float, bin_us: float, linear_hi_us: float | None) -> int:
    lin_hi = hi_us if linear_hi_us is None else min(max(linear_hi_us, bin_us), hi_us)
    return int(math.ceil(lin_hi / bin_us - 1e-9))


def bin_edges(hi_us: float, bin_us: float, linear_hi_us: float | None = None,
              rel: float = 0.005) -> np.ndarray:
    """The bin edges [us] of a histogram (``nbins + 1`` values from 0 to >= hi_us)."""
    if not (bin_us > 0 and hi_us > bin_us and rel > 0):
        raise ValueError(f"Histogram needs 0 < bin_us < hi_us and rel > 0, got "
                         f"bin_us={bin_us}, hi_us={hi_us}, rel={rel}")
    lin = np.arange(_n_linear(hi_us, bin_us, linear_hi_us) + 1) * bin_us
    if lin[-1] >= hi_us:
        return lin
    ngeo = int(math.ceil(math.log(hi_us / lin[-1]) / math.log1p(rel) - 1e-9))
    return np.concatenate([lin, lin[-1] * (1.0 + rel) ** np.arange(1, ngeo + 1)])


class Histogram:
    """Fixed bins (linear, then optionally geometric) from 0 to ``hi_us`` plus overflow.

    ``add`` is O(1) and allocates nothing (a numba kernel over preallocated arrays);
    reading percentiles costs one cumulative sum over the bins up to the maximum's.
    ``counts``, ``edges`` and ``acc`` may be views into larger arrays, as in
    :class:`LoopStats`, whose one kernel call per cycle feeds five histograms.
    """

    def __init__(self, hi_us: float = 20_000.0, bin_us: float = 1.0,
                 linear_hi_us: float | None = None, rel: float = 0.005, *,
                 counts: np.ndarray | None = None, edges: np.ndarray | None = None,
                 acc: np.ndarray | None = None) -> None:
        e = bin_edges(hi_us, bin_us, linear_hi_us, rel)
        self.bin_us = float(bin_us)
        self.nbins = len(e) - 1
        self.nlin = _n_linear(hi_us, bin_us, linear_hi_us)
        self.linear_hi_us = float(e[self.nlin])
        self.hi_us = float(e[-1])
        self.rel = float(rel)
        self.counts = np.zeros(self.nbins + 1, np.int64) if counts is None else counts
        self.bin_edges = np.zeros(self.nbins + 1) if edges is None else edges
        self.acc = np.zeros(N_ACC) if acc is None else acc
        if (self.counts.shape[0] < self.nbins + 1 or self.bin_edges.shape[0] < self.nbins + 1
                or self.acc.shape != (N_ACC,)):
            raise ValueError("Histogram storage is too small")
        self.bin_edges[: self.nbins + 1] = e
        self._cum = np.zeros(self.nbins + 1, np.int64)  # scratch for percentiles
        self.reset()

    def reset(self) -> None:
        """Forget all samples (keeps the storage)."""
        self.counts[: self.nbins + 1] = 0
        self.acc[:] = (0.0, 0.0, math.inf, -math.inf, 1.0 / self.bin_us, self.nlin,
                       self.linear_hi_us, 1.0 / math.log1p(self.rel), self.nbins, 0.0)

    def add(self, x_us: float) -> None:
        """Count one sample [us]. O(1), no allocation."""
        add_sample(self.counts, self.bin_edges, self.acc, x_us)

    def add_many(self, xs_us: np.ndarray) -> None:
        """Count an array of samples (vectorised; for offline use, not the loop)."""
        xs = np.asarray(xs_us, dtype=float).ravel()
        if xs.size == 0:
            return
        e = self.bin_edges[: self.nbins + 1]
        idx = np.clip(np.searchsorted(e, xs, side="right") - 1, 0, self.nbins)
        self.counts[: self.nbins + 1] += np.bincount(idx, minlength=self.nbins + 1)
        self.acc[_A_COUNT] += xs.size
        nan = np.isnan(xs)
        self.acc[_A_NAN] += int(nan.sum())
        ok = xs[~nan]
        if ok.size:
            self.acc[_A_SUM] += ok.sum()
            self.acc[_A_MIN] = min(self.acc[_A_MIN], ok.min())
            self.acc[_A_MAX] = max(self.acc[_A_MAX], ok.max())

    def bin_of(self, x_us: float) -> int:
        """Index of the bin that holds ``x_us`` (``nbins`` = overflow)."""
        e = self.bin_edges[: self.nbins + 1]
        return min(max(int(np.searchsorted(e, x_us, side="right")) - 1, 0), self.nbins)

    @property
    def count(self) -> int:
        return int(self.acc[_A_COUNT])

    @property
    def min(self) -> float:
        """Exact minimum [us] (NaN without finite samples)."""
        return float(self.acc[_A_MIN]) if self.count > self.nan_count else math.nan

    @property
    def max(self) -> float:
        """Exact maximum [us] (NaN without finite samples)."""
        return float(self.acc[_A_MAX]) if self.count > self.nan_count else math.nan

    @property
    def mean(self) -> float:
        """Exact mean [us] (NaN without samples)."""
        n = self.count - int(self.acc[_A_NAN])
        return float(self.acc[_A_SUM]) / n if n else math.nan

    @property
    def nan_count(self) -> int:
        """NaN samples (counted in :attr:`count` and the overflow bin)."""
        return int(self.acc[_A_NAN])

    @property
    def overflow(self) -> int:
        """Samples at or above ``hi_us``."""
        return int(self.counts[self.nbins])

    def percentiles(self, qs: tuple[float, ...] | list[float]) -> list[float]:
        """Percentiles [us] for ``qs`` in 0..100 (one cumulative sum for all of them).

        Each is the upper edge of the bin holding the sample of rank ceil(q/100 n)
        (rank 1 = the smallest), capped at the exact maximum: within one bin above the exact
        sample percentile. NaN without samples.
        """
        n = self.count
        if n == 0:
            return [math.nan for _ in qs]
        mx = self.max
        top = self.bin_of(mx)
        cum = np.cumsum(self.counts[: top + 1], out=self._cum[: top + 1])
        out = []
        for q in qs:
            rank = max(1, int(math.ceil(q / 100.0 * n - 1e-9)))
            i = int(np.searchsorted(cum, rank, side="left"))
            if i >= self.nbins:
                out.append(mx)
            else:
                out.append(min(float(self.bin_edges[i + 1]), mx))
        return out

    def percentile(self, q: float) -> float:
        """One percentile [us], see :meth:`percentiles`."""
        return self.percentiles((q,))[0]

    def edges(self) -> np.ndarray:
        """Bin edges [us] of the regular bins (``nbins + 1`` values, 0 .. hi_us)."""
        return self.bin_edges[: self.nbins + 1].copy()

    def summary(self) -> dict[str, Any]:
        """count, min, mean, p50, p99, p999, max, overflow (JSON-able; None for NaN)."""
        ps = self.percentiles(tuple(PERCENTILES.values()))
        d: dict[str, Any] = {"count": self.count, "min": self.min, "mean": self.mean}
        d.update(zip(PERCENTILES, ps))
        d["max"] = self.max
        d["overflow"] = self.overflow
        d["bin_us"] = self.bin_us
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}
