"""What a run went through, for its summary: host stalls, faults and recoveries.

A *stall* is a gap between two Valve_Commands the loop sent that is longer than
``[loop] stall_ms``: the time this process was away (not scheduled, frozen by the host) or
busy, the time the valve went without a command. :class:`StallTable` keeps the longest
ones of a run in preallocated arrays (O(1) per stall outside a full table, nothing per
cycle). A fault detected within :data:`STALL_BLAME_S` after a stall ended names it (the
longest such stall; :meth:`FaultEvent.text`)::

    VALVE_FAULT / COMMAND_WATCHDOG after a 21.3 ms stall of this process at t = 4.312 s
    (the valve's watchdog is 10 ms)

Times ``t_s`` are control time, the recording's ``t`` column (deadlines x T, or cycles run
x T with ``reference_time = "cycle"``), so they line up with the plots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

#: a fault detected at most this long (control time) after a stall ended names the stall
STALL_BLAME_S = 0.1
#: stalls a run keeps (the longest; the count of all of them is kept too): a loaded machine
#: has hundreds over 5 ms in a 10 s demo (docs/daemon.md, "Stalls of the process")
STALL_CAPACITY = 512


@dataclass(frozen=True)
class Stall:
    """One stall: when the gap began [s of control time], how long the valve went without
    a command [ms], how many deadlines ran no cycle in it, the cycle (count of cycles run)
    whose command ended it."""

    t_s: float
    length_ms: float
    skipped: int
    cycle: int

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "length_ms": round(self.length_ms, 3),
                "skipped": self.skipped}

    def text(self) -> str:
        return f"a {self.length_ms:.1f} ms stall of this process at t = {self.t_s:.3f} s"


class StallTable:
    """The longest stalls of a run (at most ``capacity``), in preallocated arrays.

    :meth:`add` is called by the loop only for a gap longer than the threshold; when the
    table is full a new stall replaces the shortest one kept if it is longer, so every
    stall longer than the ``capacity``-th longest is listed. ``total`` counts them all.
    """

    def __init__(self, threshold_ms: float, capacity: int = STALL_CAPACITY) -> None:
        self.threshold_ms = float(threshold_ms)
        self.capacity = capacity
        self._t = np.zeros(capacity)
        self._len = np.zeros(capacity)
        self._skipped = np.zeros(capacity, np.int64)
        self._cycle = np.zeros(capacity, np.int64)
        self.n = 0            #: stalls kept
        self.total = 0        #: stalls seen
        self.last: Stall | None = None  #: the most recent stall (kept or not)

    def add(self, t_s: float, length_ms: float, skipped: int, cycle: int) -> None:
        """One stall (see :class:`Stall` for the fields)."""
        self.total += 1
        self.last = Stall(t_s, length_ms, skipped, cycle)
        if self.n < self.capacity:
            i = self.n
            self.n += 1
        else:
            i = int(np.argmin(self._len))
            if self._len[i] >= length_ms:
                return
        self._t[i], self._len[i], self._skipped[i], self._cycle[i] = t_s, length_ms, skipped, cycle

    def stalls(self) -> list[Stall]:
        """The stalls kept, in time order."""
        order = np.argsort(self._t[: self.n], kind="stable")
        return [Stall(float(self._t[i]), float(self._len[i]), int(self._skipped[i]),
                      int(self._cycle[i])) for i in order]

    @property
    def longest(self) -> Stall | None:
        if self.n == 0:
            return None
        i = int(np.argmax(self._len[: self.n]))
        return Stall(float(self._t[i]), float(self._len[i]), int(self._skipped[i]),
                     int(self._cycle[i]))

    def blamed(self, cycle: int, window_cycles: int, after: int = -1) -> Stall | None:
        """The stall a fault detected in ``cycle`` (count of cycles run) follows: the
        longest that ended at most ``window_cycles`` before it (a valve's watchdog fault
        is reported up to a status period after the stall that tripped it, and a shorter
        stall may come in between) and after cycle ``after`` (the previous fault's: a
        stall an earlier fault followed is that one's cause, not this one's), or None.
        Called on a fault, not per cycle."""
        ends = self._cycle[: self.n]
        lo = max(cycle - window_cycles, after + 1)
        near = np.flatnonzero((ends <= cycle) & (ends >= lo))
        best = self.last
        if best is not None and not (best.cycle <= cycle and best.cycle >= lo):
            best = None
        if near.size:
            i = int(near[np.argmax(self._len[near])])
            if best is None or self._len[i] > best.length_ms:
                best = Stall(float(self._t[i]), float(self._len[i]), int(self._skipped[i]),
                             int(self._cycle[i]))
        return best


@dataclass(frozen=True)
class FaultEvent:
    """A fault the supervisor latched: control time [s], deadline index ``k``, cycles run
    before it, its name, the valve's last reported fault code, the stall it followed."""

    t_s: float
    k: int
    cycle: int
    fault: str
    valve_code: str
    stall: Stall | None
    valve_watchdog_s: float | None = None

    def text(self) -> str:
        """'VALVE_FAULT / COMMAND_WATCHDOG after a 21.3 ms stall of this process at t =
        4.312 s (the valve's watchdog is 10 ms)', or the fault and its time alone."""
        name = self.fault + (f" / {self.valve_code}" if self.valve_code != "NONE" else "")
        if self.stall is None:
            return f"{name} at t = {self.t_s:.3f} s"
        text = f"{name} after {self.stall.text()}"
        if self.valve_code == "COMMAND_WATCHDOG" and self.valve_watchdog_s:
            text += f" (the valve's watchdog is {self.valve_watchdog_s * 1e3:g} ms)"
        return text

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "k": self.k, "fault": self.fault,
                "valve_fault_code": self.valve_code,
                "stall": None if self.stall is None else self.stall.as_dict(),
                "text": self.text()}


@dataclass(frozen=True)
class Recovery:
    """An automatic reset that brought the loop back to ACTIVE: when [s of control time],
    the fault it recovered from, cycles run from the fault to ACTIVE."""

    t_s: float
    fault: FaultEvent
    cycles: int

    def text(self) -> str:
        return (f"{self.fault.text()}: ACTIVE again at t = {self.t_s:.3f} s, "
                f"{self.cycles} cycles after the fault")

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "fault": self.fault.fault,
                "valve_fault_code": self.fault.valve_code,
                "stall": None if self.fault.stall is None else self.fault.stall.as_dict(),
                "cycles": self.cycles, "text": self.text()}


def stalls_from_recording(data: Mapping[str, np.ndarray], threshold_ms: float = 5.0
                          ) -> list[dict[str, Any]]:
    """Stalls estimated from a recording's columns (``ehs-rt plot`` of a file; a run's
    summary has the loop's own table): the gap between two rows' commands is their
    deadlines apart (``k``) times T (the ``t`` step of consecutive rows) plus the change
    of wake lateness + SYNC-to-command delay. In control time: a ``--time-scale`` run's
    stalls come out divided by its scale."""
    if "k" not in data or "t" not in data or len(data["k"]) < 2:
        return []
    k = np.asarray(data["k"], float)
    t = np.asarray(data["t"], float)
    dk = np.diff(k)
    dt = np.diff(t)
    steps = dt[(dk == 1) & (dt > 0)]
    if steps.size == 0:
        return []
    T = float(np.median(steps))
    gap_ms = dk * T * 1e3
    if "wake_late_us" in data and "s2c_us" in data:
        lag = (np.asarray(data["wake_late_us"], float) + np.asarray(data["s2c_us"], float)) * 1e-3
        gap_ms = gap_ms + np.nan_to_num(np.diff(lag))
    return [{"t_s": float(t[i]), "length_ms": float(gap_ms[i]), "skipped": int(dk[i] - 1)}
            for i in np.flatnonzero(gap_ms > threshold_ms)]


class RunLog:
    """The faults and recoveries of a run, in order, each fault named with the stall it
    follows (called on a fault or a recovery, never per cycle).

    :param blame_cycles: a fault detected at most this many cycles after a stall ended
        names it (:data:`STALL_BLAME_S` in cycles); None: no fault names a stall (a
        lockstep plant advances one period per SYNC, so a stall of this process is no
        time for it and cannot be a fault's cause; the stalls are still listed).
    :param valve_watchdog_s: the valve's command watchdog [s], only to explain a fault.
    """

    def __init__(self, stalls: StallTable, blame_cycles: int | None,
                 valve_watchdog_s: float | None) -> None:
        self.stalls = stalls
        self.blame_cycles = blame_cycles
        self.valve_watchdog_s = valve_watchdog_s
        self.faults: list[FaultEvent] = []
        self.recoveries: list[Recovery] = []

    def fault(self, t_s: float, k: int, cycle: int, fault: str, valve_code: str) -> None:
        """A fault latched in the cycle of deadline ``k`` (``cycle`` cycles run before)."""
        after = self.faults[-1].cycle if self.faults else -1
        stall = (None if self.blame_cycles is None else
                 self.stalls.blamed(cycle, self.blame_cycles, after))
        self.faults.append(FaultEvent(t_s, k, cycle, fault, valve_code, stall,
                                      self.valve_watchdog_s))

    def recovered(self, t_s: float, cycle: int) -> None:
        """ACTIVE again after an automatic reset of the last fault."""
        fault = self.faults[-1]
        self.recoveries.append(Recovery(t_s, fault, cycle - fault.cycle))
