"""The axis's sensors (``[sensors]``): what the controller is given of the true state.

One model for every program (``ehs-rt sim``, ``reproduce``, the batched simulation, the
emulator's LVDT and pressure nodes, hence ``demo`` and ``identify --emulate``)::

    y        = q(clamp(x1 + n_paper(t) + sigma_y w_y, +-lvdt_range_m), position_lsb_m)
    P_A, P_B = chamber pressures of P_L = m x3 / A (symmetric cylinder, in [Pr, Ps])
    P_X^     = q(clamp(P_X + sigma_p w_X, 0 .. pressure_range_pa), pressure_lsb_pa)  X = A, B, S
    x3^      = (P_A^ - P_B^) (A / m)_nominal      (5), what the controller computes

with ``q(v, lsb) = round_half_even(v / lsb) lsb`` (0: not quantised), n_paper the paper's
noise signal of the case (:mod:`ehs_rt.physics.noise`, ``paper_noise``) and w seeded
standard normal white noise: one stream for the position, one for the three pressures
(P_A, P_B, P_S of each sample in that order), both from ``seed``
(:meth:`SensorParams.position_rng`, :meth:`SensorParams.pressure_rng`). The default
LSBs are the DBC's scaling (LVDT_Position 10 nm, Pressure 500 Pa a count), so a sample
the offline loop computes is the value the controller decodes from the bus, bit for bit.

Kernels take the parameters packed into ``(NSEN,)`` float64 (:func:`pack_sensor`,
columns ``SN_*``) and call :func:`measure_position` and :func:`measure_pressures`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Self

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.config import ConfigError, param, validate
from ehs_rt.physics.model import chamber_pressures
from ehs_rt.physics.noise import paper_noise
from ehs_rt.physics.params import P_PS, PlantParams

#: LSBs of the DBC (LVDT_Position.Position 1e-8 m, Pressure.P_A/P_B/P_S 500 Pa a count)
DBC_POSITION_LSB_M, DBC_PRESSURE_LSB_PA = 1e-8, 500.0
#: highest pressure the DBC's 16-bit field carries [Pa]
DBC_PRESSURE_MAX_PA = 65535 * DBC_PRESSURE_LSB_PA

# Columns of the packed sensor row (NSEN,): position LSB [m] (0: none), measuring range
# [m], pressure LSB [Pa] (0: none), pressure range [Pa]
SN_POS_LSB, SN_POS_RANGE, SN_P_LSB, SN_P_RANGE = range(4)
NSEN = 4
# Columns of a noise array (n, NNOISE): position noise [m] (paper + white), white noise of
# P_A, P_B, P_S [Pa]
N_Y, N_PA, N_PB, N_PS = range(4)
NNOISE = 4

#: keys of older versions of ``[sensors]`` and what replaced them
RENAMED_KEYS = {"noise": "paper_noise = true/false and position_noise_m",
                "white_sigma_m": "position_noise_m", "pressure_sigma_pa": "pressure_noise_pa"}


@dataclass(frozen=True)
class SensorParams:
    """The axis's position and pressure transducers (``[sensors]``).

    Defaults: the paper's noise signal on, 0.5 um RMS of white position noise (a
    Temposonics R-series' 2 um resolution is 0.58 um RMS of quantisation alone, a 16-bit
    ADC over +-50 mm 0.44 um), 10 kPa RMS per pressure (0.03 % of a 35 MPa transducer's
    full scale), quantised to the DBC's LSBs (10 nm, 500 Pa).
    """

    paper_noise: bool = param(True, doc="add the paper's position-noise signal of the case (section 4)")
    position_noise_m: float = param(5e-7, "m", ge=0, le=1e-3,
                                    doc="RMS of the white position noise")
    pressure_noise_pa: float = param(1e4, "Pa", ge=0, le=1e7,
                                     doc="RMS of the white noise on each of P_A, P_B, P_S")
    position_lsb_m: float = param(DBC_POSITION_LSB_M, "m", ge=0,
                                  doc="position quantisation step; 0 = none (the DBC's: 1e-8 m)")
    pressure_lsb_pa: float = param(DBC_PRESSURE_LSB_PA, "Pa", ge=0,
                                   doc="pressure quantisation step; 0 = none (the DBC's: 500 Pa)")
    lvdt_range_m: float = param(2.0, "m", gt=0, le=2.0,
                                doc="measuring range; outside: OutOfRange bit, clamped")
    pressure_range_pa: float = param(DBC_PRESSURE_MAX_PA, "Pa", gt=0, le=DBC_PRESSURE_MAX_PA,
                                     doc="transducer full scale; a reading stays in 0 .. it")
    seed: int = param(0, "", ge=0, doc="seed of the white noise (the same seed: the same samples)")

    def __post_init__(self) -> None:
        validate(self, "sensors")
        for lsb, rng in (("position_lsb_m", "lvdt_range_m"),
                         ("pressure_lsb_pa", "pressure_range_pa")):
            if getattr(self, lsb) > getattr(self, rng):
                raise ConfigError(
                    f"[sensors] {lsb} = {getattr(self, lsb)!r} is larger than the range "
                    f"{rng} = {getattr(self, rng)!r}; valid: 0 to {getattr(self, rng)!r}")

    def replace(self, **changes: Any) -> Self:
        """A copy with some values changed (validated again)."""
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The parameters by key (the JSON of ``ehs-rt sim``)."""
        return {k: v for k, v in asdict(self).items() if k in SENSOR_KEYS}

    def position_rng(self) -> np.random.Generator:
        """The position's white-noise generator (a fresh one: the stream from its start)."""
        return np.random.default_rng(np.random.SeedSequence(self.seed).spawn(2)[0])

    def pressure_rng(self) -> np.random.Generator:
        """The pressures' white-noise generator (P_A, P_B, P_S of each sample in turn)."""
        return np.random.default_rng(np.random.SeedSequence(self.seed).spawn(2)[1])

    def noise(self, t: np.ndarray, case: int | None) -> np.ndarray:
        """The noise of samples at times ``t`` [s] (sample k at row k), (n, NNOISE): the
        position's (the paper's signal of ``case`` if ``paper_noise``, plus the white
        noise) and the white noise of P_A, P_B, P_S; the emulator's nodes draw the same."""
        n = t.size
        out = np.zeros((n, NNOISE))
        if self.paper_noise and case is not None:
            out[:, N_Y] = np.fromiter((paper_noise(case, float(tk)) for tk in t), float, n)
        if self.position_noise_m > 0.0:
            out[:, N_Y] += self.position_noise_m * self.position_rng().standard_normal(n)
        if self.pressure_noise_pa > 0.0:
            out[:, N_PA:] = self.pressure_noise_pa * self.pressure_rng().standard_normal((n, 3))
        return out


#: the model's own ``[sensors]`` keys (the emulator's nodes add theirs)
SENSOR_KEYS = tuple(SensorParams.__dataclass_fields__)
#: the paper's sensor (section 4, ``--gains paper``, ``ehs-rt reproduce``): its noise signal
#: alone, no white noise, not quantised
PAPER_SENSOR = {"paper_noise": True, "position_noise_m": 0.0, "pressure_noise_pa": 0.0,
                "position_lsb_m": 0.0, "pressure_lsb_pa": 0.0}


def pack_sensor(p: SensorParams) -> np.ndarray:
    """The kernels' row (NSEN,) of ``p``."""
    row = np.zeros(NSEN)
    row[SN_POS_LSB], row[SN_POS_RANGE] = p.position_lsb_m, p.lvdt_range_m
    row[SN_P_LSB], row[SN_P_RANGE] = p.pressure_lsb_pa, p.pressure_range_pa
    return row


def x3_per_pa(model: PlantParams) -> float:
    """A / m of the nominal plant [m/s^2 per Pa]: x3 = (P_A - P_B) A / m (5), the factor
    the daemon's loop computes x3 with."""
    return model.A / model.m


@njit
def quantise(v: float, lsb: float) -> float:
    """``v`` to the nearest multiple of ``lsb`` (half to even, as the DBC's codecs round);
    ``lsb`` 0: unchanged."""
    if lsb <= 0.0:
        return v
    return np.rint(v / lsb) * lsb


@njit
def measure_position(x1: float, noise: float, sensor: np.ndarray) -> tuple[float, bool]:
    """(y [m], out of range) of the LVDT: x1 + noise, clamped to the measuring range (a
    non-finite value reads as the range's end, out of range), quantised."""
    y = x1 + noise
    rng = sensor[SN_POS_RANGE]
    oor = not -rng <= y <= rng
    if oor or not math.isfinite(y):
        y = math.copysign(rng, y) if math.isfinite(y) else rng
        oor = True
    return quantise(y, sensor[SN_POS_LSB]), oor


@njit
def _transducer(p: float, noise: float, sensor: np.ndarray) -> float:
    v = p + noise
    if v < 0.0:
        v = 0.0
    elif v > sensor[SN_P_RANGE]:
        v = sensor[SN_P_RANGE]  # (NaN stays NaN: the codec then refuses it)
    return quantise(v, sensor[SN_P_LSB])


@njit
def measure_pressures(x3: float, noise_a: float, noise_b: float, noise_s: float,
                      params: np.ndarray, sensor: np.ndarray) -> tuple[float, float, float]:
    """(P_A, P_B, P_S) [Pa] as the transducers read them: the chamber pressures of the
    true x3 [m/s^2] and the supply pressure of the packed true plant ``params``, each plus
    its noise, within 0 .. the range, quantised."""
    pa, pb = chamber_pressures(x3, params)
    return (_transducer(pa, noise_a, sensor), _transducer(pb, noise_b, sensor),
            _transducer(params[P_PS], noise_s, sensor))


@njit
def measured_x3(pa: float, pb: float, per_pa: float) -> float:
    """x3 [m/s^2] the controller computes from the measured chamber pressures [Pa] with its
    nominal A / m (``per_pa``, :func:`x3_per_pa`), as the daemon's loop does (5)."""
    return (pa - pb) * per_pa


@njit
def measure(x: np.ndarray, noise: np.ndarray, params: np.ndarray, sensor: np.ndarray,
            per_pa: float) -> tuple[float, float]:
    """(y [m], x3 [m/s^2]) the controller gets of the true state ``x`` (x1, x2, x3) with the
    noise row ``noise`` (NNOISE,) (:meth:`SensorParams.noise`)."""
    y, _ = measure_position(x[0], noise[N_Y], sensor)
    pa, pb, _ps = measure_pressures(x[2], noise[N_PA], noise[N_PB], noise[N_PS], params, sensor)
    return y, measured_x3(pa, pb, per_pa)


class WhiteNoise:
    """Standard normal samples of one generator in the order it draws them, from a
    preallocated block refilled in place (the emulator's nodes, one sample at a time):
    the same numbers as one ``standard_normal(n)`` of a fresh generator."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._buf = np.empty(block)
        self._i = block

    def next(self) -> float:
        """The next sample."""
        if self._i >= self._buf.shape[0]:
            self._rng.standard_normal(out=self._buf)
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return float(v)
