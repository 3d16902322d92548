"""The true plant: hydraulic axes behind their servo valves, advanced in place.

The state of all axes lives in preallocated arrays: ``x`` (n_axes, 3), columns x1 [m],
x2 [m/s], x3 [m/s^2], and the spool ``spool`` (n_axes, 2), xv [V], xv' [V/s]
(:mod:`ehs_rt.physics.valve`); :meth:`Plant.advance` integrates both with the command
held, in the RK4 sub-steps of :func:`n_substeps` (:mod:`ehs_rt.physics.integrator`).
"""

from __future__ import annotations

import numpy as np

from ehs_rt.physics.integrator import disturbances, n_substeps, rk4_advance, rk4_axis
from ehs_rt.physics.params import DisturbanceParams, PlantParams, pack_disturbance, pack_params
from ehs_rt.physics.valve import ValveParams, advance_valve, pack_valve

__all__ = ["Plant", "disturbances", "n_substeps", "rk4_advance", "rk4_axis"]


class Plant:
    """The hydraulic axis (or axes): true parameters, disturbances and state.

    :param params: true plant parameters (one, repeated, or one per axis).
    :param disturbance: Delta1 parameters.
    :param n_axes: number of axes when single parameter objects are given.
    :param max_substep: longest RK4 sub-step [s]; 1e-4 s agrees with 1e-5 s to ~3e-12 m.
    :param valve: the servo valve (one, repeated, or one per axis; default
        ``ValveParams()``, the 150 Hz second-order spool); ``ValveParams(spool_model=
        "ideal")`` is the paper's static valve.
    """

    def __init__(self, params: PlantParams | list[PlantParams] | None = None,
                 disturbance: DisturbanceParams | list[DisturbanceParams] | None = None,
                 n_axes: int = 1, max_substep: float = 1e-4,
                 valve: ValveParams | list[ValveParams] | None = None) -> None:
        params = params if params is not None else PlantParams()
        disturbance = disturbance if disturbance is not None else DisturbanceParams()
        valve = valve if valve is not None else ValveParams()
        for group in (params, valve):
            if isinstance(group, list):
                n_axes = len(group)
        self.params_obj = params
        self.params = pack_params(params, n_axes)
        self.dist = pack_disturbance(disturbance, n_axes)
        self.valve = pack_valve(valve, n_axes)
        if self.params.shape[0] != n_axes or self.dist.shape[0] != n_axes:
            raise ValueError(f"plant, disturbance and valve lists differ in length ({n_axes} axes)")
        self.n_axes = n_axes
        self.max_substep = max_substep
        self.x = np.zeros((n_axes, 3))
        #: spool state (n_axes, 2): xv [V], xv' [V/s]
        self.spool = np.zeros((n_axes, 2))
        self.t = 0.0
        self._d = np.zeros((n_axes, 2))

    def reset(self, x0: np.ndarray | None = None, t0: float = 0.0,
              xv0: np.ndarray | float = 0.0) -> None:
        """Set the state (default: at rest at 0), the spool (at ``xv0`` [V], at rest) and
        the time [s]."""
        self.x[:] = 0.0 if x0 is None else x0
        self.spool[:, 0] = xv0
        self.spool[:, 1] = 0.0
        self.t = t0

    def advance(self, dt: float, u: np.ndarray) -> None:
        """Integrate ``dt`` seconds with the command ``u`` (n_axes,) [V] held at the valve
        (already limited by the caller): spool and plant together."""
        if dt <= 0.0:
            return
        advance_valve(self.x, self.spool, u, self.t, dt, n_substeps(dt, self.max_substep),
                      self.params, self.valve, self.dist)
        self.t += dt

    def true_disturbances(self) -> np.ndarray:
        """(n_axes, 2) view: d1 [m/s^2] = xe1, d2 [m/s^3] = xe2 at the current time."""
        disturbances(self.x, self.t, self.params, self.dist, self._d)
        return self._d
