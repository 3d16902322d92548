"""Plausibility monitors: is a sensor's *value* believable, not only its frame?

The CAN layer proves a frame is fresh and intact (CRC, counter, length, range); a frozen
transducer behind a live CAN bridge, a replayed frame whose 8-bit counter has wrapped, a
step or a drift in the conditioner, all pass it. These monitors judge the values against
what the axis must be doing (the command, the observer's prediction), once per ACTIVE
cycle, before the control step, so the supervisor's safe command goes out in the cycle of
the detection (docs/safety.md lists each with its bound and what it cannot see):

==========================  ===============================================================
fault                       when (``[safety]`` keys; 0 turns a monitor off)
==========================  ===============================================================
POSITION_FROZEN             the raw LVDT value repeats exactly for ``frozen_position_cycles``
                            samples in a row while the axis must move (``|x1d'|`` or
                            ``|x2^|`` at least ``moving_velocity``)
POSITION_INNOVATION         the sample against the straight line through the two before
                            it off by more than
                            ``innovation_max`` (+ ``acceleration_max`` dt (dt + dt') / 2 over
                            gaps dt, dt' of lost samples or skipped deadlines, + ``|v|
                            sample_jitter`` for a sample taken off its instant): a jump, a replay; or the mean of that
                            innovation over ``drift_window_cycles`` above ``drift_max``: a
                            drift that the observer is following
FOLLOWING_ERROR             ``|y - x1d|`` above ``following_error_max``
PRESSURE_FROZEN             P_A and P_B both repeat exactly for ``frozen_pressure_cycles``
                            samples while the axis must move
PRESSURE_IMPLAUSIBLE        P_S below ``supply_min``, or P_A or P_B above P_S +
                            ``chamber_margin`` (an all-zero reading, a dead or swapped channel)
==========================  ===============================================================

Pure, O(1) per cycle, nothing allocated: Python floats and ints in slots, a fixed ring of
``drift_window_cycles`` innovations preallocated at construction.
"""

from __future__ import annotations

import numpy as np

from ehs_rt.runtime.settings import SafetySettings

#: fault names (the supervisor's :class:`~ehs_rt.runtime.supervisor.Fault` members)
NONE = ""
POSITION_FROZEN = "POSITION_FROZEN"
POSITION_INNOVATION = "POSITION_INNOVATION"
FOLLOWING_ERROR = "FOLLOWING_ERROR"
PRESSURE_FROZEN = "PRESSURE_FROZEN"
PRESSURE_IMPLAUSIBLE = "PRESSURE_IMPLAUSIBLE"


class RepeatCounter:
    """Consecutive samples equal to the one before (exact float equality: a transducer
    with noise of a few LSB never repeats for long, a frozen one always does)."""

    __slots__ = ("last", "run")

    def __init__(self) -> None:
        self.last = float("nan")
        self.run = 0

    def feed(self, value: float) -> int:
        """Count ``value``; returns the repeats in a row so far (0: it changed)."""
        self.run = self.run + 1 if value == self.last else 0
        self.last = value
        return self.run

    def clear(self) -> None:
        self.last = float("nan")
        self.run = 0


class FrozenPosition:
    """POSITION_FROZEN: the LVDT value repeats for ``cycles`` samples while the axis must
    move (a stuck conditioner or a CAN bridge re-sending its last value)."""

    def __init__(self, cycles: int) -> None:
        self.cycles = cycles
        self.repeats = RepeatCounter()

    def check(self, y: float, moving: bool) -> bool:
        run = self.repeats.feed(y)
        return self.cycles > 0 and moving and run >= self.cycles


class Innovation:
    """POSITION_INNOVATION: each sample against the straight line through the two samples
    before it (the first one after a start: the sample before and the observer's velocity
    x2^). The measurements alone: no observer lag, which in a hard transient (a starved
    loop's bang-bang after a stall) is tenths of a millimetre a period. The line's error is
    the acceleration times dt (dt + dt') / 2 (50 um a period at 50 m/s^2).

    One cycle above ``max_m`` is a jump (a replay, a glitch, a step of the conditioner's
    offset); the mean of the last ``window`` innovations above ``drift_max_m`` is a slow
    drift, which the observer follows with a lag: white noise averages out of the mean,
    a drift's lag does not."""

    def __init__(self, max_m: float, window: int, drift_max_m: float, cycle_s: float,
                 accel_max: float, jitter_s: float) -> None:
        self.max_m = max_m
        self.accel_max = accel_max
        self.jitter_s = jitter_s
        self.drift_max_m = drift_max_m
        self.cycle_s = cycle_s
        self.y_prev = 0.0
        self.k_prev = -1         #: cycle of ``y_prev`` (-1: none since :meth:`clear`)
        self.y_prev2 = 0.0       #: the sample before ``y_prev``
        self.k_prev2 = -1
        self.w_prev = 0.0         #: the sample windows of the last two samples [s]
        self.w_prev2 = 0.0
        self.window = max(window, 1)
        self._ring = np.zeros(self.window)
        self._i = 0
        self._n = 0
        self._sum = 0.0
        self.last = 0.0          #: the last innovation [m]
        self.mean = 0.0          #: its mean over the window [m]

    def clear(self) -> None:
        self._ring[:] = 0.0
        self._i = self._n = 0
        self._sum = 0.0
        self.last = self.mean = 0.0
        self.k_prev = self.k_prev2 = -1
        self.w_prev = self.w_prev2 = 0.0

    def check(self, k: int, y: float, x2_hat: float, window_s: float = 0.0) -> bool:
        """The sample ``y`` [m] of cycle ``k`` with the observer's velocity [m/s], taken
        somewhere in the ``window_s`` [s] after its SYNC; True if it is implausible."""
        j, i = self.k_prev, self.k_prev2
        w = max(window_s, self.w_prev, self.w_prev2)
        self.w_prev2, self.w_prev = self.w_prev, window_s
        if j < 0:
            self.y_prev, self.k_prev = y, k
            return False
        dt = (k - j) * self.cycle_s
        dt2 = (j - i) * self.cycle_s if i >= 0 else 0.0
        v = (self.y_prev - self.y_prev2) / dt2 if dt2 > 0.0 else x2_hat
        e = y - (self.y_prev + dt * v)
        self.y_prev2, self.k_prev2 = self.y_prev, j
        self.y_prev, self.k_prev = y, k
        self.last = e
        # the line's error grows with the acceleration the axis may have had over the
        # gap (lost samples, skipped deadlines): a_max dt (dt + dt') / 2; a sample taken
        # up to jitter_s off the instant the loop assumes is v jitter_s off; three samples
        # each taken somewhere in a window w after their SYNC put the line up to 2 v w off
        # (a node that samples late, like an emulator thread a loaded machine starves)
        bound = (self.max_m + 0.5 * self.accel_max * dt * (dt + dt2)
                 + (v if v > 0.0 else -v) * max(self.jitter_s, 2.0 * w))
        i = self._i
        self._sum += e - self._ring[i]
        self._ring[i] = e
        self._i = (i + 1) % self.window
        if self._n < self.window:
            self._n += 1
        self.mean = self._sum / self._n
        if self.max_m > 0.0 and abs(e) > bound:
            return True
        return (self.drift_max_m > 0.0 and self._n == self.window
                and abs(self.mean) > self.drift_max_m)


class FrozenPressure:
    """PRESSURE_FROZEN: P_A and P_B both repeat for ``cycles`` samples while the axis must
    move (the load pressure of a moving axis changes by more than the 0.5 kPa LSB, and a
    transducer's own noise does too)."""

    def __init__(self, cycles: int) -> None:
        self.cycles = cycles
        self.a = RepeatCounter()
        self.b = RepeatCounter()

    def check(self, p_a: float, p_b: float, moving: bool) -> bool:
        ra = self.a.feed(p_a)
        rb = self.b.feed(p_b)
        return self.cycles > 0 and moving and min(ra, rb) >= self.cycles


class PressureRange:
    """PRESSURE_IMPLAUSIBLE: a supply below ``supply_min`` (an all-zero reading, a dead
    transducer, a supply lost), or a chamber above the supply by more than ``margin``
    (a channel that is stuck high, swapped or scaled wrong)."""

    def __init__(self, supply_min_pa: float, margin_pa: float) -> None:
        self.supply_min_pa = supply_min_pa
        self.margin_pa = margin_pa

    def check(self, p_a: float, p_b: float, p_s: float) -> bool:
        if self.supply_min_pa > 0.0 and p_s < self.supply_min_pa:
            return True
        top = p_s + self.margin_pa
        return self.margin_pa > 0.0 and (p_a > top or p_b > top)


class Plausibility:
    """The five monitors of one axis, fed once per ACTIVE cycle by the supervisor
    (:meth:`ehs_rt.runtime.supervisor.Supervisor.check_plausibility`)."""

    def __init__(self, safety: SafetySettings, cycle_s: float) -> None:
        s = safety
        self.on = s.plausibility
        self.moving_velocity = s.moving_velocity
        self.settle_cycles = s.plausibility_settle_cycles
        self.frozen_position = FrozenPosition(s.frozen_position_cycles)
        self.innovation = Innovation(s.innovation_max, s.drift_window_cycles, s.drift_max,
                                     cycle_s, s.acceleration_max, s.sample_jitter)
        self.following_error_max = s.following_error_max
        self.frozen_pressure = FrozenPressure(s.frozen_pressure_cycles)
        self.pressure_range = PressureRange(s.supply_min, s.chamber_margin)
        self._active_for = 0
        self.detail = ""         #: what the last detection saw (set on the fault path only)

    def start(self) -> None:
        """ACTIVE begins (start-up, a reset): the observer was just seeded; forget the past."""
        self._active_for = 0
        self.frozen_position.repeats.clear()
        self.frozen_pressure.a.clear()
        self.frozen_pressure.b.clear()
        self.innovation.clear()

    def position(self, k: int, y: float, y_grid: float, x2_hat: float, x1d: float,
                 x1d_dot: float, window_s: float = 0.0) -> str:
        """The fresh LVDT sample of cycle ``k``: ``y`` [m] as sent, ``y_grid`` it carried
        to the cycle's deadline (the controller's grid; the same in lockstep), the
        observer's velocity ``x2_hat`` [m/s], the reference at the sample ``x1d`` [m],
        ``x1d_dot`` [m/s], the sample window ``window_s`` [s] after the SYNC it was taken
        in. Returns the fault's name, or "" (:data:`NONE`)."""
        if not self.on:
            return NONE
        self._active_for += 1
        moving = abs(x1d_dot) >= self.moving_velocity or abs(x2_hat) >= self.moving_velocity
        if self.frozen_position.check(y, moving):
            self.detail = (f"{self.frozen_position.repeats.run + 1} equal LVDT samples "
                           f"({y:.6f} m) while the axis must move ({x1d_dot:+.4f} m/s commanded)")
            return POSITION_FROZEN
        settled = self._active_for > self.settle_cycles
        if self.innovation.check(k, y_grid, x2_hat, window_s) and settled:
            inn = self.innovation
            self.detail = (f"LVDT {y:.6f} m, {inn.last * 1e3:+.3f} mm from the observer's "
                           f"prediction (mean over {inn.window} cycles {inn.mean * 1e3:+.4f} mm)")
            return POSITION_INNOVATION
        e = y - x1d
        if self.following_error_max > 0.0 and abs(e) > self.following_error_max:
            self.detail = f"|y - x1d| = {abs(e) * 1e3:.2f} mm"
            return FOLLOWING_ERROR
        return NONE

    def pressure(self, p_a: float, p_b: float, p_s: float, x1d_dot: float,
                 x2_hat: float) -> str:
        """A fresh Pressure sample [Pa]; returns the fault's name, or ""."""
        if not self.on:
            return NONE
        moving = abs(x1d_dot) >= self.moving_velocity or abs(x2_hat) >= self.moving_velocity
        if self.frozen_pressure.check(p_a, p_b, moving):
            self.detail = (f"P_A {p_a:.0f} Pa and P_B {p_b:.0f} Pa unchanged for "
                           f"{self.frozen_pressure.cycles + 1} samples while the axis moves")
            return PRESSURE_FROZEN
        if self.pressure_range.check(p_a, p_b, p_s):
            self.detail = f"P_A {p_a:.0f} Pa, P_B {p_b:.0f} Pa, P_S {p_s:.0f} Pa"
            return PRESSURE_IMPLAUSIBLE
        return NONE
