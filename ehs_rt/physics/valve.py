"""The servo valve between the command and the plant: the spool's dynamics (``[valve]``).

The spool position xv follows the commanded voltage u as a second-order lag::

    xv'' = wn^2 (u - xv) - 2 zeta wn xv'

with xv in volts-equivalent: 10 V = 100 % of the rated spool stroke = u_max of the plant
(``PlantParams.u_max``). The flow comes from the spool position as in eq. (6): the plant
integrates x3' = f2(x3, xv) xv + f3(x2) + d2 with s(xv) choosing the chamber the spool
opens to. ``spool_model = "ideal"`` is the paper's static valve, xv = u.

The spool travel is limited to ``stroke_limit_pct`` of the rated stroke (the spool sits
at its stop, velocity 0, while the command pushes past it) and, optionally, its speed to
``slew_limit_pct_per_ms`` (the pilot stage's flow limit). The low-frequency equivalent
delay of the lag is 2 zeta / wn (1.5 ms for the default 150 Hz, zeta 0.7).

Kernels take the parameters packed into ``(n_axes, NV)`` float64 (:func:`pack_valve`,
columns ``V_*``) and the spool state ``(n_axes, 2)``: xv [V], xv' [V/s] (columns ``XV``,
``XV_DOT``). :func:`advance_valve` moves the plant and the spool together over one held
command; the lag is integrated exactly (closed form) over each RK4 sub-step and the plant's
RK4 stages see the spool position at their own times. For an ideal valve it is the plant's
RK4 integrator with u held, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.config import ConfigError, param, validate
from ehs_rt.physics.params import P_UMAX
from ehs_rt.physics.integrator import rk4_axis

#: spool models of ``[valve] spool_model``
SPOOL_MODELS = ("second_order", "ideal")

# Column indices into the packed valve array (n_axes, NV): 1.0 for the ideal valve,
# wn [rad/s], zeta, stroke limit [fraction of rated], slew limit [rated strokes/s, 0: none]
V_IDEAL, V_WN, V_ZETA, V_STROKE, V_SLEW = range(5)
NV = 5
# Columns of the spool state (n_axes, 2): position xv [V], velocity xv' [V/s]
XV, XV_DOT = 0, 1


@dataclass(frozen=True)
class ValveParams:
    """The spool of a servo valve (``[valve]`` true, ``[model]`` nominal).

    Defaults: a G761-class valve, 150 Hz and zeta 0.7 (a 0-100 % step settles to 95 % in
    3 / (zeta wn) = 4.5 ms).
    """

    spool_model: str = param("second_order", choices=SPOOL_MODELS,
                             doc="second-order spool lag, or the paper's static valve")
    natural_frequency_hz: float = param(150.0, "Hz", gt=0, le=1e6,
                                        doc="spool natural frequency wn / (2 pi)")
    damping: float = param(0.7, "", gt=0, le=2.0, doc="spool damping ratio zeta")
    stroke_limit_pct: float = param(100.0, "%", gt=0, le=200.0,
                                    doc="spool travel limit, % of the rated stroke (u_max)")
    slew_limit_pct_per_ms: float = param(0.0, "%/ms", ge=0,
                                         doc="spool speed limit, % of the rated stroke per "
                                             "ms; 0 = none")

    def __post_init__(self) -> None:
        validate(self, "valve")

    @property
    def ideal(self) -> bool:
        """The paper's static valve (xv = u)?"""
        return self.spool_model == "ideal"

    @property
    def wn(self) -> float:
        """Natural frequency [rad/s]."""
        return 2.0 * math.pi * self.natural_frequency_hz

    @property
    def equivalent_delay_s(self) -> float:
        """Low-frequency equivalent delay 2 zeta / wn [s] of the lag (0 for ``ideal``)."""
        return 0.0 if self.ideal else 2.0 * self.damping / self.wn

    def as_dict(self) -> dict[str, float | str]:
        """The parameters by their ``[valve]`` keys (for JSON)."""
        return {"spool_model": self.spool_model,
                "natural_frequency_hz": self.natural_frequency_hz,
                "damping": self.damping, "stroke_limit_pct": self.stroke_limit_pct,
                "slew_limit_pct_per_ms": self.slew_limit_pct_per_ms}


#: the ``[valve]`` / ``[model]`` keys of :class:`ValveParams`
VALVE_KEYS = tuple(ValveParams.__dataclass_fields__)


def _row(v: ValveParams) -> tuple[float, ...]:
    return (1.0 if v.ideal else 0.0, v.wn, v.damping, v.stroke_limit_pct / 100.0,
            v.slew_limit_pct_per_ms * 10.0)  # %/ms -> rated strokes per s


def pack_valve(valve: ValveParams | list[ValveParams], n_axes: int = 1) -> np.ndarray:
    """Pack valves into a C-contiguous float64 array ``(n_axes, NV)`` for the kernels.

    A single ``ValveParams`` is repeated on every axis; a list gives one row per axis.
    :raises ConfigError: for a list whose length is not ``n_axes``.
    """
    if isinstance(valve, ValveParams):
        rows = [_row(valve)] * n_axes
    else:
        if len(valve) != n_axes:
            raise ConfigError(f"{len(valve)} valve parameter sets for n_axes = {n_axes}")
        rows = [_row(v) for v in valve]
    return np.ascontiguousarray(np.array(rows, dtype=np.float64).reshape(n_axes, NV))


@njit
def lag_coefficients(h: float, wn: float, zeta: float):
    """Transition matrix (a11, a12, a21, a22) of e'' + 2 zeta wn e' + wn^2 e = 0 over ``h``
    [s]: (e, e')(h) = A (e, e')(0), exact for every zeta > 0."""
    sig = zeta * wn
    ex = math.exp(-sig * h)
    if zeta < 1.0 - 1e-9:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        c, sw = math.cos(wd * h), math.sin(wd * h) / wd
    elif zeta > 1.0 + 1e-9:
        wd = wn * math.sqrt(zeta * zeta - 1.0)
        c, sw = math.cosh(wd * h), math.sinh(wd * h) / wd
    else:
        c, sw = 1.0, h  # the limits of cos(wd h) and sin(wd h) / wd as wd -> 0
    return ex * (c + sig * sw), ex * sw, -ex * wn * wn * sw, ex * (c - sig * sw)


@njit
def lag_step(e0: float, v0: float, h: float, wn: float, zeta: float):
    """Exact step of e'' + 2 zeta wn e' + wn^2 e = 0 over ``h`` [s] (e = xv - u).

    Returns (e(h), e'(h), integral of e over [0, h]).
    """
    a11, a12, a21, a22 = lag_coefficients(h, wn, zeta)
    e1 = a11 * e0 + a12 * v0
    v1 = a21 * e0 + a22 * v0
    # wn^2 e = -e'' - 2 zeta wn e'  =>  integral of e = -(de' + 2 zeta wn de) / wn^2
    integral = -((v1 - v0) + 2.0 * zeta * wn * (e1 - e0)) / (wn * wn)
    return e1, v1, integral


@njit
def advance_valve(x: np.ndarray, spool: np.ndarray, u: np.ndarray, t0: float, dt: float,
                  n_sub: int, params: np.ndarray, valve: np.ndarray, dist: np.ndarray) -> None:
    """Advance plant ``x`` (n_axes, 3) and ``spool`` (n_axes, 2: xv [V], xv' [V/s]) in place
    from ``t0`` by ``dt`` [s] with the command ``u`` (n_axes,) [V] held, in ``n_sub``
    RK4 sub-steps (:func:`ehs_rt.physics.integrator.n_substeps`).

    Second-order axes: the lag is solved exactly over each sub-step (closed form, u held)
    and rate- and stroke-limited; the plant's RK4 stages see the spool position at their
    own times (start, middle, end of the sub-step), so the coupled system keeps RK4's
    order. Ideal axes: xv = u limited to the stroke, the plant's RK4 with it held (bit for
    bit :func:`ehs_rt.physics.integrator.rk4_advance` when |u| is within the stroke).
    """
    h = dt / n_sub
    for i in range(x.shape[0]):
        p = params[i]
        d = dist[i]
        v = valve[i]
        rated = p[P_UMAX]
        xmax = v[V_STROKE] * rated
        ui = u[i]
        if v[V_IDEAL] != 0.0:
            xv = min(max(ui, -xmax), xmax)
            spool[i, XV] = xv
            spool[i, XV_DOT] = 0.0
            rk4_axis(x, i, xv, xv, xv, t0, h, n_sub, p, d)
            continue
        wn, zeta = v[V_WN], v[V_ZETA]
        vmax = v[V_SLEW] * rated
        a11, a12, a21, a22 = lag_coefficients(h, wn, zeta)  # one h for every sub-step
        b11, b12, _, _ = lag_coefficients(0.5 * h, wn, zeta)  # to the middle stage
        pos, vel = spool[i, XV], spool[i, XV_DOT]
        t = t0
        for _ in range(n_sub):
            e0 = pos - ui
            mid = ui + b11 * e0 + b12 * vel
            end = ui + a11 * e0 + a12 * vel
            v1 = a21 * e0 + a22 * vel
            if vmax > 0.0:
                step = vmax * h
                if abs(end - pos) > step:  # the spool runs at its speed limit
                    sgn = 1.0 if end > pos else -1.0
                    mid, end, v1 = pos + 0.5 * sgn * step, pos + sgn * step, sgn * vmax
                else:
                    mid = min(max(mid, pos - 0.5 * step), pos + 0.5 * step)
                    v1 = min(max(v1, -vmax), vmax)
            mid = min(max(mid, -xmax), xmax)
            if end > xmax or end < -xmax:  # at the stop
                end = xmax if end > 0.0 else -xmax
                v1 = 0.0
            rk4_axis(x, i, pos, mid, end, t, h, 1, p, d)
            pos, vel = end, v1
            t += h
        spool[i, XV] = pos
        spool[i, XV_DOT] = vel
