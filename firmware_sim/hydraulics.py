"""The axis behind the valve: spool dynamics feeding the paper's plant (``ehs_rt.physics``).

The spool is a second-order lag from its setpoint r [%] to its position x [%]::

    x'' = wn^2 (r - x) - 2 zeta wn x'

integrated exactly (closed form) with r held, and the plant sees u = x u_max / 100 [V].
Over each RK4 sub-step the plant's input is the spool's exact mean over that sub-step, so
the plant integrator (``ehs_rt.physics.plant.rk4_advance``) is reused unchanged. With
``spool_model = "ideal"`` the plant is advanced by ``Plant.advance``'s integrator with u
held, exactly as the offline simulation does (the lockstep acceptance test relies on it).
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics import Plant
from ehs_rt.physics.params import P_UMAX
from ehs_rt.physics.plant import n_substeps, rk4_advance


@njit
def lag_coefficients(h: float, wn: float, zeta: float):
    """Transition matrix [[a11, a12], [a21, a22]] of e'' + 2 zeta wn e' + wn^2 e = 0 over
    ``h`` [s]: (e, e')(h) = A (e, e')(0), exact for every zeta > 0."""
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
    """Exact step of e'' + 2 zeta wn e' + wn^2 e = 0 over ``h`` [s] (e = x - r).

    Returns (e(h), e'(h), integral of e over [0, h]).
    """
    a11, a12, a21, a22 = lag_coefficients(h, wn, zeta)
    e1 = a11 * e0 + a12 * v0
    v1 = a21 * e0 + a22 * v0
    # wn^2 e = -e'' - 2 zeta wn e'  =>  integral of e = -(de' + 2 zeta wn de) / wn^2
    integral = -((v1 - v0) + 2.0 * zeta * wn * (e1 - e0)) / (wn * wn)
    return e1, v1, integral


# columns of the spool state (n_axes, 5): position [%], velocity [%/s], setpoint [%],
# stuck (1.0: the spool does not move), plant input u [V]; and of the kernel's scalar block
SP_POS, SP_VEL, SP_SET, SP_STUCK, SP_U = range(5)
K_T0, K_DT, K_HMAX, K_WN, K_ZETA, K_UMAX, K_IDEAL = range(7)


@njit
def advance_with_spool(x: np.ndarray, spool: np.ndarray, k: np.ndarray, params: np.ndarray,
                       dist: np.ndarray) -> None:
    """Advance plant ``x`` (n_axes, 3) and ``spool`` (n_axes, 5: ``SP_*``, setpoint held)
    by ``k[K_DT]`` seconds from ``k[K_T0]`` in sub-steps of at most ``k[K_HMAX]`` (spool lag
    wn ``k[K_WN]``, zeta ``k[K_ZETA]``; 100 % = ``k[K_UMAX]`` V); ``spool[:, SP_U]``
    receives the plant input [V]. Few, array-only arguments: numba's dispatch costs per
    argument.
    """
    t0, dt = k[K_T0], k[K_DT]
    n_sub = n_substeps(dt, k[K_HMAX])
    wn, zeta, u_max = k[K_WN], k[K_ZETA], k[K_UMAX]
    u_buf = spool[:, SP_U]
    h = dt / n_sub
    a11, a12, a21, a22 = lag_coefficients(h, wn, zeta)  # one h for every sub-step
    k_int = 2.0 * zeta * wn
    inv = 1.0 / (wn * wn * h)
    for j in range(n_sub):
        for i in range(x.shape[0]):
            r = spool[i, SP_SET]
            if spool[i, SP_STUCK] != 0.0:
                spool[i, SP_VEL] = 0.0
                mean = spool[i, SP_POS]
            else:
                e0, v0 = spool[i, SP_POS] - r, spool[i, SP_VEL]
                e1 = a11 * e0 + a12 * v0
                v1 = a21 * e0 + a22 * v0
                mean = r - ((v1 - v0) + k_int * (e1 - e0)) * inv  # exact mean over h
                spool[i, SP_POS] = r + e1
                spool[i, SP_VEL] = v1
            u = mean * u_max / 100.0
            u_buf[i] = min(max(u, -u_max), u_max)
        rk4_advance(x, u_buf, t0 + j * h, h, 1, params, dist)


@njit
def advance_hydraulics(x: np.ndarray, spool: np.ndarray, k: np.ndarray, params: np.ndarray,
                       dist: np.ndarray) -> None:
    """One step of :class:`Hydraulics` as :meth:`Hydraulics.set_step` left it in ``k``:
    nothing for ``k[K_DT] <= 0``; the ideal valve (``k[K_IDEAL]``) is ``Plant.advance``'s
    integrator with ``spool[:, SP_U]`` held; otherwise :func:`advance_with_spool`."""
    dt = k[K_DT]
    if dt <= 0.0:
        return
    if k[K_IDEAL] != 0.0:
        rk4_advance(x, spool[:, SP_U], k[K_T0], dt, n_substeps(dt, k[K_HMAX]), params, dist)
    else:
        advance_with_spool(x, spool, k, params, dist)


class Hydraulics:
    """Spool and plant of one valve-driven axis, advanced in place (allocation-free).

    :param plant: the true plant (``emu.plant``); its ``t`` is the emulator's simulated time.
    :param model: ``"second_order"`` or ``"ideal"``.
    :param natural_frequency_hz: spool natural frequency wn / 2 pi [Hz].
    :param damping: spool damping ratio zeta.
    :param initial_pct: spool position at start [%].
    """

    def __init__(self, plant: Plant, model: str = "second_order",
                 natural_frequency_hz: float = 5000.0, damping: float = 0.7,
                 initial_pct: float = 0.0) -> None:
        self.plant = plant
        self.ideal = model == "ideal"
        self.wn = 2.0 * math.pi * natural_frequency_hz
        self.zeta = damping
        n = plant.n_axes
        self.u_max = float(plant.params[0, P_UMAX])
        self._state = np.zeros((n, 5))
        self._state[:, SP_POS] = initial_pct
        self._state[:, SP_SET] = initial_pct
        #: spool state view (n_axes, 2): position [%], velocity [%/s]
        self.spool = self._state[:, SP_POS:SP_SET]
        #: spool setpoint view (n_axes,) [%] (what the valve electronics command)
        self.setpoint = self._state[:, SP_SET]
        #: spool held where it is (fault injection ``valve:stuck``), view (n_axes,): 1.0 stuck
        self.stuck = self._state[:, SP_STUCK]
        #: plant input during the last sub-step [V], view (n_axes,)
        self.u = self._state[:, SP_U]
        self.u[:] = np.clip(self.setpoint * self.u_max / 100.0, -self.u_max, self.u_max)
        self._k = np.zeros(7)
        self._k[K_HMAX] = plant.max_substep
        self._k[K_WN], self._k[K_ZETA], self._k[K_UMAX] = self.wn, self.zeta, self.u_max
        self._k[K_IDEAL] = 1.0 if self.ideal else 0.0
        #: calls of set_setpoint / set_stuck so far (what may have moved spool and u)
        self.changes = 0

    def _volts(self, pct: float) -> float:
        """Plant input [V] of a spool position [%] (100 % = u_max), limited to +-u_max."""
        return min(max(pct * self.u_max / 100.0, -self.u_max), self.u_max)

    @property
    def spool_pct(self) -> float:
        """Spool position of axis 0 [%]."""
        return float(self.spool[0, 0])

    def set_setpoint(self, pct: float) -> None:
        """New spool setpoint [%] for axis 0, held until the next call."""
        self.changes += 1
        self.setpoint[0] = pct
        if self.ideal and not self.stuck[0]:
            self.spool[0, 0] = pct
            self.spool[0, 1] = 0.0
            self.u[0] = self._volts(pct)

    def set_stuck(self, stuck: bool, at_pct: float | None = None) -> None:
        """Freeze (or free) the spool, optionally at a given position [%]."""
        self.changes += 1
        self.stuck[0] = 1.0 if stuck else 0.0
        if stuck and at_pct is not None:
            self.spool[0, 0] = at_pct
            self.spool[0, 1] = 0.0
        if self.ideal:
            pos = self.spool[0, 0] if stuck else self.setpoint[0]
            self.spool[0, 0] = pos
            self.u[0] = self._volts(pos)

    def set_step(self, dt: float) -> None:
        """Prepare the kernel block for a step of ``dt`` [s] from ``plant.t`` (none for
        ``dt <= 0``)."""
        k = self._k
        k[K_T0] = self.plant.t
        k[K_DT] = dt

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays of :func:`advance_hydraulics`, in its order (for fused kernels)."""
        plant = self.plant
        return plant.x, self._state, self._k, plant.params, plant.dist

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` [s] with the present setpoint held."""
        if dt <= 0.0:
            return
        self.set_step(dt)
        plant = self.plant
        advance_hydraulics(plant.x, self._state, self._k, plant.params, plant.dist)
        plant.t += dt
