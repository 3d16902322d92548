"""How the loop collects cycle k's sensor samples (docs/design.md, "The cycle", step 2):
answers to SYNC(k), or the newest frames of sensors on their own timers.

A strategy is chosen once, from ``[loop] mode``; the cycle calls the same four methods
either way. Both validate every sensor frame through the CAN layer's validator (id,
length, CRC, counter, range) and hand what passes back to the loop's decoder.
"""

from __future__ import annotations

import math
from typing import Any

#: a sensor frame answering one of the last LATE_SPAN SYNCs sent is late, not an E2E error
LATE_SPAN = 32


def _take_queued(loop: Any, k: int, before_sync: bool) -> None:
    """Hand every frame already queued on the loop's bus to its decoder (cycle k)."""
    recv, now, handle = loop._rx, loop._now, loop._handle
    while True:
        msg = recv(0.0)
        if msg is None:
            return
        handle(msg, k, now(), before_sync)


class SyncSampling:
    """``mode = "sync"``: the sensors sample when SYNC(k) reaches them and answer with its
    counter. Before the SYNC goes out the loop drains what is queued (status, EStop,
    Setpoint, late answers); then it receives until both answers are in or the window
    closes at ``t_k + sample_window P`` (what is already queued when it has closed still
    counts). An answer to one of the last :data:`LATE_SPAN` SYNCs sent is a late frame
    (the loop or the node was slow), counted in ``loop.late_frames``, not an E2E error.

    The samples were taken at the SYNC's send instant, so the loop carries them back to
    the deadline ``t_k`` (``at_sync``).
    """

    #: the samples are taken at the SYNC's send instant (not on the sensors' own clock)
    at_sync = True

    def __init__(self, loop: Any) -> None:
        self.loop = loop
        self.window_ns = loop.settings.loop.window_ns
        self.recent = [-1] * LATE_SPAN  #: counters of the last SYNCs sent
        self._i = 0
        #: the sensors' frames carry the SYNC's counter in byte 6 (the DBC profile; a
        #: CANopen PDO has none: freshness is its arrival after SYNC(k) in the window)
        self.counters = getattr(loop.c_pres, "has_counter", True)

    def before_sync(self, k: int) -> None:
        """Handle what was queued before SYNC(k): status, EStop, Setpoint, late answers."""
        _take_queued(self.loop, k, True)

    def sent(self, k: int) -> None:
        """SYNC(k) went out (a skipped deadline sends none)."""
        i = self._i
        self.recent[i] = k & 0xFF
        self._i = (i + 1) % LATE_SPAN

    def sensor_codec(self, msg: Any, k: int, now_s: float, before_sync: bool) -> Any:
        """The validated codec of a sensor frame answering SYNC(k), else None (a late
        answer is counted; only an intact one: junk is a reject)."""
        loop = self.loop
        data = msg.data
        if before_sync or (self.counters and len(data) == 8 and data[6] != (k & 0xFF)
                           and data[6] in self.recent):
            if loop.validator.feed_late(msg):
                loop.late_frames += 1
            return None
        return loop.validator.feed(msg, now_s, expected_counter=k & 0xFF)

    def collect(self, k: int, deadline_ns: int) -> tuple[bool, bool]:
        """Receive until both samples of cycle k are in or the window closes."""
        loop = self.loop
        recv, now, handle = loop._rx, loop._now, loop._handle
        window_end_ns = deadline_ns + self.window_ns
        have_y = have_p = False
        while not (have_y and have_p):
            remaining = window_end_ns - now()
            # past the window (e.g. a late wake-up) frames already queued still count
            msg = recv(remaining * 1e-9 if remaining > 0 else 0.0)
            if msg is None:
                break
            got = handle(msg, k, now(), False)
            if got == 1:
                have_y = True
            elif got == 2:
                have_p = True
        return have_y, have_p

    def innovations(self, k: int, have_y: bool, have_p: bool) -> tuple[bool, bool]:
        """Which samples the controller takes as new measurements: this cycle's answers."""
        return have_y, have_p


class CyclicSampling:
    """``mode = "cyclic"``: the sensors send on their own timers with their own counters;
    each cycle takes what is queued (the newest valid sample wins) and a sample is stale
    (missing) after ``stale_periods``. A fresh sample that an earlier cycle already used
    is not a new measurement for the controller."""

    #: the samples are taken on the sensors' own clock: nothing to carry back
    at_sync = False

    def __init__(self, loop: Any) -> None:
        self.loop = loop
        self.stale = max(1, math.ceil(loop.settings.loop.stale_periods))

    def before_sync(self, k: int) -> None:
        """Nothing: every frame is taken after the SYNC."""

    def sent(self, k: int) -> None:
        """Nothing: the sensors do not answer SYNC."""

    def sensor_codec(self, msg: Any, k: int, now_s: float, before_sync: bool) -> Any:
        """The validated codec of a sensor frame (its own counter), else None."""
        return self.loop.validator.feed(msg, now_s)

    def collect(self, k: int, deadline_ns: int) -> tuple[bool, bool]:
        """Take what is queued; each signal is fresh for ``stale`` cycles after its sample."""
        loop = self.loop
        _take_queued(loop, k, False)
        return (k - loop.y_cycle) < self.stale, (k - loop.p_cycle) < self.stale

    def innovations(self, k: int, have_y: bool, have_p: bool) -> tuple[bool, bool]:
        """Only a sample that arrived in this cycle is a new measurement."""
        loop = self.loop
        return loop.y_cycle == k, loop.p_cycle == k


def make_sampling(loop: Any) -> SyncSampling | CyclicSampling:
    """The strategy ``[loop] mode`` names."""
    return CyclicSampling(loop) if loop.settings.loop.mode == "cyclic" else SyncSampling(loop)
