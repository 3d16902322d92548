"""What a simulated axis tracks and senses: the reference over a horizon at a control
rate, and the sensors' noise (:class:`ehs_rt.physics.sensor.SensorParams`). Shared by
:func:`ehs_rt.sim.run.simulate` and
:class:`ehs_rt.sim.batch.BatchSim`, so a batch of one is the single run to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ehs_rt.physics.sensor import SensorParams
from ehs_rt.reference import Reference, paper_reference

#: default horizon [s] per paper case
DEFAULT_DURATION = {1: 20.0, 2: 10.0}


@dataclass(frozen=True)
class TrackingSignals:
    """The sampled inputs of a run at t_k = k T: times [s], reference x1d [m] and its
    rate x1d_dot [m/s] (contiguous float arrays of one length), the sensors' noise
    (n, NNOISE): position [m], P_A, P_B, P_S [Pa] (:meth:`SensorParams.noise`)."""

    t: np.ndarray
    x1d: np.ndarray
    x1d_dot: np.ndarray
    noise: np.ndarray


@dataclass(frozen=True)
class Tracking:
    """One run's task: paper ``case`` (its trajectory and noise signal) or ``reference``,
    for ``duration`` [s] (None: the case's default) at the control ``rate`` [Hz], measured
    by ``sensors``."""

    case: int = 1
    rate: float = 1000.0
    duration: float | None = None
    reference: Reference | None = None
    sensors: SensorParams = field(default_factory=SensorParams)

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
        noise = self.sensors.noise(t, self.case)
        return TrackingSignals(t, np.ascontiguousarray(x1d, dtype=float),
                               np.ascontiguousarray(x1d_dot, dtype=float),
                               np.ascontiguousarray(noise))
