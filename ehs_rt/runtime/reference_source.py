"""Where the loop's reference comes from, and what its control time counts.

Two small strategies the loop chooses once:

- the **reference source**: a trajectory sampled on the cycle grid
  (:class:`TrajectorySource`), or Setpoint frames from a supervisor
  (:class:`SetpointSource`);
- the **control time** (``[loop] reference_time``): deadlines x T for a plant that moves
  with the wall clock (:class:`DeadlineTime`), or cycles run x T for a lockstep emulator,
  whose plant advances one T per SYNC (:class:`CycleTime`).

Pure: cycle indices and seconds in, reference values out; no clock, no CAN.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ehs_rt.runtime.rejoin import Rejoin
from ehs_rt.runtime.setpoint import SetpointReference


class ChunkedReference:
    """A trajectory's samples on the cycle grid, computed ``chunk`` cycles at a time with
    one vectorised ``sample`` call (a table look-up per cycle costs a fraction of a scalar
    ``evaluate``, and no per-cycle arrays; figures in docs/daemon.md). The loop calls
    :meth:`fill` for the next cycle after its command went out, so a refill (the one
    expensive call, every ``chunk`` cycles) stays off the sample-to-command path;
    :meth:`at` refills itself only after a jump out of the chunk (skipped deadlines)."""

    def __init__(self, reference: Any, T: float, chunk: int = 1024) -> None:
        self.reference = reference
        self.T = T
        self.chunk = chunk
        self._i = np.arange(chunk, dtype=float)
        self.base = 0
        self.x, self.v = reference.sample(self._i * T)

    def fill(self, i: int) -> None:
        """Make sure control time i T is in the chunk (a refill starts the chunk at i)."""
        if not 0 <= i - self.base < self.chunk:
            self.base = i
            self.x, self.v = self.reference.sample((i + self._i) * self.T)

    def at(self, i: int) -> tuple[float, float]:
        """x1d [m], x1d' [m/s] at control time i T."""
        self.fill(i)
        j = i - self.base
        return float(self.x[j]), float(self.v[j])


class TrajectorySource:
    """A trajectory (``evaluate(t)`` / ``sample(t)``, t [s] since ACTIVE), offset to start
    at the measured position; after an automatic reset the :class:`Rejoin` offset leads
    the axis back onto it.

    :param T: control period [s].
    """

    follows_setpoints = False

    def __init__(self, reference: Any, T: float, rejoin: Rejoin) -> None:
        self.reference = reference
        self.table = ChunkedReference(reference, T)
        self.rejoin = rejoin
        self.offset = 0.0   #: measured position at ACTIVE minus the trajectory's start [m]
        self.late_s = 0.0   #: the ACTIVE cycle's sample lateness [s]: trajectory t = 0

    def start(self, k: int, y: float, late_s: float) -> None:
        """ACTIVE at cycle ``k`` with position ``y`` [m], sampled ``late_s`` [s] after t_k
        (0 when the samples are not taken at the SYNC)."""
        self.late_s = late_s
        x1d0, _ = self.reference.evaluate(0.0)
        self.offset = y - x1d0

    def at(self, i: int) -> tuple[float, float]:
        """x1d [m], x1d' [m/s] at control period ``i`` since ACTIVE, on the t_k grid."""
        x1d, x1d_dot = self.table.at(i)
        x1d -= self.late_s * x1d_dot
        if self.rejoin.left:  # after an automatic reset (ehs_rt.runtime.rejoin)
            return self.rejoin.add(i, x1d + self.offset, x1d_dot)
        return x1d + self.offset, x1d_dot

    def prefetch(self, i: int) -> None:
        """Have period ``i`` ready (called after the command went out)."""
        self.table.fill(i)

    def receive(self, k: int, position: float, velocity: float) -> None:
        """A Setpoint frame: not followed by a trajectory."""

    def timed_out(self, k: int) -> bool:
        """A trajectory never times out."""
        return False

    def warm_up(self) -> None:
        """Touch the table once before t_0."""
        self.table.at(0)


class SetpointSource:
    """Setpoint frames (:class:`SetpointReference`: clamped, rate-limited, timed out)."""

    follows_setpoints = True

    def __init__(self, reference: SetpointReference) -> None:
        self.reference = reference

    def start(self, k: int, y: float, late_s: float) -> None:
        """ACTIVE at cycle ``k``: the reference holds the measured position ``y`` [m]."""
        self.reference.start(k, y)

    def at(self, i: int) -> tuple[float, float]:
        """One period on: x1d [m], x1d' [m/s] slewed towards the last setpoint."""
        ref = self.reference
        ref.advance()
        return ref.x1d, ref.x1d_dot

    def prefetch(self, i: int) -> None:
        """Nothing to prepare."""

    def receive(self, k: int, position: float, velocity: float) -> None:
        """A valid Setpoint frame in cycle ``k`` (PositionRef [m], VelocityRef [m/s])."""
        self.reference.receive(k, position, velocity)

    def timed_out(self, k: int) -> bool:
        """No Setpoint for ``[setpoint] timeout_s``."""
        return self.reference.timed_out(k)

    def warm_up(self) -> None:
        """Nothing to warm."""


def make_source(reference: Any, T: float, rejoin: Rejoin) -> TrajectorySource | SetpointSource:
    """The source for ``reference``: Setpoint frames or a trajectory."""
    if isinstance(reference, SetpointReference):
        return SetpointSource(reference)
    return TrajectorySource(reference, T, rejoin)


class _Time:
    """Control time: ``T`` [s] per period; ``wall_per_plant``: wall-clock seconds per
    second of plant time (``[loop] time_scale``, from the periods)."""

    wall_plant = True

    def __init__(self, T: float = 1e-3, wall_per_plant: float = 1.0) -> None:
        self.T = T
        self.wall_per_plant = wall_per_plant


class DeadlineTime(_Time):
    """``reference_time = "deadline"``: control time counts deadlines (a plant on the wall
    clock moved on during a skipped one; the controller predicts over it)."""

    wall_plant = True

    @staticmethod
    def index(k: int, cycles: int) -> int:
        """Control periods of deadline ``k``: k."""
        return k


class CycleTime(_Time):
    """``reference_time = "cycle"``: control time counts the cycles run (a lockstep
    emulator's plant advances one T per SYNC; a skipped deadline sends none)."""

    wall_plant = False

    @staticmethod
    def index(k: int, cycles: int) -> int:
        """Control periods of the cycle after ``cycles`` cycles run: cycles."""
        return cycles


#: either control time
ControlTime = DeadlineTime | CycleTime


def make_time(reference_time: str, T: float = 1e-3, wall_per_plant: float = 1.0
              ) -> ControlTime:
    """The control time ``[loop] reference_time`` names (``T`` [s] per period)."""
    return (CycleTime if reference_time == "cycle" else DeadlineTime)(T, wall_per_plant)
