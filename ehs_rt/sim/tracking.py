"""What a simulated axis tracks and senses: the reference over a horizon at a control
rate, and the position sensor's noise. Shared by :func:`ehs_rt.sim.run.simulate` and
:class:`ehs_rt.sim.batch.BatchSim`, so a batch of one is the single run to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ehs_rt.physics.noise import paper_noise
from ehs_rt.reference import Reference, paper_reference

#: default horizon [s] per paper case
DEFAULT_DURATION = {1: 20.0, 2: 10.0}


def noise_signal(case: int, t: np.ndarray, enabled: bool = True,
                 white_m: float = 0.0) -> np.ndarray:
    """The paper's position-sensor noise [m] of ``case`` at the times t (zeros if disabled),
    plus white noise of standard deviation ``white_m`` [m] (seeded: the same every call)."""
    out = (np.fromiter((paper_noise(case, float(tk)) for tk in t), float, t.size) if enabled
           else np.zeros_like(t))
    if white_m > 0.0:
        out += white_m * np.random.default_rng(0).standard_normal(t.size)
    return out


@dataclass(frozen=True)
class PositionNoise:
    """The position sensor's noise in a simulated run (seeded: every run the same)."""

    #: the paper's noise signal of the case (section 4)
    paper: bool = True
    #: standard deviation [m] of white noise on top, as a real LVDT has
    white_m: float = 0.0


@dataclass(frozen=True)
class TrackingSignals:
    """The sampled inputs of a run at t_k = k T: times [s], reference x1d [m] and its
    rate x1d_dot [m/s], position noise [m] (contiguous float arrays of one length)."""

    t: np.ndarray
    x1d: np.ndarray
    x1d_dot: np.ndarray
    noise: np.ndarray


@dataclass(frozen=True)
class Tracking:
    """One run's task: paper ``case`` (its trajectory and noise signal) or ``reference``,
    for ``duration`` [s] (None: the case's default) at the control ``rate`` [Hz]."""

    case: int = 1
    rate: float = 1000.0
    duration: float | None = None
    reference: Reference | None = None
    noise: PositionNoise = field(default_factory=PositionNoise)

    @property
    def duration_s(self) -> float:
        """The horizon [s]: ``duration``, or the case's default."""
        return DEFAULT_DURATION[self.case] if self.duration is None else self.duration

    @property
    def period_s(self) -> float:
        """The control period T = 1 / rate [s]."""
        return 1.0 / self.rate

    def signals(self, fallback: Reference | None = None) -> TrackingSignals:
        """The sampled reference (``reference``, else ``fallback``, else the paper case's)
        and noise over the horizon."""
        n_steps = int(round(self.duration_s * self.rate))
        t = np.arange(n_steps) * self.period_s
        ref = self.reference or fallback or paper_reference(self.case)
        x1d, x1d_dot = ref.sample(t)
        noise = noise_signal(self.case, t, self.noise.paper, self.noise.white_m)
        return TrackingSignals(t, np.ascontiguousarray(x1d, dtype=float),
                               np.ascontiguousarray(x1d_dot, dtype=float),
                               np.ascontiguousarray(noise))
