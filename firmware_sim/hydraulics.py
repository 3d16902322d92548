"""The axis behind the valve node: the plant and its spool (``ehs_rt.physics``), driven by a
spool setpoint in % as the valve electronics see it.

The valve model is :mod:`ehs_rt.physics.valve` (``[valve]``: second-order spool lag or
the ideal valve, stroke and slew limits); the plant is the :class:`ehs_rt.physics.Plant`
it belongs to. This module adds what only the node has: the setpoint in % (100 % = u_max
V, the commanded voltage), and the injected stuck spool (held where it is, the plant fed
with that position). Spool positions are reported in % of the rated stroke.
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics import Plant
from ehs_rt.physics.integrator import n_substeps, rk4_axis
from ehs_rt.physics.params import P_UMAX
from ehs_rt.physics.valve import V_IDEAL, V_STROKE, XV, XV_DOT, advance_valve

# rows of the command block (2, n_axes): commanded u [V] (the setpoint), stuck (1.0: the
# spool does not move); and of the scalar block
CMD_U, CMD_STUCK = range(2)
K_T0, K_DT, K_HMAX = range(3)


@njit
def advance_hydraulics(x: np.ndarray, spool: np.ndarray, cmd: np.ndarray, k: np.ndarray,
                       params: np.ndarray, valve: np.ndarray, dist: np.ndarray) -> None:
    """Advance plant ``x`` and ``spool`` by ``k[K_DT]`` seconds from ``k[K_T0]`` in sub-steps
    of at most ``k[K_HMAX]`` with the command ``cmd[CMD_U]`` held
    (:func:`ehs_rt.physics.valve.advance_valve`); nothing for ``k[K_DT] <= 0``. A stuck
    spool (``cmd[CMD_STUCK, 0]``, the emulator's one axis) stays where it is and the plant
    integrates with that position held. Few, array-only arguments: numba's dispatch costs
    per argument."""
    dt = k[K_DT]
    if dt <= 0.0:
        return
    n_sub = n_substeps(dt, k[K_HMAX])
    if cmd[CMD_STUCK, 0] != 0.0:
        h = dt / n_sub
        for i in range(x.shape[0]):
            spool[i, XV_DOT] = 0.0
            xv = spool[i, XV]
            rk4_axis(x, i, xv, xv, xv, k[K_T0], h, n_sub, params[i], dist[i])
    else:
        advance_valve(x, spool, cmd[CMD_U], k[K_T0], dt, n_sub, params, valve, dist)


class Hydraulics:
    """Spool and plant of the valve-driven axis (axis 0 of ``plant``), advanced in place
    (allocation-free).

    :param plant: the true plant with its valve (``emu.plant``); its ``t`` is the
        emulator's simulated time.
    :param initial_pct: spool setpoint and position at start [% of the rated stroke].
    """

    def __init__(self, plant: Plant, initial_pct: float = 0.0) -> None:
        self.plant = plant
        self.ideal = bool(plant.valve[0, V_IDEAL])
        self.u_max = float(plant.params[0, P_UMAX])
        self._stroke = float(plant.valve[0, V_STROKE]) * self.u_max
        self._cmd = np.zeros((2, plant.n_axes))
        #: commanded spool input [V], view (n_axes,) (the setpoint in volts)
        self.command = self._cmd[CMD_U]
        #: spool held where it is (fault injection ``valve:stuck``), view (n_axes,): 1.0 stuck
        self.stuck = self._cmd[CMD_STUCK]
        #: spool state (n_axes, 2): position [V], velocity [V/s] (``plant.spool``)
        self.spool = plant.spool
        #: the plant's valve input [V] = the spool position, view (n_axes,)
        self.u = plant.spool[:, XV]
        self.command[:] = self._volts(initial_pct)
        self._place(self._clamp(self.command[0]))
        self._k = np.zeros(3)
        self._k[K_HMAX] = plant.max_substep
        self._args = (plant.x, plant.spool, self._cmd, self._k, plant.params, plant.valve,
                      plant.dist)
        #: calls of set_setpoint / set_stuck so far (what may have moved spool and u)
        self.changes = 0

    def _volts(self, pct: float) -> float:
        """Volts of a spool position or setpoint [%] (100 % = u_max)."""
        return pct * self.u_max / 100.0

    def _clamp(self, volts: float) -> float:
        return min(max(volts, -self._stroke), self._stroke)

    def _place(self, volts: float) -> None:
        """Spool of axis 0 at ``volts`` [V], at rest."""
        self.spool[0, XV] = volts
        self.spool[0, XV_DOT] = 0.0

    @property
    def spool_pct(self) -> float:
        """Spool position of axis 0 [% of the rated stroke]."""
        return float(self.spool[0, XV]) * 100.0 / self.u_max

    @property
    def setpoint_pct(self) -> float:
        """Spool setpoint of axis 0 [%] (what the valve electronics command)."""
        return float(self.command[0]) * 100.0 / self.u_max

    def set_setpoint(self, pct: float) -> None:
        """New spool setpoint [%] for axis 0, held until the next call (the ideal valve's
        spool is there at once)."""
        self.changes += 1
        self.command[0] = self._volts(pct)
        if self.ideal and not self.stuck[0]:
            self._place(self._clamp(self.command[0]))

    def set_stuck(self, stuck: bool, at_pct: float | None = None) -> None:
        """Freeze (or free) the spool, optionally at a given position [%]."""
        self.changes += 1
        self.stuck[0] = 1.0 if stuck else 0.0
        if stuck:
            at = self.spool[0, XV] if at_pct is None else self._volts(at_pct)
            self._place(self._clamp(at))
        elif self.ideal:
            self._place(self._clamp(self.command[0]))

    def set_step(self, dt: float) -> None:
        """Prepare the kernel block for a step of ``dt`` [s] from ``plant.t`` (none for
        ``dt <= 0``)."""
        k = self._k
        k[K_T0] = self.plant.t
        k[K_DT] = dt

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays of :func:`advance_hydraulics`, in its order (for fused kernels)."""
        return self._args

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` [s] with the present setpoint held."""
        if dt <= 0.0:
            return
        self.set_step(dt)
        advance_hydraulics(*self._args)
        self.plant.t += dt
