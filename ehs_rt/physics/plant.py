"""The true plant integrated with RK4 sub-steps, the input held between samples.

The state of all axes lives in one preallocated array ``x`` of shape ``(n_axes, 3)``
(columns x1 [m], x2 [m/s], x3 [m/s^2]); :meth:`Plant.advance` integrates it in place.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics.model import f1, f2, f3, s
from ehs_rt.physics.params import (
    P_BETA,
    P_CT,
    P_M,
    P_VT,
    DisturbanceParams,
    PlantParams,
    pack_disturbance,
    pack_params,
)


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
def rk4_advance(x: np.ndarray, u: np.ndarray, t0: float, dt: float, n_sub: int,
                params: np.ndarray, dist: np.ndarray) -> None:
    """Advance every axis of ``x`` (n_axes, 3) in place from ``t0`` by ``dt`` seconds.

    ``u`` (n_axes,) [V] is held constant; ``n_sub`` classical RK4 sub-steps of dt/n_sub.
    """
    h = dt / n_sub
    for i in range(x.shape[0]):
        p = params[i]
        d = dist[i]
        ui = u[i]
        a, b, c = x[i, 0], x[i, 1], x[i, 2]
        t = t0
        for _ in range(n_sub):
            k1a, k1b, k1c = _derivative(a, b, c, ui, t, p, d)
            k2a, k2b, k2c = _derivative(a + 0.5 * h * k1a, b + 0.5 * h * k1b, c + 0.5 * h * k1c, ui, t + 0.5 * h, p, d)
            k3a, k3b, k3c = _derivative(a + 0.5 * h * k2a, b + 0.5 * h * k2b, c + 0.5 * h * k2c, ui, t + 0.5 * h, p, d)
            k4a, k4b, k4c = _derivative(a + h * k3a, b + h * k3b, c + h * k3c, ui, t + h, p, d)
            a += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
            b += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
            c += h / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
            t += h
        x[i, 0], x[i, 1], x[i, 2] = a, b, c


@njit
def disturbances(x: np.ndarray, t: float, params: np.ndarray, dist: np.ndarray,
                 out: np.ndarray) -> None:
    """True lumped disturbances d1 [m/s^2], d2 [m/s^3] into ``out`` (n_axes, 2)."""
    for i in range(x.shape[0]):
        p = params[i]
        out[i, 0] = dist[i, 0] / p[P_M] * math.sin(dist[i, 1] * t)
        out[i, 1] = -4.0 * p[P_BETA] * p[P_CT] / p[P_VT] * x[i, 2]


class Plant:
    """The hydraulic axis (or axes): true parameters, disturbances and state.

    :param params: true plant parameters (one, repeated, or one per axis).
    :param disturbance: Delta1 parameters.
    :param n_axes: number of axes when single parameter objects are given.
    :param max_substep: longest RK4 sub-step [s]; 1e-4 s agrees with 1e-5 s to ~3e-12 m.
    """

    def __init__(self, params: PlantParams | list[PlantParams] | None = None,
                 disturbance: DisturbanceParams | list[DisturbanceParams] | None = None,
                 n_axes: int = 1, max_substep: float = 1e-4) -> None:
        params = params if params is not None else PlantParams()
        disturbance = disturbance if disturbance is not None else DisturbanceParams()
        if isinstance(params, list):
            n_axes = len(params)
        self.params_obj = params
        self.params = pack_params(params, n_axes)
        self.dist = pack_disturbance(disturbance, n_axes)
        self.n_axes = n_axes
        self.max_substep = max_substep
        self.x = np.zeros((n_axes, 3))
        self.t = 0.0
        self._d = np.zeros((n_axes, 2))

    def reset(self, x0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Set the state (default: at rest at 0) and the time [s]."""
        self.x[:] = 0.0 if x0 is None else x0
        self.t = t0

    def advance(self, dt: float, u: np.ndarray) -> None:
        """Integrate ``dt`` seconds with ``u`` [V] held (already limited by the caller)."""
        if dt <= 0.0:
            return
        rk4_advance(self.x, u, self.t, dt, n_substeps(dt, self.max_substep), self.params,
                    self.dist)
        self.t += dt

    def true_disturbances(self) -> np.ndarray:
        """(n_axes, 2) view: d1 [m/s^2] = xe1, d2 [m/s^3] = xe2 at the current time."""
        disturbances(self.x, self.t, self.params, self.dist, self._d)
        return self._d
