"""The identification experiment's controller: a conservative position loop around a hold
position plus a chirp and/or PRBS on the valve command (``[identify]``).

The position loop is the PID baseline of :mod:`ehs_rt.control` with low gains and the
load-pressure feedback that damps the hydraulic resonance (``kp``, ``ki``, ``kx3``; no
velocity feed-forward, no derivative); the excitation is added to its command after a
``settle_s`` hold. A soft stroke guard switches the excitation off while the position is
more than ``band_m`` from the hold position (on again within half of it); the
supervisor's ``[limits]`` stay the hard limits around it. The whole signal is computed at
construction: a step indexes an array and does scalar arithmetic, nothing more.

:class:`ExcitationController` satisfies the control loop's ``Controller`` protocol
(:class:`ehs_rt.runtime.loop.Controller`), so the experiment runs in the same loop, with
the same supervisor, as ``ehs-rt run``. Pure: no I/O, no clock (the step count is the
time).

Example ``[identify]``::

    [identify]
    duration_s = 8.0          # s, settle + excitation
    signal = "chirp+prbs"     # or "chirp", "prbs"
    chirp_amplitude_v = 1.0   # V above chirp_corner_hz (less below: about one pressure swing)
    prbs_amplitude_v = 0.5    # V
    band_m = 0.05             # m, the excitation pauses beyond this from the hold position
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehs_rt.config import ConfigError, param, validate
from ehs_rt.control import make_controller
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.params import PlantParams
from ehs_rt.reference import Reference

#: excitation signals of ``[identify] signal``
SIGNALS = ("chirp+prbs", "chirp", "prbs")
#: share of the excitation time the chirp takes in "chirp+prbs"
CHIRP_SHARE = 0.6


@dataclass(frozen=True)
class IdentifySettings:
    """``[identify]``: the excitation experiment of ``ehs-rt identify``."""

    duration_s: float = param(8.0, "s", gt=0, le=120, doc="experiment length: settle + excitation")
    settle_s: float = param(0.5, "s", ge=0, le=10, doc="hold with the position loop alone first")
    signal: str = param("chirp+prbs", choices=SIGNALS, doc="excitation on the valve command")
    chirp_f0_hz: float = param(1.0, "Hz", gt=0, le=1000, doc="chirp start frequency")
    chirp_f1_hz: float = param(250.0, "Hz", gt=0, le=1000, doc="chirp end frequency (below rate / 2)")
    chirp_amplitude_v: float = param(1.0, "V", gt=0, le=10, doc="chirp amplitude at and above chirp_corner_hz")
    chirp_corner_hz: float = param(20.0, "Hz", gt=0, le=1000,
                                   doc="below it the chirp amplitude falls with the frequency "
                                       "(about one pressure swing at every frequency)")
    prbs_amplitude_v: float = param(0.5, "V", gt=0, le=10, doc="PRBS amplitude")
    prbs_bit_s: float = param(1e-3, "s", gt=0, le=0.1, doc="PRBS bit length (a whole number of periods)")
    kp: float = param(4.0, "V/m", ge=0, le=1000, doc="position loop: proportional gain")
    ki: float = param(10.0, "V/(m s)", ge=0, le=1e5, doc="position loop: integral gain")
    kx3: float = param(0.01, "V s^2/m", ge=0, le=10, doc="position loop: load-pressure feedback (damping)")
    band_m: float = param(0.05, "m", gt=0, le=2, doc="the excitation pauses beyond this from the hold position")
    u_limit_v: float = param(5.0, "V", gt=0, le=10, doc="command limit during the experiment")
    range_safety_factor: float = param(3.0, "", ge=1, le=100,
                                       doc="[model_ranges] = value +- this x the 95 % "
                                           "half-interval (the intervals say how well the "
                                           "recording pins a value, not how far the model's "
                                           "structure is from the rig's)")

    def __post_init__(self) -> None:
        validate(self, "identify")
        if self.settle_s >= self.duration_s:
            raise ConfigError(f"[identify] settle_s = {self.settle_s!r} must be below "
                              f"duration_s = {self.duration_s!r}")
        if self.chirp_f0_hz >= self.chirp_f1_hz:
            raise ConfigError(f"[identify] chirp_f0_hz = {self.chirp_f0_hz!r} must be below "
                              f"chirp_f1_hz = {self.chirp_f1_hz!r}")

    def check_rate(self, T: float) -> None:
        """Refuse a chirp above the Nyquist frequency or a PRBS bit shorter than a period
        at the sample period ``T`` [s]."""
        if self.chirp_f1_hz >= 0.5 / T:
            raise ConfigError(f"[identify] chirp_f1_hz = {self.chirp_f1_hz:g} is invalid at "
                              f"{1 / T:g} Hz; valid: below {0.5 / T:g} Hz (half the rate)")
        if self.prbs_bit_s < T * (1 - 1e-9):
            raise ConfigError(f"[identify] prbs_bit_s = {self.prbs_bit_s:g} is invalid at "
                              f"{1 / T:g} Hz; valid: >= one period ({T:g} s)")


class Hold(Reference):
    """The reference of the experiment: x1d = 0, x1d' = 0 (the loop offsets it to the
    position measured when it goes ACTIVE: the hold position)."""

    kind = "hold"

    def sample(self, t):
        z = np.zeros_like(np.asarray(t, dtype=float))
        return z, z.copy()


def chirp(n: int, T: float, f0: float, f1: float, amplitude: float, corner: float) -> np.ndarray:
    """An exponential sweep from ``f0`` to ``f1`` [Hz] over ``n`` samples of ``T`` [s] [V]:
    amplitude ``amplitude`` [V] at frequencies >= ``corner`` [Hz], proportional to the
    frequency below it (the valve's flow integrates into pressure: one pressure swing)."""
    t = np.arange(n) * T
    length = n * T
    rate = math.log(f1 / f0) / length
    phase = 2.0 * math.pi * f0 * np.expm1(rate * t) / rate
    freq = f0 * np.exp(rate * t)
    return amplitude * np.minimum(freq / corner, 1.0) * np.sin(phase)


def prbs(n: int, T: float, bit_s: float, amplitude: float) -> np.ndarray:
    """A maximum-length binary sequence (+-``amplitude`` [V]) with bits of ``bit_s`` [s],
    ``n`` samples of ``T`` [s]."""
    from scipy.signal import max_len_seq

    per_bit = max(1, int(round(bit_s / T)))
    n_bits = -(-n // per_bit)
    order = max(4, int(math.ceil(math.log2(n_bits + 1))))
    seq = max_len_seq(order)[0][:n_bits].astype(float) * 2.0 - 1.0
    return amplitude * np.repeat(seq, per_bit)[:n]


def excitation_signal(s: IdentifySettings, T: float) -> np.ndarray:
    """The excitation [V] for every period from ACTIVE: zeros while settling, then the
    chirp and/or PRBS of ``s`` (``duration_s - settle_s`` long)."""
    s.check_rate(T)
    n_settle = int(round(s.settle_s / T))
    n = int(round(s.duration_s / T)) - n_settle
    parts = []
    if s.signal in ("chirp", "chirp+prbs"):
        n_chirp = n if s.signal == "chirp" else int(round(CHIRP_SHARE * n))
        parts.append(chirp(n_chirp, T, s.chirp_f0_hz, s.chirp_f1_hz, s.chirp_amplitude_v,
                           s.chirp_corner_hz))
    if s.signal in ("prbs", "chirp+prbs"):
        parts.append(prbs(n - sum(p.size for p in parts), T, s.prbs_bit_s, s.prbs_amplitude_v))
    return np.concatenate([np.zeros(n_settle), *parts])


class ExcitationController:
    """The experiment's controller for one axis (the loop's ``Controller`` protocol).

    ``u = clip(pid + excitation[k], +-u_limit_v)``: ``pid`` the baseline PID on the hold
    position with ``[identify]``'s gains, ``k`` the period since :meth:`reset` (ACTIVE).
    The input columns and estimates are the PID's. ``finished`` is True once the
    excitation has run out (the position loop alone holds the axis after it).

    :param T: sample period [s]. :param model: the nominal plant (x3 of the pressures,
        the PID's feed-forward scale).
    :raises ConfigError: a chirp above half the rate, a PRBS bit below one period.
    """

    name = "excitation"

    def __init__(self, settings: IdentifySettings, T: float, model: PlantParams) -> None:
        self.settings = settings
        self.T = T
        self.n_axes = 1
        gains = ControllerGains(kp=settings.kp, ki=settings.ki, kd=0.0, kff=0.0,
                                kx3=settings.kx3)
        self.pid = make_controller("pid", n_axes=1, T=T, model=model, gains=gains)
        self.signal = excitation_signal(settings, T)
        pid = self.pid
        self.y_in, self.x3_in = pid.y_in, pid.x3_in
        self.x1d_in, self.x1d_dot_in = pid.x1d_in, pid.x1d_dot_in
        self.have_y_in, self.have_x3_in = pid.have_y_in, pid.have_x3_in
        self.x2_hat, self.xe1_hat, self.x3_hat = pid.x2_hat, pid.xe1_hat, pid.x3_hat
        self.xe2_hat, self.e1 = pid.xe2_hat, pid.e1
        self.hold_in = pid.hold_in
        self.u = np.zeros(1)
        self.k = 0                #: periods since reset
        self.paused = 0           #: periods the stroke guard held the excitation off
        self._on = True
        self._band = settings.band_m
        self._lim = settings.u_limit_v

    @property
    def t(self) -> float:
        """Time since :meth:`reset` [s]."""
        return self.pid.t

    @property
    def finished(self) -> bool:
        """The excitation has run out."""
        return self.k >= self.signal.size

    def reset(self, y0: np.ndarray, x3_0: np.ndarray, t0: float = 0.0) -> None:
        """Start (ACTIVE): the PID from the measurements (schedule time ``t0`` [s]), the
        signal from its beginning."""
        self.pid.reset(y0, x3_0, t0)
        self.k = 0
        self.paused = 0
        self._on = True
        self.u[0] = 0.0

    def step_in_place(self) -> np.ndarray:
        """One period on the inputs in ``y_in`` ... ``have_x3_in``; returns ``u`` [V]."""
        u = float(self.pid.step_in_place()[0])
        k = self.k
        dev = abs(float(self.y_in[0]) - float(self.x1d_in[0]))
        if self._on and dev > self._band:
            self._on = False
        elif not self._on and dev < 0.5 * self._band:
            self._on = True
        if k < self.signal.size:
            if self._on:
                u += float(self.signal[k])
            else:
                self.paused += 1
        lim = self._lim
        self.u[0] = lim if u > lim else (-lim if u < -lim else u)
        self.k = k + 1
        return self.u
