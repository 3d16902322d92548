"""The controllers daemon and simulator call: :func:`make_controller` and :class:`Controller`.

    ctrl = make_controller("cfvftc-adc", n_axes=1, T=1e-3, model=PlantParams())
    ctrl.reset(y0, x3_0)
    u = ctrl.step(y, x3, x1d, x1d_dot, have_y, have_x3)   # ctrl.u, volts, in place

The step path (numba kernel or numpy twin) is chosen once, at construction.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ehs_rt._jit import HAVE_NUMBA
from ehs_rt.config import ConfigError
from ehs_rt.control.aeso import check_observer_rate
from ehs_rt.control.gains import ControllerGains, pack_gains
from ehs_rt.control.gains import NG
from ehs_rt.control.kernel import KIND_CF, KIND_PID, cf_step, pid_step
from ehs_rt.control.schedule import sigma_max
from ehs_rt.control.state import (NB, NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2,
                                  S_E1, S_E2, S_E3, S_FIRST, S_OMEGA1, S_OMEGA2, S_T, S_U,
                                  S_X1H, S_X2H, S_X3H, S_XE1H, S_XE2H, S_XI1, S_XI2, S_XI3,
                                  S_YPREV)
from ehs_rt.control.step_numpy import cf_step_numpy, pid_step_numpy
from ehs_rt.physics.params import PlantParams, pack_params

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
    ``u`` [V] (the last command). ``block`` is the one array behind all of them.
    """

    def __init__(self, name: str, n_axes: int, T: float, model: PlantParams | list[PlantParams],
                 gains: ControllerGains, backend: str) -> None:
        self.name = name
        self.spec = CONTROLLERS[name]
        self.n_axes = n_axes
        self.T = T
        self.model = model
        self.gains = gains
        self.backend = backend
        self._kind = self.spec.kind
        pid = self._kind == KIND_PID
        if backend == "numba":
            self._step = pid_step if pid else cf_step
        else:
            self._step = pid_step_numpy if pid else cf_step_numpy
        self.block = np.zeros((n_axes, NB))
        self.block[:, NS + NG:] = pack_params(model, n_axes)
        self.block[:, NS:NS + NG] = pack_gains(gains, T, self.spec.velocity_free,
                                               self.spec.adaptive,
                                               self.spec.disturbance_compensation,
                                               self.block[:, NS + NG:])
        self.state = self.block[:, :NS]
        self.packed_gains = self.block[:, NS:NS + NG]
        self.params = self.block[:, NS + NG:]
        self.u = self.block[:, S_U]
        self._true = np.ones(n_axes, dtype=np.bool_)
        self._fast = self._step
        if backend == "numba":
            self._fast = _entry_point(self._step, self.block, self._true)
        col = self.state.__getitem__
        self.x1_hat, self.x2_hat, self.xe1_hat = col((slice(None), S_X1H)), col((slice(None), S_X2H)), col((slice(None), S_XE1H))
        self.x3_hat, self.xe2_hat = col((slice(None), S_X3H)), col((slice(None), S_XE2H))
        self.alpha1, self.alpha2 = col((slice(None), S_ALPHA1)), col((slice(None), S_ALPHA2))
        self.alpha1_f, self.alpha2_f = col((slice(None), S_A1F)), col((slice(None), S_A2F))
        self.alpha1_f_dot, self.alpha2_f_dot = col((slice(None), S_A1FD)), col((slice(None), S_A2FD))
        self.xi1, self.xi2, self.xi3 = col((slice(None), S_XI1)), col((slice(None), S_XI2)), col((slice(None), S_XI3))
        self.e1, self.e2, self.e3 = col((slice(None), S_E1)), col((slice(None), S_E2)), col((slice(None), S_E3))
        self.omega1, self.omega2 = col((slice(None), S_OMEGA1)), col((slice(None), S_OMEGA2))
        self.reset(np.zeros(n_axes), np.zeros(n_axes))

    @property
    def t(self) -> float:
        """Schedule time [s] since :meth:`reset`; advances T per step."""
        return float(self.state[0, S_T])

    def reset(self, y0: np.ndarray, x3_0: np.ndarray) -> None:
        """Bumpless start from measured y0 [m] and x3_0 [m/s^2] (arrays (n_axes,)).

        Observers are seeded from the measurements (x2^ = xe1^ = xe2^ = 0), the command
        filters start at their inputs on the first step, xi = 0, schedule time t = 0.
        """
        self.state[:] = 0.0
        self.state[:, S_X1H] = y0
        self.state[:, S_YPREV] = y0
        self.state[:, S_X3H] = x3_0
        self.state[:, S_FIRST] = 1.0

    def step(self, y: np.ndarray, x3: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray,
             have_y: np.ndarray | None = None, have_x3: np.ndarray | None = None) -> np.ndarray:
        """One sample period: measurements in, ``self.u`` [V] out (saturated, in place).

        ``have_y`` / ``have_x3`` (bool (n_axes,), default all True): False makes that
        observer predict without innovation for this period.
        """
        hy = self._true if have_y is None else have_y
        hx = self._true if have_x3 is None else have_x3
        try:
            self._fast(self.block, y, x3, x1d, x1d_dot, hy, hx)
        except TypeError:  # not float64/bool C arrays: let numba's dispatcher convert
            self._step(self.block, y, x3, x1d, x1d_dot, hy, hx)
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


def _entry_point(kernel, block: np.ndarray, have: np.ndarray):
    """The compiled entry of ``kernel`` for float64/bool C arrays, skipping numba's per-call
    type dispatch (~0.5 us of a ~1.5 us call). Arguments of other types raise TypeError
    before anything runs, and :meth:`Controller.step` then falls back to the dispatcher."""
    z = np.zeros(block.shape[0])
    kernel(block.copy(), z, z, z, z, have, have)  # compile or load from cache
    for sig, overload in kernel.overloads.items():
        if all(getattr(a, "layout", "C") == "C" for a in sig):
            return overload.entry_point
    return kernel


def make_controller(name: str, n_axes: int = 1, T: float = 1e-3,
                    model: PlantParams | list[PlantParams] | None = None,
                    gains: ControllerGains | None = None, backend: str = "auto") -> Controller:
    """Build a named controller (see :data:`CONTROLLERS`) and check its sample rate.

    :param T: sample period [s].
    :param model: the controller's nominal plant parameters (default Table 1).
    :param gains: None gives the shipped, latency-robust defaults ``ControllerGains()``.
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
                        "(about 50 us a step instead of < 1 us)")
            _numpy_notice_given = True
    elif backend == "numba" and not HAVE_NUMBA:
        raise ConfigError("step backend 'numba' requested but numba cannot be imported")
    model = model if model is not None else PlantParams()
    if isinstance(model, list) and len(model) != n_axes:
        raise ConfigError(f"{len(model)} model parameter sets for n_axes = {n_axes}")
    ctrl = Controller(name, n_axes, T, model, gains if gains is not None else ControllerGains(),
                      backend)
    ctrl.validate_rate()
    return ctrl
