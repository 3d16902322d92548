"""The plant's integrator: eq. (5) with the section-4 disturbances, classical RK4.

Kernels over packed rows (:mod:`ehs_rt.physics.params`); the valve input u [V] is held
over each call. :mod:`ehs_rt.physics.valve` drives it through the spool,
:class:`ehs_rt.physics.plant.Plant` holds the state.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics.model import f1, f2, f3, s
from ehs_rt.physics.params import P_BETA, P_CT, P_M, P_VT


@njit
def n_substeps(dt: float, max_substep: float) -> int:
    """RK4 sub-steps for ``dt`` [s] of at most ``max_substep`` [s] each (at least one); the
    one rule of the offline sim, :class:`Plant` and the emulator, so they split alike."""
    return max(1, math.ceil(dt / max_substep - 1e-9))


@njit
def _derivative(x1: float, x2: float, x3: float, u: float, t: float, p: np.ndarray, d: np.ndarray):
    """Right-hand side of eq. (5) with the section-4 disturbances. Returns (x1', x2', x3')."""
    d1 = d[0] / p[P_M] * math.sin(d[1] * t)  # d1 = Delta1 / m
    d2 = -4.0 * p[P_BETA] * p[P_CT] / p[P_VT] * x3  # d2 = -4 beta_e A (Ct P_L) / (m Vt)
    dx1 = x2
    dx2 = x3 + f1(x2, p) + d1
    dx3 = f2(x3, s(u), p) * u + f3(x2, p) + d2
    return dx1, dx2, dx3


@njit
def rk4_axis(x: np.ndarray, i: int, u0: float, um: float, u1: float, t0: float, h: float,
             n_sub: int, p: np.ndarray, d: np.ndarray) -> None:
    """Advance axis ``i`` of ``x`` (n_axes, 3) in place from ``t0`` by ``n_sub`` classical
    RK4 sub-steps of ``h`` [s] (``p``, ``d``: the axis's packed plant and disturbance
    rows). The valve input [V] at each sub-step's start, middle and end is ``u0``, ``um``,
    ``u1`` (the stages' times; with ``n_sub > 1`` all three are one held value)."""
    a, b, c = x[i, 0], x[i, 1], x[i, 2]
    t = t0
    for _ in range(n_sub):
        k1a, k1b, k1c = _derivative(a, b, c, u0, t, p, d)
        k2a, k2b, k2c = _derivative(a + 0.5 * h * k1a, b + 0.5 * h * k1b, c + 0.5 * h * k1c, um, t + 0.5 * h, p, d)
        k3a, k3b, k3c = _derivative(a + 0.5 * h * k2a, b + 0.5 * h * k2b, c + 0.5 * h * k2c, um, t + 0.5 * h, p, d)
        k4a, k4b, k4c = _derivative(a + h * k3a, b + h * k3b, c + h * k3c, u1, t + h, p, d)
        a += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        b += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
        c += h / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
        t += h
    x[i, 0], x[i, 1], x[i, 2] = a, b, c


@njit
def rk4_advance(x: np.ndarray, u: np.ndarray, t0: float, dt: float, n_sub: int,
                params: np.ndarray, dist: np.ndarray) -> None:
    """Advance every axis of ``x`` (n_axes, 3) in place from ``t0`` by ``dt`` seconds.

    ``u`` (n_axes,) [V] is held constant; ``n_sub`` classical RK4 sub-steps of dt/n_sub.
    """
    h = dt / n_sub
    for i in range(x.shape[0]):
        ui = u[i]
        rk4_axis(x, i, ui, ui, ui, t0, h, n_sub, params[i], dist[i])


@njit
def disturbances(x: np.ndarray, t: float, params: np.ndarray, dist: np.ndarray,
                 out: np.ndarray) -> None:
    """True lumped disturbances d1 [m/s^2], d2 [m/s^3] into ``out`` (n_axes, 2)."""
    for i in range(x.shape[0]):
        p = params[i]
        out[i, 0] = dist[i, 0] / p[P_M] * math.sin(dist[i, 1] * t)
        out[i, 1] = -4.0 * p[P_BETA] * p[P_CT] / p[P_VT] * x[i, 2]
