"""The controllers daemon and simulator call: :func:`make_controller` and :class:`Controller`.

    ctrl = make_controller("cfvftc-adc", n_axes=1, T=1e-3, model=PlantParams())
    ctrl.reset(y0, x3_0)
    u = ctrl.step(y, x3, x1d, x1d_dot, have_y, have_x3)   # ctrl.u, volts, in place
    # or, allocation- and copy-free: write the input columns, then step
    ctrl.y_in[0] = y; ctrl.x3_in[0] = x3; ctrl.x1d_in[0] = x1d; ctrl.x1d_dot_in[0] = x1d_dot
    ctrl.have_y_in[0] = ctrl.have_x3_in[0] = 1.0
    ctrl.step_in_place()                                  # ctrl.u

The step path (numba kernel or numpy twin) is chosen once, at construction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import partial
from typing import Any, Callable

import numpy as np

from ehs_rt._jit import HAVE_NUMBA
from ehs_rt.config import ConfigError
from ehs_rt.control.aeso import check_observer_rate
from ehs_rt.control.gains import ControllerGains, design_gains, pack_gains
from ehs_rt.control.gains import NG
from ehs_rt.control.kernel import KIND_CF, KIND_PID, cf_step, load_and_step, pid_step
from ehs_rt.control.schedule import sigma_max
from ehs_rt.control.state import (N_INPUTS, NB, NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2,
                                  S_E1, S_E2, S_E3, S_FIRST, S_HAVE_X3, S_HAVE_Y, S_OMEGA1,
                                  S_OMEGA2, S_T, S_U, S_X1D_IN, S_X1DD_IN, S_X1H, S_X2H,
                                  S_X3_IN, S_X3H, S_XE1H, S_XE2H, S_XI1, S_XI2, S_XI3,
                                  S_Y_IN, S_YM, S_XV, S_ALPHA3, S_E4, S_HOLD)
from ehs_rt.control.step_numpy import NumpyStep
from ehs_rt.physics.params import PlantParams, pack_params
from ehs_rt.physics.valve import ValveParams

log = logging.getLogger("ehs_rt.control")


@dataclass(frozen=True)
class ControllerSpec:
    """What distinguishes the named controllers (section 4 of the paper)."""

    kind: int
    velocity_free: bool
    adaptive: bool
    disturbance_compensation: bool
    summary: str


#: name -> spec; the paper's three controllers and the industry baseline.
CONTROLLERS: dict[str, ControllerSpec] = {
    "cfvftc-adc": ControllerSpec(KIND_CF, True, True, True,
                                 "proposed: cascaded AESO with tanh-scheduled gains"),
    "cfvftc-dc": ControllerSpec(KIND_CF, True, False, True,
                                "cascaded LESO with constant bandwidths (leso_omega1/2)"),
    "cftc": ControllerSpec(KIND_CF, False, False, False,
                           "numerical velocity, no disturbance compensation"),
    "pid": ControllerSpec(KIND_PID, False, False, False,
                          "PID position loop with velocity feed-forward"),
}

_numpy_notice_given = False


class Controller:
    """A sampled controller over ``n_axes`` axes; all state in preallocated arrays.

    Attributes (views, shape (n_axes,)): ``x1_hat`` [m], ``x2_hat`` [m/s], ``xe1_hat``
    [m/s^2], ``x3_hat`` [m/s^2], ``xe2_hat`` [m/s^3], ``alpha1`` [m/s], ``alpha2`` [m/s^2],
    ``alpha1_f``, ``alpha2_f``, ``alpha1_f_dot``, ``alpha2_f_dot``, ``xi1``, ``xi2``,
    ``xi3``, ``e1`` [m], ``e2`` [m/s], ``e3`` [m/s^2], ``omega1``, ``omega2`` [rad/s],
    ``u`` [V] (the last command). Inputs of :meth:`step_in_place` (views to write):
    ``y_in`` [m], ``x3_in`` [m/s^2], ``x1d_in`` [m], ``x1d_dot_in`` [m/s], ``have_y_in``,
    ``have_x3_in`` (1.0 fresh sample, 0.0 predict only; 1.0 after construction).
    ``block`` is the one array behind all of them.
    """

    def __init__(self, name: str, n_axes: int, T: float, model: PlantParams | list[PlantParams],
                 gains: ControllerGains, backend: str,
                 valve: ValveParams | list[ValveParams] | None = None) -> None:
        self.name = name
        #: the nominal servo valve the controller assumes (``[model]``'s valve keys)
        self.valve = valve if valve is not None else ValveParams()
        self.spec = CONTROLLERS[name]
        self.n_axes = n_axes
        self.T = T
        self.model = model
        self.gains = gains
        self.backend = backend
        self._kind = self.spec.kind
        self.block = np.zeros((n_axes, NB))
        self.block[:, NS + NG:] = pack_params(model, n_axes)
        self.block[:, NS:NS + NG] = pack_gains(gains, T, self.spec.velocity_free,
                                               self.spec.adaptive,
                                               self.spec.disturbance_compensation,
                                               self.block[:, NS + NG:], self.valve)
        self.state = self.block[:, :NS]
        self.packed_gains = self.block[:, NS:NS + NG]
        self.params = self.block[:, NS + NG:]
        self.u = self.block[:, S_U]
        col = self.state.__getitem__
        self.y_in, self.x3_in = col((slice(None), S_Y_IN)), col((slice(None), S_X3_IN))
        self.x1d_in, self.x1d_dot_in = col((slice(None), S_X1D_IN)), col((slice(None), S_X1DD_IN))
        self.have_y_in, self.have_x3_in = col((slice(None), S_HAVE_Y)), col((slice(None), S_HAVE_X3))
        self.have_y_in[:] = self.have_x3_in[:] = 1.0
        self.x1_hat, self.x2_hat = col((slice(None), S_X1H)), col((slice(None), S_X2H))
        self.xe1_hat = col((slice(None), S_XE1H))
        self.x3_hat, self.xe2_hat = col((slice(None), S_X3H)), col((slice(None), S_XE2H))
        self.alpha1, self.alpha2 = col((slice(None), S_ALPHA1)), col((slice(None), S_ALPHA2))
        self.alpha1_f, self.alpha2_f = col((slice(None), S_A1F)), col((slice(None), S_A2F))
        self.alpha1_f_dot, self.alpha2_f_dot = col((slice(None), S_A1FD)), col((slice(None), S_A2FD))
        self.xi1, self.xi2, self.xi3 = col((slice(None), S_XI1)), col((slice(None), S_XI2)), col((slice(None), S_XI3))
        self.e1, self.e2, self.e3 = col((slice(None), S_E1)), col((slice(None), S_E2)), col((slice(None), S_E3))
        self.omega1, self.omega2 = col((slice(None), S_OMEGA1)), col((slice(None), S_OMEGA2))
        self.xv_hat, self.alpha3 = col((slice(None), S_XV)), col((slice(None), S_ALPHA3))
        self.e4 = col((slice(None), S_E4))
        #: 1.0: the next steps send no command (skipped deadlines): the valve keeps the last
        self.hold_in = col((slice(None), S_HOLD))
        self._true = np.ones(n_axes, dtype=np.bool_)
        self._run: Callable[[], Any]
        if backend == "numba":
            kernel = pid_step if self._kind == KIND_PID else cf_step
            self._run = partial(_entry_point(kernel, (self.block.copy(),)), self.block)
            z = np.zeros(n_axes)
            self._load = _entry_point(load_and_step, (self._kind, self.block.copy(), z, z, z, z,
                                                      self._true, self._true))
        else:
            self._run = NumpyStep(self._kind, self.block)
            self._load = None
        self.reset(np.zeros(n_axes), np.zeros(n_axes))

    @property
    def t(self) -> float:
        """Schedule time [s] since :meth:`reset`; advances T per step."""
        return float(self.state[0, S_T])

    def reset(self, y0: np.ndarray, x3_0: np.ndarray, t0: float = 0.0) -> None:
        """Bumpless start from measured y0 [m] and x3_0 [m/s^2] (arrays (n_axes,)).

        Observers are seeded from the measurements (x2^ = xe1^ = xe2^ = 0), the command
        filters start at their inputs on the first step, xi = 0, schedule time t = ``t0``
        [s] (0: the gain schedule starts again; a return to ACTIVE mid-run keeps its t).
        The input columns (``y_in`` ... ``have_x3_in``) are left as they are.
        """
        self.state[:, N_INPUTS:] = 0.0
        self.state[:, S_X1H] = y0
        self.state[:, S_YM] = y0
        self.state[:, S_X3H] = x3_0
        self.state[:, S_FIRST] = 1.0
        self.state[:, S_T] = t0

    def step_in_place(self) -> np.ndarray:
        """One sample period on the inputs already written into ``y_in`` ... ``have_x3_in``:
        no argument, no copy, no allocation; returns ``self.u`` [V] (saturated)."""
        self._run()
        return self.u

    def step(self, y: np.ndarray, x3: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray,
             have_y: np.ndarray | None = None, have_x3: np.ndarray | None = None) -> np.ndarray:
        """One sample period: measurements in, ``self.u`` [V] out (saturated, in place).

        ``have_y`` / ``have_x3`` (bool (n_axes,), default all True): False makes that
        observer predict with its last innovation held for this period. Copies the inputs into the
        input columns (one compiled call on the numba path), then steps.
        """
        hy = self._true if have_y is None else have_y
        hx = self._true if have_x3 is None else have_x3
        if self._load is None:
            self.y_in[:] = y
            self.x3_in[:] = x3
            self.x1d_in[:] = x1d
            self.x1d_dot_in[:] = x1d_dot
            self.have_y_in[:] = hy
            self.have_x3_in[:] = hx
            self._run()
            return self.u
        try:
            self._load(self._kind, self.block, y, x3, x1d, x1d_dot, hy, hx)
        except TypeError:  # not float64/bool C arrays: let numba's dispatcher convert
            load_and_step(self._kind, self.block, y, x3, x1d, x1d_dot, hy, hx)
        return self.u

    def validate_rate(self) -> None:
        """Raise :class:`ConfigError` if the discrete observer is unstable at this T."""
        if not self.spec.velocity_free:
            return
        g = self.gains
        if self.spec.adaptive:
            w1 = g.omega01 * sigma_max(g.delta11, g.delta31)
            w2 = g.omega02 * sigma_max(g.delta12, g.delta32)
            names = (f"omega01*(delta11+delta31) = {g.omega01:g}*{sigma_max(g.delta11, g.delta31):g}",
                     f"omega02*(delta12+delta32) = {g.omega02:g}*{sigma_max(g.delta12, g.delta32):g}")
        else:
            w1, w2 = g.leso_omega1, g.leso_omega2
            names = ("leso_omega1", "leso_omega2")
        for row in self.params:
            check_observer_rate(w1, w2, row[2] / row[0], self.T, names)


def _entry_point(kernel, args: tuple):
    """The compiled entry of ``kernel`` for float64/bool C arrays, skipping numba's per-call
    type dispatch (a third of a call: docs/design.md, "What the code's choices cost").
    ``args`` (scratch copies) compile or load it from the cache. Arguments of other types
    raise TypeError before anything runs, and :meth:`Controller.step` then falls back to
    the dispatcher."""
    import numba

    kernel(*args)
    return kernel.overloads[tuple(numba.typeof(a) for a in args)].entry_point


def make_controller(name: str, n_axes: int = 1, T: float = 1e-3,
                    model: PlantParams | list[PlantParams] | None = None,
                    gains: ControllerGains | None = None, backend: str = "auto",
                    valve: ValveParams | list[ValveParams] | None = None) -> Controller:
    """Build a named controller (see :data:`CONTROLLERS`) and check its sample rate.

    :param T: sample period [s].
    :param model: the controller's nominal plant parameters (default Table 1).
    :param valve: the controller's nominal servo valve (default ``ValveParams()``, the
        150 Hz second-order spool), kept as ``ctrl.valve``.
    :param gains: None gives the shipped gains for the nominal valve (``design_gains``).
    :param backend: ``"auto"`` (numba if importable), ``"numba"`` or ``"numpy"``.
    :raises ConfigError: unknown name or backend, bad n_axes or T, unstable observer rate.
    """
    global _numpy_notice_given
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}")
    if backend not in ("auto", "numba", "numpy"):
        raise ConfigError(f"unknown step backend {backend!r}; valid: 'auto', 'numba', 'numpy'")
    if not (isinstance(n_axes, int) and n_axes >= 1):
        raise ConfigError(f"n_axes = {n_axes!r} is invalid; valid: an integer >= 1")
    if not (T > 0.0 and np.isfinite(T)):
        raise ConfigError(f"sample period T = {T!r} s is invalid; valid: > 0 s")
    if backend == "auto":
        backend = "numba" if HAVE_NUMBA else "numpy"
        if backend == "numpy" and not _numpy_notice_given:
            log.warning("numba is not available: the controller runs its pure-numpy step "
                        "(tens of us a step instead of < 1 us)")
            _numpy_notice_given = True
    elif backend == "numba" and not HAVE_NUMBA:
        raise ConfigError("step backend 'numba' requested but numba cannot be imported")
    model = model if model is not None else PlantParams()
    if isinstance(model, list) and len(model) != n_axes:
        raise ConfigError(f"{len(model)} model parameter sets for n_axes = {n_axes}")
    if isinstance(valve, list) and len(valve) != n_axes:
        raise ConfigError(f"{len(valve)} valve parameter sets for n_axes = {n_axes}")
    if gains is None:
        gains = design_gains(valve[0] if isinstance(valve, list) else valve)
    ctrl = Controller(name, n_axes, T, model, gains, backend, valve)
    ctrl.validate_rate()
    return ctrl
