"""The last few samples of one sensor signal with their true instants, kept in place.

The loop pushes every fresh sample (value, instant, cycle) and reads them back two ways:
the value at another instant (the Lagrange polynomial through them: a line through two, a
parabola through three) to carry a sample taken late to the controller's t_k grid, and the
last two for a recovery's velocity. Fixed-size lists written in place: nothing is
allocated per push but the Python floats themselves.
"""

from __future__ import annotations

#: the cycle of a slot never written (older than any span)
NEVER = -(10**9)


class RecentSamples:
    """The last ``n`` samples, oldest first.

    :param n: how many (2: a line, 3: a parabola).
    """

    def __init__(self, n: int) -> None:
        self.values = [0.0] * n        #: the samples
        self.instants = [0] * n        #: their instants [ns] (one clock for all)
        self.cycles = [NEVER] * n      #: the cycles they came in

    def push(self, value: float, instant: int, cycle: int) -> None:
        """A fresh sample; the oldest one drops out."""
        v, t, c = self.values, self.instants, self.cycles
        for i in range(len(v) - 1):
            v[i], t[i], c[i] = v[i + 1], t[i + 1], c[i + 1]
        v[-1], t[-1], c[-1] = value, instant, cycle

    def within(self, cycle: int, span: int) -> bool:
        """Did all of them come in the ``span`` cycles up to ``cycle``?"""
        return cycle - self.cycles[0] <= span

    def at(self, instant: int) -> float:
        """The polynomial through the samples at ``instant`` (same clock, distinct
        instants)."""
        v, t = self.values, self.instants
        n = len(v)
        out = 0.0
        for i in range(n):
            w = 1.0
            for j in range(n):
                if j != i:
                    w *= (instant - t[j]) / (t[i] - t[j])
            out += w * v[i]
        return out


class SampleCycles:
    """The cycles the last valid position (``y``) and pressure (``p``) samples came in:
    written by the sensor peer, read by the sampling strategy and the supervisor's
    inputs (never: no sample yet)."""

    __slots__ = ("y", "p")

    def __init__(self) -> None:
        self.y = NEVER
        self.p = NEVER
