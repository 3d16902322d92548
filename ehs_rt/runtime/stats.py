"""Loop statistics, O(1) and allocation-free per cycle: fixed-bin histograms and overruns.

:class:`Histogram` counts samples (microseconds) in fixed linear bins ``[i b, (i+1) b)``
from 0 to ``hi_us`` plus one overflow bin, and keeps the exact count, min, max and mean.
A percentile is read from the cumulative counts and reported as the upper edge of the bin
that holds it, so it is never below the exact sample percentile and at most one bin
(``bin_us``) above it; when it falls in the overflow bin the exact maximum is reported.
Negative samples (a clock that stepped) are counted in bin 0.

:class:`LoopStats` holds one histogram per timing series of the control loop:

==============  ==========================================================================
series          meaning (all in microseconds)
==============  ==========================================================================
wake_late_us    wake-up time minus the cycle's absolute deadline t_k (>= 0)
rx_wait_us      time spent waiting for the cycle's sensor frames after SYNC was sent
compute_us      validation + control step (the work between the last frame and the command)
s2c_us          SYNC send to Valve_Command send: the delay the control law must tolerate
cycle_us        the cycle's whole busy time, wake-up to the end of its work (the slack to
                the period T is what protects the next deadline)
==============  ==========================================================================

and the overrun record: overrun events, deadlines missed, the longest run of consecutive
missed deadlines, and the cycle index and time of the last overrun.

Example::

    stats = LoopStats(period_s=1e-3)
    stats.record_cycle(0.4, 210.0, 35.0, 260.0, 280.0)
    stats.record_overrun(cycle_index=1234, t_s=1.234, missed_cycles=2)
    print(stats.summary_line())
    json.dump(stats.as_dict(), fh)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ehs_rt._jit import njit

#: the loop's timing series, in the order of :meth:`LoopStats.record_cycle`'s arguments
SERIES = ("wake_late_us", "rx_wait_us", "compute_us", "s2c_us", "cycle_us")
#: percentiles reported by ``as_dict`` (key -> percentile)
PERCENTILES = {"p50": 50.0, "p99": 99.0, "p999": 99.9}

# columns of a histogram's accumulator row
_A_COUNT, _A_SUM, _A_MIN, _A_MAX, _A_INVBIN, _A_NBINS = 0, 1, 2, 3, 4, 5
_N_ACC = 6


@njit
def _add(counts: np.ndarray, acc: np.ndarray, x: float) -> None:
    """One sample into one histogram (counts: >= nbins+1 bins, acc: _N_ACC accumulators)."""
    nb = acc[5]
    f = x * acc[4]
    if f >= nb:
        i = int(nb)
    elif f > 0.0:
        i = int(f)
    else:
        i = 0
    counts[i] += 1
    acc[0] += 1.0
    acc[1] += x
    if x < acc[2]:
        acc[2] = x
    if x > acc[3]:
        acc[3] = x


@njit
def _add5(counts: np.ndarray, acc: np.ndarray, x0: float, x1: float, x2: float, x3: float,
          x4: float) -> None:
    """One cycle's five samples into the five rows of a LoopStats (one call per cycle)."""
    _add(counts[0], acc[0], x0)
    _add(counts[1], acc[1], x1)
    _add(counts[2], acc[2], x2)
    _add(counts[3], acc[3], x3)
    _add(counts[4], acc[4], x4)


class Histogram:
    """Fixed linear bins of ``bin_us`` from 0 to ``hi_us`` plus an overflow bin.

    ``add`` is O(1) and allocates nothing (a numba kernel over preallocated arrays);
    reading percentiles costs one cumulative sum over the bins up to the maximum's.
    ``counts`` (>= nbins + 1 long) and ``acc`` may be views into a larger array, as in
    :class:`LoopStats`, whose one kernel call per cycle feeds five histograms.
    """

    def __init__(self, hi_us: float = 20_000.0, bin_us: float = 1.0, *,
                 counts: np.ndarray | None = None, acc: np.ndarray | None = None) -> None:
        if not (bin_us > 0 and hi_us > bin_us):
            raise ValueError(f"Histogram needs 0 < bin_us < hi_us, got bin_us={bin_us}, "
                             f"hi_us={hi_us}")
        self.bin_us = float(bin_us)
        self.nbins = int(math.ceil(hi_us / bin_us))
        self.hi_us = self.nbins * self.bin_us
        self.counts = np.zeros(self.nbins + 1, np.int64) if counts is None else counts
        self.acc = np.zeros(_N_ACC) if acc is None else acc
        if self.counts.shape[0] < self.nbins + 1 or self.acc.shape != (_N_ACC,):
            raise ValueError("Histogram storage is too small")
        self._cum = np.zeros(self.nbins + 1, np.int64)  # scratch for percentiles
        self.reset()

    def reset(self) -> None:
        """Forget all samples (keeps the storage)."""
        self.counts[: self.nbins + 1] = 0
        self.acc[:] = (0.0, 0.0, math.inf, -math.inf, 1.0 / self.bin_us, self.nbins)

    def add(self, x_us: float) -> None:
        """Count one sample [us]. O(1), no allocation."""
        _add(self.counts, self.acc, x_us)

    def add_many(self, xs_us: np.ndarray) -> None:
        """Count an array of samples (vectorised; for offline use, not the loop)."""
        xs = np.asarray(xs_us, dtype=float).ravel()
        if xs.size == 0:
            return
        idx = np.minimum(np.maximum(xs, 0.0) * self.acc[_A_INVBIN], self.nbins)
        self.counts[: self.nbins + 1] += np.bincount(idx.astype(np.int64),
                                                     minlength=self.nbins + 1)
        self.acc[_A_COUNT] += xs.size
        self.acc[_A_SUM] += xs.sum()
        self.acc[_A_MIN] = min(self.acc[_A_MIN], xs.min())
        self.acc[_A_MAX] = max(self.acc[_A_MAX], xs.max())

    @property
    def count(self) -> int:
        return int(self.acc[_A_COUNT])

    @property
    def min(self) -> float:
        """Exact minimum [us] (NaN without samples)."""
        return float(self.acc[_A_MIN]) if self.count else math.nan

    @property
    def max(self) -> float:
        """Exact maximum [us] (NaN without samples)."""
        return float(self.acc[_A_MAX]) if self.count else math.nan

    @property
    def mean(self) -> float:
        """Exact mean [us] (NaN without samples)."""
        n = self.count
        return float(self.acc[_A_SUM]) / n if n else math.nan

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
        top = int(min(max(self.max * self.acc[_A_INVBIN], 0.0), self.nbins))
        cum = np.cumsum(self.counts[: top + 1], out=self._cum[: top + 1])
        out = []
        for q in qs:
            rank = max(1, int(math.ceil(q / 100.0 * n - 1e-9)))
            i = int(np.searchsorted(cum, rank, side="left"))
            if i >= self.nbins:
                out.append(self.max)
            else:
                out.append(min((i + 1) * self.bin_us, self.max))
        return out

    def percentile(self, q: float) -> float:
        """One percentile [us], see :meth:`percentiles`."""
        return self.percentiles((q,))[0]

    def edges(self) -> np.ndarray:
        """Bin edges [us] of the regular bins (``nbins + 1`` values, 0 .. hi_us)."""
        return np.arange(self.nbins + 1) * self.bin_us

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


class LoopStats:
    """The control loop's statistics: five timing histograms and the overrun record.

    :param period_s: the loop's wall-clock period T [s] (for the summary and as_dict).
    :param hi_us: histogram range [us]; default 20 T (beyond that is overflow, still
        counted and reflected in the exact max). Wake lateness uses min(hi_us, 2 T).
    :param bin_us: histogram resolution [us] for all series except wake lateness.
    :param wake_bin_us: resolution [us] of the wake-lateness histogram (a spinning sleep
        wakes within a fraction of a microsecond).
    :param max_bins: bins are widened so no histogram has more (bounds percentile cost).
    """

    def __init__(self, period_s: float = 1e-3, *, hi_us: float | None = None,
                 bin_us: float = 1.0, wake_bin_us: float = 0.1,
                 max_bins: int = 20_000) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)
        period_us = self.period_s * 1e6
        hi = float(hi_us) if hi_us is not None else max(20.0 * period_us, 1000.0)
        # wake lateness beyond 2 T means overruns anyway: finer bins over a shorter range
        wake_hi = min(hi, max(2.0 * period_us, 1000.0))
        self.hist: dict[str, Histogram] = {}
        self._counts = np.zeros((len(SERIES), max_bins + 1), np.int64)
        self._acc = np.zeros((len(SERIES), _N_ACC))
        for i, name in enumerate(SERIES):
            h, b = (wake_hi, wake_bin_us) if name == "wake_late_us" else (hi, bin_us)
            self.hist[name] = Histogram(h, max(b, h / max_bins), counts=self._counts[i],
                                        acc=self._acc[i])
        self.reset()

    def reset(self) -> None:
        """Forget everything (the histograms keep their storage)."""
        for h in self.hist.values():
            h.reset()
        self.overruns = 0            # overrun events (a late cycle, whatever it skipped)
        self.missed_cycles = 0       # deadlines skipped in total
        self.longest_miss_run = 0    # most consecutive deadlines missed
        self.current_miss_run = 0    # consecutive deadlines missed in the latest run
        self.last_overrun_cycle = -1
        self.last_overrun_t_s = math.nan
        self._next_after_overrun = -1
        self._summary_overruns = 0

    # --- hot path -------------------------------------------------------------------------
    def record_cycle(self, wake_late_us: float, rx_wait_us: float, compute_us: float,
                     s2c_us: float, cycle_us: float) -> None:
        """One completed cycle's timings [us]. O(1), no allocation (one numba call)."""
        _add5(self._counts, self._acc, wake_late_us, rx_wait_us, compute_us, s2c_us,
              cycle_us)

    def record_overrun(self, cycle_index: int, t_s: float, missed_cycles: int) -> None:
        """Cycle ``cycle_index`` (at loop time ``t_s`` [s]) ended after the next deadline and
        the loop skips ``missed_cycles`` (>= 1) deadlines to the next future one.

        A run continues when this overrun's cycle is the first one after the previous
        overrun's skip (``cycle_index == previous + previous_missed + 1``).
        """
        self.overruns += 1
        self.missed_cycles += missed_cycles
        if cycle_index == self._next_after_overrun:
            self.current_miss_run += missed_cycles
        else:
            self.current_miss_run = missed_cycles
        if self.current_miss_run > self.longest_miss_run:
            self.longest_miss_run = self.current_miss_run
        self.last_overrun_cycle = cycle_index
        self.last_overrun_t_s = t_s
        self._next_after_overrun = cycle_index + missed_cycles + 1

    # --- reporting (outside the cycle's critical part) ------------------------------------
    @property
    def cycles(self) -> int:
        """Cycles recorded with :meth:`record_cycle`."""
        return self.hist["cycle_us"].count

    def summary_line(self) -> str:
        """One line for the once-a-second print: cycles, overruns (new since the last line),
        p50/p99/max of wake lateness, compute, sample-to-command and cycle time [us]."""
        new = self.overruns - self._summary_overruns
        self._summary_overruns = self.overruns
        parts = [f"cycles {self.cycles}",
                 f"overruns {self.overruns} (+{new}, missed {self.missed_cycles}, "
                 f"longest run {self.longest_miss_run})"]
        for name, label in (("wake_late_us", "wake"), ("compute_us", "compute"),
                            ("s2c_us", "s2c"), ("cycle_us", "cycle")):
            h = self.hist[name]
            p50, p99 = h.percentiles((50.0, 99.0))
            parts.append(f"{label} {_fmt(p50)}/{_fmt(p99)}/{_fmt(h.max)}")
        return " | ".join(parts) + " us (p50/p99/max)"

    def as_dict(self) -> dict[str, Any]:
        """Everything as plain JSON-able values (None for undefined)::

            {"period_us", "cycles", "overruns", "missed_cycles", "longest_miss_run",
             "last_overrun_cycle", "last_overrun_t_s",
             "wake_late_us": {"count", "min", "mean", "p50", "p99", "p999", "max",
                              "overflow", "bin_us"}, "rx_wait_us": {...}, ...}
        """
        d: dict[str, Any] = {
            "period_us": self.period_s * 1e6,
            "cycles": self.cycles,
            "overruns": self.overruns,
            "missed_cycles": self.missed_cycles,
            "longest_miss_run": self.longest_miss_run,
            "last_overrun_cycle": self.last_overrun_cycle if self.overruns else None,
            "last_overrun_t_s": self.last_overrun_t_s if self.overruns else None,
        }
        for name, h in self.hist.items():
            d[name] = h.summary()
        return d


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.1f}" if x < 100 else f"{x:.0f}"
