"""How the loop collects cycle k's sensor samples (docs/design.md, "The cycle", step 2):
answers to SYNC(k), or the newest frames of sensors on their own timers.

A strategy is chosen once, from ``[loop] mode``; the cycle calls the same methods either
way. A strategy sees only its seams, never the loop: a receive function, the frame
table's dispatch, the clock, the validator (each sensor frame is validated through it:
id, length, CRC, counter, range) and the cycles the last samples came in
(:class:`ehs_rt.runtime.samples.SampleCycles`, kept by the sensor peer).
"""

from __future__ import annotations

import math
from typing import Callable

import can

from ehs_rt.can.codec import Codec
from ehs_rt.can.validator import FrameValidator
from ehs_rt.runtime.bus_port import GOT_POSITION, GOT_PRESSURE
from ehs_rt.runtime.samples import SampleCycles
from ehs_rt.runtime.settings import LoopSettings

__all__ = ["CyclicSampling", "LATE_SPAN", "SamplingSeams", "SyncSampling", "make_sampling"]

#: a sensor frame answering one of the last LATE_SPAN SYNCs sent is late, not an E2E error
LATE_SPAN = 32

#: receive one frame within a timeout [s] (None: nothing)
Receive = Callable[[float], "can.Message | None"]
#: hand a frame received in cycle k at now [ns] to its peer; returns GOT_*
Dispatch = Callable[[can.Message, int, int, bool], int]


class SamplingSeams:
    """What a strategy may use: receive, dispatch, the clock [ns], the validator, the
    sample cycles."""

    __slots__ = ("recv", "dispatch", "now", "validator", "cycles")

    def __init__(self, recv: Receive, dispatch: Dispatch, now: Callable[[], int],
                 validator: FrameValidator, cycles: SampleCycles) -> None:
        self.recv = recv
        self.dispatch = dispatch
        self.now = now
        self.validator = validator
        self.cycles = cycles


def _take_queued(seams: SamplingSeams, k: int, before_sync: bool) -> None:
    """Hand every frame already queued on the bus to its peer (cycle k)."""
    recv, now, dispatch = seams.recv, seams.now, seams.dispatch
    while True:
        msg = recv(0.0)
        if msg is None:
            return
        dispatch(msg, k, now(), before_sync)


class SyncSampling:
    """``mode = "sync"``: the sensors sample when SYNC(k) reaches them and answer with its
    counter. Before the SYNC goes out the loop drains what is queued (status, EStop,
    Setpoint, late answers); then it receives until both answers are in or the window
    closes at ``t_k + sample_window P`` (what is already queued when it has closed still
    counts). An answer to one of the last :data:`LATE_SPAN` SYNCs sent is a late frame
    (the loop or the node was slow), counted in :attr:`late_frames`, not an E2E error.

    The samples were taken at the SYNC's send instant, so the loop carries them back to
    the deadline ``t_k`` (``at_sync``).
    """

    #: the samples are taken at the SYNC's send instant (not on the sensors' own clock)
    at_sync = True

    def __init__(self, seams: SamplingSeams, window_ns: int) -> None:
        self.seams = seams
        self.window_ns = window_ns
        self.recent = [-1] * LATE_SPAN  #: counters of the last SYNCs sent
        self._i = 0
        self.late_frames = 0           #: sensor answers to an earlier SYNC, seen in cycle k

    def before_sync(self, k: int) -> None:
        """Handle what was queued before SYNC(k): status, EStop, Setpoint, late answers."""
        _take_queued(self.seams, k, True)

    def sent(self, k: int) -> None:
        """SYNC(k) went out (a skipped deadline sends none)."""
        i = self._i
        self.recent[i] = k & 0xFF
        self._i = (i + 1) % LATE_SPAN

    def sensor_codec(self, msg: can.Message, k: int, now_s: float, before_sync: bool
                     ) -> Codec | None:
        """The validated codec of a sensor frame answering SYNC(k), else None (a late
        answer is counted; only an intact one: junk is a reject)."""
        validator = self.seams.validator
        data = msg.data
        if before_sync or (len(data) == 8 and data[6] != (k & 0xFF) and data[6] in self.recent):
            if validator.feed_late(msg):
                self.late_frames += 1
            return None
        return validator.feed(msg, now_s, expected_counter=k & 0xFF)

    def collect(self, k: int, deadline_ns: int) -> tuple[bool, bool]:
        """Receive until both samples of cycle k are in or the window closes."""
        s = self.seams
        recv, now, dispatch = s.recv, s.now, s.dispatch
        window_end_ns = deadline_ns + self.window_ns
        have_y = have_p = False
        while not (have_y and have_p):
            remaining = window_end_ns - now()
            # past the window (e.g. a late wake-up) frames already queued still count
            msg = recv(remaining * 1e-9 if remaining > 0 else 0.0)
            if msg is None:
                break
            got = dispatch(msg, k, now(), False)
            if got == GOT_POSITION:
                have_y = True
            elif got == GOT_PRESSURE:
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
    #: no sensor answers an earlier SYNC: nothing is ever late
    late_frames = 0

    def __init__(self, seams: SamplingSeams, stale_periods: float) -> None:
        self.seams = seams
        self.stale = max(1, math.ceil(stale_periods))

    def before_sync(self, k: int) -> None:
        """Nothing: every frame is taken after the SYNC."""

    def sent(self, k: int) -> None:
        """Nothing: the sensors do not answer SYNC."""

    def sensor_codec(self, msg: can.Message, k: int, now_s: float, before_sync: bool
                     ) -> Codec | None:
        """The validated codec of a sensor frame (its own counter), else None."""
        return self.seams.validator.feed(msg, now_s)

    def collect(self, k: int, deadline_ns: int) -> tuple[bool, bool]:
        """Take what is queued; each signal is fresh for ``stale`` cycles after its sample."""
        _take_queued(self.seams, k, False)
        c = self.seams.cycles
        return (k - c.y) < self.stale, (k - c.p) < self.stale

    def innovations(self, k: int, have_y: bool, have_p: bool) -> tuple[bool, bool]:
        """Only a sample that arrived in this cycle is a new measurement."""
        c = self.seams.cycles
        return c.y == k, c.p == k


def make_sampling(settings: LoopSettings, seams: SamplingSeams) -> SyncSampling | CyclicSampling:
    """The strategy ``[loop] mode`` names."""
    if settings.mode == "cyclic":
        return CyclicSampling(seams, settings.stale_periods)
    return SyncSampling(seams, settings.window_ns)
