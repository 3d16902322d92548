"""The LVDT and pressure nodes: sample the true plant, add noise, hand values to the codec.

Quantisation is the codec's (the DBC scaling: 10 nm per LVDT count, 0.5 kPa per pressure
count); the values kept here (``y``, ``p_a`` ...) are before quantisation.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt.physics import chamber_pressures
from ehs_rt.physics.noise import paper_noise
from ehs_rt.physics.params import P_PS
from firmware_sim.config import SensorConfig
from firmware_sim.faults import NodeFaults

_BLOCK = 4096  # white-noise samples drawn at a time (refilled in place)


class WhiteNoise:
    """Standard normal samples from a preallocated block, refilled in place when used up."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf = np.empty(_BLOCK)
        self._i = _BLOCK

    def next(self) -> float:
        if self._i >= _BLOCK:
            self._rng.standard_normal(out=self._buf)
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return float(v)


class LvdtNode:
    """Position transducer: y = x1 + noise, clamped to the measuring range.

    :param cfg: ``[sensors]``.
    :param faults: this node's injected faults (freeze, sensorfault use the values here).
    """

    def __init__(self, cfg: SensorConfig, faults: NodeFaults, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.faults = faults
        self._white = WhiteNoise(rng)
        self.y = 0.0  #: last measured position [m] before quantisation
        self.out_of_range = False
        self.sensor_fault = False

    def noise(self, t: float) -> float:
        """Position noise [m] at simulated time ``t`` [s]."""
        kind = self.cfg.noise
        if kind == "paper":
            return paper_noise(self.cfg.noise_case, t)
        if kind == "white":
            return self.cfg.white_sigma_m * self._white.next()
        return 0.0

    def sample(self, t: float, x1: float) -> float:
        """Measure at ``t`` [s] with true position ``x1`` [m]; returns y [m]."""
        y = x1 + self.noise(t)
        rng = self.cfg.lvdt_range_m
        self.out_of_range = not -rng <= y <= rng
        if self.out_of_range or not math.isfinite(y):
            y = math.copysign(rng, y) if math.isfinite(y) else rng
            self.out_of_range = True
        self.sensor_fault = False
        if self.faults.any:
            (y,) = self.faults.frozen(t, (y,))
            self.sensor_fault = self.faults.active("sensorfault", t) is not None
        self.y = y
        return y


class PressureNode:
    """Chamber pressures P_A, P_B from the load pressure (symmetric cylinder) and P_S.

    :param params: one packed plant-parameter row (``Plant.params[0]``).
    """

    def __init__(self, cfg: SensorConfig, faults: NodeFaults, params: np.ndarray,
                 rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.faults = faults
        self.params = params
        self._white = WhiteNoise(rng)
        self.p_a = self.p_b = 0.0  #: last measured chamber pressures [Pa]
        self._ps = float(params[P_PS])
        self.p_s = self._ps  #: last measured supply pressure [Pa]

    def sample(self, t: float, x3: float) -> tuple[float, float, float]:
        """Measure at ``t`` [s] with true x3 = A P_L / m [m/s^2]; returns (P_A, P_B, P_S) [Pa]."""
        pa, pb = chamber_pressures(x3, self.params)
        pa, pb, ps = float(pa), float(pb), self._ps
        sigma = self.cfg.pressure_sigma_pa
        if sigma > 0.0:
            pa += sigma * self._white.next()
            pb += sigma * self._white.next()
            ps += sigma * self._white.next()
        # a transducer cannot read below 0 Pa (the frame is unsigned)
        pa, pb, ps = max(pa, 0.0), max(pb, 0.0), max(ps, 0.0)
        if self.faults.any:
            pa, pb, ps = self.faults.frozen(t, (pa, pb, ps))
        self.p_a, self.p_b, self.p_s = pa, pb, ps
        return pa, pb, ps
