"""Loop statistics, O(1) and allocation-free per cycle: the control loop's timing
histograms (:class:`ehs_rt.timing.histogram.Histogram`) and its overruns.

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
from ehs_rt.timing.histogram import N_ACC, Histogram, add_sample, bin_edges

#: the loop's timing series, in the order of :meth:`LoopStats.record_cycle`'s arguments
SERIES = ("wake_late_us", "rx_wait_us", "compute_us", "s2c_us", "cycle_us")


@njit
def _add5(counts: np.ndarray, edges: np.ndarray, acc: np.ndarray, x0: float, x1: float,
          x2: float, x3: float, x4: float) -> None:
    """One cycle's five samples into the five rows of a LoopStats (one call per cycle)."""
    add_sample(counts[0], edges[0], acc[0], x0)
    add_sample(counts[1], edges[1], acc[1], x1)
    add_sample(counts[2], edges[2], acc[2], x2)
    add_sample(counts[3], edges[3], acc[3], x3)
    add_sample(counts[4], edges[4], acc[4], x4)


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
        self._acc = np.zeros((len(SERIES), N_ACC))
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
