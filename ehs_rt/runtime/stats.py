"""Loop statistics, O(1) and allocation-free per cycle: fixed-bin histograms and overruns.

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

:class:`LoopStats` holds one histogram per timing series of the control loop:

==============  ==========================================================================
series          meaning (all in microseconds)
==============  ==========================================================================
wake_late_us    wake-up time minus the cycle's absolute deadline t_k (>= 0)
rx_wait_us      time spent waiting for the cycle's sensor frames after SYNC was sent
compute_us      validation + control step (the work between the last frame and the command)
s2c_us          SYNC send to Valve_Command send: the delay the control law must tolerate
cycle_us        the cycle's busy time, wake-up to the end of its work (wake lateness plus
                this must stay below the period T, or the next deadline is missed)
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
_A_COUNT, _A_SUM, _A_MIN, _A_MAX = 0, 1, 2, 3
_A_INVBIN, _A_NLIN, _A_LINHI, _A_INVLOGR, _A_NBINS, _A_NAN = 4, 5, 6, 7, 8, 9
_N_ACC = 10


@njit
def _add(counts: np.ndarray, edges: np.ndarray, acc: np.ndarray, x: float) -> None:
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


@njit
def _add5(counts: np.ndarray, edges: np.ndarray, acc: np.ndarray, x0: float, x1: float,
          x2: float, x3: float, x4: float) -> None:
    """One cycle's five samples into the five rows of a LoopStats (one call per cycle)."""
    _add(counts[0], edges[0], acc[0], x0)
    _add(counts[1], edges[1], acc[1], x1)
    _add(counts[2], edges[2], acc[2], x2)
    _add(counts[3], edges[3], acc[3], x3)
    _add(counts[4], edges[4], acc[4], x4)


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
        self.acc = np.zeros(_N_ACC) if acc is None else acc
        if (self.counts.shape[0] < self.nbins + 1 or self.bin_edges.shape[0] < self.nbins + 1
                or self.acc.shape != (_N_ACC,)):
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
        _add(self.counts, self.bin_edges, self.acc, x_us)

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
        return int(min(max(np.searchsorted(e, x_us, side="right") - 1, 0), self.nbins))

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


class LoopStats:
    """The control loop's statistics: five timing histograms and the overrun record.

    :param period_s: the loop's wall-clock period T [s] (for the summary and as_dict).
    :param hi_us: histogram range [us]; default 50 T, at least 5 ms (beyond that is
        overflow, still counted and reflected in the exact max).
    :param bin_us: linear resolution [us] of all series except wake lateness, up to
        min(2 T, 2000 bins); geometric bins ``rel`` wider each beyond.
    :param wake_bin_us: linear resolution [us] of the wake-lateness histogram (a spinning
        sleep wakes within a fraction of a microsecond).
    """

    def __init__(self, period_s: float = 1e-3, *, hi_us: float | None = None,
                 bin_us: float = 1.0, wake_bin_us: float = 0.1, rel: float = 0.005) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)
        period_us = self.period_s * 1e6
        hi = float(hi_us) if hi_us is not None else max(50.0 * period_us, 5000.0)
        # linear to 2 T at bin_us (0.1 us to 200 us for wake lateness), geometric beyond
        spec = {name: (bin_us, min(2.0 * period_us, 2000.0 * bin_us)) for name in SERIES}
        spec["wake_late_us"] = (wake_bin_us, min(2.0 * period_us, 2000.0 * wake_bin_us))
        edges = {n: bin_edges(hi, b, lin, rel) for n, (b, lin) in spec.items()}
        width = max(len(e) for e in edges.values())
        self._counts = np.zeros((len(SERIES), width), np.int64)
        self._edges = np.full((len(SERIES), width), np.inf)
        self._acc = np.zeros((len(SERIES), _N_ACC))
        self.hist: dict[str, Histogram] = {}
        for i, name in enumerate(SERIES):
            b, lin = spec[name]
            self.hist[name] = Histogram(hi, b, lin, rel, counts=self._counts[i],
                                        edges=self._edges[i], acc=self._acc[i])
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
        _add5(self._counts, self._edges, self._acc, wake_late_us, rx_wait_us, compute_us,
              s2c_us, cycle_us)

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

    def record_late_wake(self, cycle_index: int, t_s: float, missed_cycles: int) -> bool:
        """Cycle ``cycle_index`` woke ``missed_cycles`` (>= 1) periods late: it runs as cycle
        ``cycle_index + missed_cycles`` and the deadlines before that are missed.

        If no cycle ran since the previous overrun's skip (``cycle_index`` is where that one
        resumed), this widens that overrun's gap: one gap in the cycle indices stays one
        overrun event. Otherwise it is a new overrun event, of the cycle before
        (``cycle_index - 1``, the last one run: :meth:`record_overrun`). Returns True for a
        new event.
        """
        if cycle_index != self._next_after_overrun:
            self.record_overrun(cycle_index - 1, t_s, missed_cycles)
            return True
        self.missed_cycles += missed_cycles
        self.current_miss_run += missed_cycles
        if self.current_miss_run > self.longest_miss_run:
            self.longest_miss_run = self.current_miss_run
        self._next_after_overrun += missed_cycles
        return False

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
