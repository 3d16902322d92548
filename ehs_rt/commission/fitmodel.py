"""The models the fit compares with a recording: what crossed the bus, sample by sample.

The axis splits where a measured signal couples its two parts, so that each part is
simulated from measured inputs and neither drifts:

- the valve and the pressures (:func:`simulate_valve`): the recorded command, delayed by
  the latency, drives the spool lag of :mod:`ehs_rt.physics.valve` (its exact transition
  over each sub-step); the spool position and the measured piston velocity drive the
  load-pressure equation of the plant (eq. 5-6 through :func:`ehs_rt.physics.model.f2`,
  :func:`~ehs_rt.physics.model.f3` and the leakage d2 = -(4 beta_e Ct / Vt) x3),
  integrated by RK4;
- the mechanics (:func:`mechanics_responses`): m y'' + B y' = A P_L + F(t), the measured
  load pressure in, the position out, F(t) a smooth unknown load force (a spline: the
  fit sees no disturbance).

Latency D = n T + r: over the period [t_k, t_{k+1}) the valve holds u_{k-n-1} until
t_k + r and u_{k-n} after it, exactly as the offline sim and the emulator apply a command
(:mod:`ehs_rt.sim.loop`). Each of the two segments takes a fixed number of sub-steps, so
the simulated outputs are smooth in D (a finite-difference Jacobian needs that).
"""

from __future__ import annotations

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.physics.model import f2, f3, s
from ehs_rt.physics.params import P_BETA, P_CT, P_M, P_A, P_VT
from ehs_rt.physics.valve import lag_coefficients

#: RK4 sub-steps in each of the two segments of a period
N_SUB = 8


@njit
def _x3_dot(x3: float, xv: float, v: float, p: np.ndarray, leak: float) -> float:
    """x3' [m/s^3] of eq. (5): valve flow, piston flow (velocity ``v`` [m/s]), leakage."""
    return f2(x3, s(xv), p) * xv + f3(v, p) - leak * x3


@njit
def _segment(x3: float, pos: float, vel: float, uc: float, v: float, dur: float,
             wn: float, zeta: float, xmax: float, p: np.ndarray, leak: float):
    """``dur`` [s] with the command ``uc`` [V] held: the spool (pos [V], vel [V/s]) exactly,
    x3 by RK4 on the spool's positions at each stage time. Returns (x3, pos, vel)."""
    if dur <= 0.0:
        return x3, pos, vel
    h = dur / N_SUB
    a11, a12, a21, a22 = lag_coefficients(h, wn, zeta)
    b11, b12, _, _ = lag_coefficients(0.5 * h, wn, zeta)
    for _ in range(N_SUB):
        e0 = pos - uc
        mid = min(max(uc + b11 * e0 + b12 * vel, -xmax), xmax)
        end = uc + a11 * e0 + a12 * vel
        vel = a21 * e0 + a22 * vel
        if end > xmax or end < -xmax:  # at the stop
            end = xmax if end > 0.0 else -xmax
            vel = 0.0
        k1 = _x3_dot(x3, pos, v, p, leak)
        k2 = _x3_dot(x3 + 0.5 * h * k1, mid, v, p, leak)
        k3 = _x3_dot(x3 + 0.5 * h * k2, mid, v, p, leak)
        k4 = _x3_dot(x3 + h * k3, end, v, p, leak)
        x3 += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        pos = end
    return x3, pos, vel


@njit
def simulate_valve(u: np.ndarray, v: np.ndarray, T: float, latency: float, wn: float,
                   zeta: float, stroke: float, p: np.ndarray, pl0: float, u_before: float,
                   out_pl: np.ndarray, out_xv: np.ndarray) -> None:
    """Load pressure and spool at the sample times from the recorded commands.

    :param u: commands u_k [V] (n,), the first at t_0. :param v: mean piston velocity
        over each period [m/s] (n,): (y_{k+1} - y_k) / T. :param latency: D [s] >= 0.
    :param wn: spool natural frequency [rad/s]; ``zeta`` its damping; ``stroke`` its
        travel limit [V]. :param p: packed plant row (beta_e, kt, Ct, A, Vt, Ps, Pr, m).
    :param pl0: P_L at t_0 [Pa]; the spool starts at rest at ``u_before`` [V], the
        command before t_0.
    Writes ``out_pl[k]`` = P_L(t_k) [Pa] and ``out_xv[k]`` = xv(t_k) [V].
    """
    n = u.shape[0]
    shift = int(np.floor(latency / T + 1e-12))
    r = latency - shift * T
    m_a = p[P_M] / p[P_A]
    x3 = pl0 / m_a
    leak = 4.0 * p[P_BETA] * p[P_CT] / p[P_VT]
    pos, vel = u_before, 0.0
    for k in range(n):
        out_pl[k] = m_a * x3
        out_xv[k] = pos
        j = k - shift - 1
        u1 = u[j] if j >= 0 else u_before
        j += 1
        u2 = u[j] if j >= 0 else u_before
        x3, pos, vel = _segment(x3, pos, vel, u1, v[k], r, wn, zeta, stroke, p, leak)
        x3, pos, vel = _segment(x3, pos, vel, u2, v[k], T - r, wn, zeta, stroke, p, leak)


@njit
def spool_means(u: np.ndarray, T: float, latency: float, wn: float, zeta: float,
                u_before: float, out: np.ndarray) -> None:
    """The spool's exact mean [V] over each period [t_k, t_{k+1}) (``out`` (n,)) under the
    delayed commands (no stroke limit): the equation-error fit's valve input."""
    n = u.shape[0]
    shift = int(np.floor(latency / T + 1e-12))
    r = latency - shift * T
    pos, vel = u_before, 0.0
    w2 = wn * wn
    for k in range(n):
        total = 0.0
        for seg in range(2):
            j = k - shift - 1 + seg
            uc = u[j] if j >= 0 else u_before
            dur = r if seg == 0 else T - r
            if dur <= 0.0:
                continue
            a11, a12, a21, a22 = lag_coefficients(dur, wn, zeta)
            e0 = pos - uc
            e1 = a11 * e0 + a12 * vel
            v1 = a21 * e0 + a22 * vel
            # wn^2 e = -e'' - 2 zeta wn e'  =>  integral of e over the segment
            total += uc * dur - ((v1 - vel) + 2.0 * zeta * wn * (e1 - e0)) / w2
            pos, vel = uc + e1, v1
        out[k] = total / T


def mechanics_responses(T: float, m: float, B: float, inputs: np.ndarray) -> np.ndarray:
    """Position responses [m] of m y'' + B y' = w(t), from rest, to each column of
    ``inputs`` (n, c) [N], the force linear between samples (first-order hold), exact."""
    from scipy.signal import cont2discrete, lfilter

    a = np.array([[0.0, 1.0], [0.0, -B / m]])
    b = np.array([[0.0], [1.0 / m]])
    c = np.array([[1.0, 0.0]])
    ad, bd, cd, dd, _ = cont2discrete((a, b, c, np.zeros((1, 1))), T, method="foh")
    from scipy.signal import ss2tf

    num, den = ss2tf(ad, bd, cd, dd)
    return lfilter(num[0], den, inputs, axis=0)
