"""The offline closed loop: sampled controller, servo valve and RK4 plant, sensors (noise,
quantisation: :mod:`ehs_rt.physics.sensor`), bus latency.

Latency D (the emulator models it the same way): the command computed from the samples at
t_k becomes the spool's input at t_k + D and is held until t_{k+1} + D, so with
D = n T + r the valve and plant run [t_k, t_k + r) on u_{k-n-1} and [t_k + r, t_{k+1}) on
u_{k-n} (u = 0 before the first); :func:`ehs_rt.physics.valve.advance_valve` moves spool
and plant together.
:func:`run_loop` is one compiled function (``ehs-rt bench sim`` times it); :func:`run_loop_python`
does the same with ``Controller.step`` and ``Plant.advance`` (the numpy path, and the
cross-check of the compiled loop).
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.control.kernel import control_step
from ehs_rt.control.state import (NS, S_HAVE_X3, S_HAVE_Y, S_OMEGA1, S_OMEGA2, S_U, S_X1D_IN,
                                  S_X1DD_IN, S_X1H, S_X2H, S_X3_IN, S_X3H, S_XE1H, S_XE2H,
                                  S_Y_IN)
from ehs_rt.physics.integrator import disturbances, n_substeps
from ehs_rt.physics.sensor import measure
from ehs_rt.physics.valve import XV, advance_valve

# Channels of the record array (n_steps, n_axes, NREC), all at the sample times t_k
# (xv: the spool position [V]).
(R_X1, R_X2, R_X3, R_XE1, R_XE2, R_Y, R_U, R_X1H, R_X2H, R_XE1H, R_X3H, R_XE2H,
 R_OMEGA1, R_OMEGA2, R_XV) = range(15)
NREC = 15
CHANNELS = ("x1", "x2", "x3", "xe1", "xe2", "y", "u", "x1_hat", "x2_hat", "xe1_hat",
            "x3_hat", "xe2_hat", "omega1", "omega2", "xv")


def delay_split(latency: float, T: float) -> tuple[int, float]:
    """D = n T + r with 0 <= r < T: returns (n, r)."""
    n = int(math.floor(latency / T + 1e-12))
    r = latency - n * T
    if r < 1e-12 * T:
        r = 0.0
    return n, r


@njit
def _record(rec, k, x, spool, cstate, d):
    """True state, spool, disturbances, measurement and the estimates the step at t_k uses."""
    for i in range(x.shape[0]):
        r = rec[k, i]
        r[0], r[1], r[2], r[3], r[4] = x[i, 0], x[i, 1], x[i, 2], d[i, 0], d[i, 1]
        s = cstate[i]
        r[5] = s[S_Y_IN]
        r[7], r[8], r[9], r[10], r[11] = s[S_X1H], s[S_X2H], s[S_XE1H], s[S_X3H], s[S_XE2H]
        r[12], r[13] = s[S_OMEGA1], s[S_OMEGA2]
        r[R_XV] = spool[i, XV]


@njit
def write_inputs(cstate, x, noise, pparams, sensor, per_pa, x1d, x1d_dot):
    """The controller's inputs of every axis at t_k (every sample arrives): y [m] and x3
    [m/s^2] as the sensors measure the true state ``x`` with the noise row ``noise``
    (:func:`ehs_rt.physics.sensor.measure`: the packed true plants ``pparams``, the packed
    sensor ``sensor``, each axis's nominal A / m ``per_pa``), x1d [m], x1d' [m/s]."""
    for i in range(x.shape[0]):
        s = cstate[i]
        s[S_Y_IN], s[S_X3_IN] = measure(x[i], noise, pparams[i], sensor, per_pa[i])
        s[S_X1D_IN] = x1d
        s[S_X1DD_IN] = x1d_dot


@njit
def hold_period(x, spool, hist, k, t, T, delay_n, delay_r, ua, pparams, vparams,
                dist, max_substep):
    """Valve and plant over [t_k, t_k + T) under the delayed commands: ``hist`` (L, n_axes)
    holds command k at row k mod L (L >= delay_n + 2); u = 0 before the first; ``ua``
    (n_axes,) is scratch."""
    L = hist.shape[0]
    na = x.shape[0]
    if delay_r > 0.0:
        j = k - delay_n - 1
        for i in range(na):
            ua[i] = hist[j % L, i] if j >= 0 else 0.0
        advance_valve(x, spool, ua, t, delay_r, n_substeps(delay_r, max_substep), pparams,
                      vparams, dist)
    j = k - delay_n
    for i in range(na):
        ua[i] = hist[j % L, i] if j >= 0 else 0.0
    rest = T - delay_r
    advance_valve(x, spool, ua, t + delay_r, rest, n_substeps(rest, max_substep), pparams,
                  vparams, dist)


@njit
def run_loop(kind, block, T, x, spool, pparams, vparams, dist, max_substep, sensor, per_pa,
             noise, x1d, x1d_dot, delay_n, delay_r, rec):
    """Run ``noise.shape[0]`` periods; writes ``rec`` (estimates as used at each t_k).

    ``x`` (n_axes, 3) and ``spool`` (n_axes, 2) are the plant's and valve's state
    (:class:`ehs_rt.physics.plant.Plant`), ``vparams`` the packed valve, ``sensor``,
    ``per_pa`` and ``noise`` (n_steps, NNOISE) the sensors (:func:`write_inputs`)."""
    n_steps = noise.shape[0]
    na = x.shape[0]
    hist = np.zeros((delay_n + 2, na))
    u = block[:, S_U]
    cstate = block[:, :NS]
    cstate[:, S_HAVE_Y] = 1.0  # every sample arrives (the kernel never writes the flags)
    cstate[:, S_HAVE_X3] = 1.0
    ua = np.zeros(na)
    d = np.zeros((na, 2))
    L = delay_n + 2
    for k in range(n_steps):
        t = k * T
        write_inputs(cstate, x, noise[k], pparams, sensor, per_pa, x1d[k], x1d_dot[k])
        disturbances(x, t, pparams, dist, d)
        _record(rec, k, x, spool, cstate, d)
        control_step(kind, block)
        for i in range(na):
            rec[k, i, R_U] = u[i]
            hist[k % L, i] = u[i]
        hold_period(x, spool, hist, k, t, T, delay_n, delay_r, ua, pparams, vparams,
                    dist, max_substep)


def run_loop_python(ctrl, plant, sensor: np.ndarray, per_pa: np.ndarray, noise: np.ndarray,
                    x1d: np.ndarray, x1d_dot: np.ndarray, latency: float,
                    rec: np.ndarray) -> None:
    """:func:`run_loop` written with ``ctrl.step_in_place`` and ``plant.advance`` (any
    backend)."""
    T = ctrl.T
    n, r = delay_split(latency, T)
    na = ctrl.n_axes
    hist = np.zeros((n + 2, na))
    L = n + 2
    zero = np.zeros(na)
    ctrl.have_y_in.fill(1.0)  # every sample arrives
    ctrl.have_x3_in.fill(1.0)
    for k in range(noise.shape[0]):
        t = k * T
        for i in range(na):
            ctrl.y_in[i], ctrl.x3_in[i] = measure(plant.x[i], noise[k], plant.params[i],
                                                  sensor, per_pa[i])
        d = plant.true_disturbances()
        rec[k, :, R_X1:R_X3 + 1] = plant.x
        rec[k, :, R_XE1], rec[k, :, R_XE2] = d[:, 0], d[:, 1]
        rec[k, :, R_Y] = ctrl.y_in
        rec[k, :, R_XV] = plant.spool[:, XV]
        for ch, arr in ((R_X1H, ctrl.x1_hat), (R_X2H, ctrl.x2_hat), (R_XE1H, ctrl.xe1_hat),
                        (R_X3H, ctrl.x3_hat), (R_XE2H, ctrl.xe2_hat),
                        (R_OMEGA1, ctrl.omega1), (R_OMEGA2, ctrl.omega2)):
            rec[k, :, ch] = arr
        ctrl.x1d_in.fill(x1d[k])
        ctrl.x1d_dot_in.fill(x1d_dot[k])
        u = ctrl.step_in_place()
        rec[k, :, R_U] = u
        hist[k % L] = u
        if r > 0.0:
            plant.advance(r, hist[(k - n - 1) % L] if k - n - 1 >= 0 else zero)
        plant.advance(T - r, hist[(k - n) % L] if k - n >= 0 else zero)
        plant.t = t + T
