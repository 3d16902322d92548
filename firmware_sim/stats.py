"""The emulator's counters and its own work time per SYNC (integrate + sample + pack + send)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.timing.histogram import N_ACC, Histogram, add_sample, bin_edges

_HI_US, _BIN_US = 10_000.0, 1.0


@njit
def _add_work(counts: np.ndarray, edges: np.ndarray, acc: np.ndarray, wall_us: float,
              cpu_us: float) -> None:
    """One SYNC's work into both histograms (rows 0 wall, 1 CPU) in one kernel call."""
    add_sample(counts[0], edges[0], acc[0], wall_us)
    add_sample(counts[1], edges[1], acc[1], cpu_us)


class EmulatorStats:
    """Frames in/out, rejects by reason, fault-injection effects, work-time histogram.

    Counters are plain ints updated by the emulator's thread; readers in other threads see
    a consistent-enough snapshot (each is a single attribute).
    """

    def __init__(self) -> None:
        self.frames_in = 0  #: frames received (any id)
        self.frames_out = 0  #: frames handed to the bus
        self.syncs = 0  #: SYNC frames handled
        self.commands = 0  #: valid Valve_Commands
        self.ignored = 0  #: frames with ids the emulator does not consume
        self.rejects: dict[str, int] = {}  #: invalid frames by reason (CRC, COUNTER, ...)
        self.tx_errors = 0  #: bus.send failures (e.g. ENOBUFS), counted, not raised
        self.dropped = 0  #: frames suppressed by injected drop/burst/stop faults
        self.delayed = 0  #: frames sent late by an injected delay
        n = len(bin_edges(_HI_US, _BIN_US))
        self._counts = np.zeros((2, n), np.int64)
        self._edges = np.zeros((2, n))
        self._acc = np.zeros((2, N_ACC))
        rows = [dict(counts=self._counts[i], edges=self._edges[i], acc=self._acc[i]) for i in (0, 1)]
        #: emulator work per SYNC [us]: integrate + sample + pack + send
        self.work = Histogram(hi_us=_HI_US, bin_us=_BIN_US, **rows[0])
        #: the same work as this thread's CPU time [us]: without preemption by other
        #: processes or waits for the GIL (what the emulator itself costs)
        self.work_cpu = Histogram(hi_us=_HI_US, bin_us=_BIN_US, **rows[1])

    def add_work(self, wall_us: float, cpu_us: float) -> None:
        """One SYNC's work [us], wall and thread CPU time (one kernel call, no allocation)."""
        _add_work(self._counts, self._edges, self._acc, wall_us, cpu_us)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejects.values())

    def reject(self, reason: str) -> None:
        self.rejects[reason] = self.rejects.get(reason, 0) + 1

    def as_dict(self) -> dict[str, Any]:
        """Everything, JSON-able (``work_us`` holds count/min/mean/p50/p99/p999/max)."""
        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "syncs": self.syncs,
            "commands": self.commands,
            "ignored": self.ignored,
            "rejects": dict(self.rejects),
            "rejected_total": self.rejected_total,
            "tx_errors": self.tx_errors,
            "dropped": self.dropped,
            "delayed": self.delayed,
            "work_us": self.work.summary(),
            "work_cpu_us": self.work_cpu.summary(),
        }

    def work_line(self) -> str:
        """``work p50/p99/max 12/35/80 us`` for the status line."""
        if self.work.count == 0:
            return "work -"
        p50, p99 = self.work.percentiles((50.0, 99.0))
        c50, c99 = self.work_cpu.percentiles((50.0, 99.0))
        return (f"work p50/p99/max {p50:.0f}/{p99:.0f}/{self.work.max:.0f} us "
                f"(cpu {c50:.0f}/{c99:.0f})")
