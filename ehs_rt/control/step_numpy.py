"""The pure-numpy step: the same equations as :mod:`ehs_rt.control.kernel`, vectorised
over axes with numpy arrays instead of compiled loops.

It is the reference the numba kernels are tested against (1e-9 relative over 1e4 steps)
and the path that runs when numba cannot be imported. The equation helpers are shared
(their ``.py_func`` runs on arrays); branches become ``np.where``. About 50 us a step.
"""

from __future__ import annotations

import numpy as np

from ehs_rt.control.aeso import aeso_advance
from ehs_rt.control.command_filter import filter_advance
from ehs_rt.control.compensation import xi_advance
from ehs_rt.control.gains import (G_D11, G_D12, G_D21, G_D22, G_D31, G_D32, G_DISTCOMP,
                                  G_K1, G_K2, G_K3, G_KD, G_KFF, G_KI, G_KP, G_LAT,
                                  G_OMEGA01, G_OMEGA02, G_T, G_TAU1, G_TAU2, G_TC,
                                  G_VELFREE, G_WD)
from ehs_rt.control.kernel import KIND_PID
from ehs_rt.control.laws import alpha1_law, alpha2_law, u_numerator
from ehs_rt.control.schedule import sigma
from ehs_rt.control.state import (S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2, S_E1,
                                  S_E2, S_E3, S_FIRST, S_INT, S_OMEGA1, S_OMEGA2, S_T,
                                  S_U, S_UPREV, S_VF, S_X1H, S_X2H, S_X3H, S_XE1H, S_XE2H,
                                  S_XI1, S_XI2, S_XI3, S_YPREV)
from ehs_rt.physics.params import P_A, P_B, P_BETA, P_KT, P_M, P_PR, P_PS, P_UMAX, P_VT

_aeso = aeso_advance.py_func
_filter = filter_advance.py_func
_xi = xi_advance.py_func
_alpha1 = alpha1_law.py_func
_alpha2 = alpha2_law.py_func
_num = u_numerator.py_func
_sigma = sigma.py_func


def _f2(x3: np.ndarray, su: np.ndarray, p: np.ndarray) -> np.ndarray:
    """f2(x3, u) of eq. (6) for every axis [m/s^3 per V], root argument clamped at 0."""
    dp = np.maximum(p[:, P_PS] - p[:, P_PR] - su * p[:, P_M] * x3 / p[:, P_A], 0.0)
    return 4.0 * p[:, P_BETA] * p[:, P_KT] * p[:, P_A] * np.sqrt(dp) / (p[:, P_M] * p[:, P_VT])


def _sign(v: np.ndarray) -> np.ndarray:
    """s(v) of eq. (2): +1 where v >= 0, else -1."""
    return np.where(v >= 0.0, 1.0, -1.0)


def cf_step_numpy(state, gains, params, y, x3, x1d, x1d_dot, have_y, have_x3, u_out) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.cf_step` (same arguments and effects)."""
    s, g, p = state, gains, params
    T = g[:, G_T]
    t = s[:, S_T].copy()
    Bm = p[:, P_B] / p[:, P_M]
    theta1 = 4.0 * p[:, P_BETA] * p[:, P_A] ** 2 / (p[:, P_M] * p[:, P_VT])
    first = s[:, S_FIRST] != 0.0
    velfree = g[:, G_VELFREE] != 0.0
    x3m = np.where(have_x3, x3, s[:, S_X3H])
    y_obs = np.where(have_y, y, s[:, S_X1H])
    y_dif = np.where(have_y, y, s[:, S_YPREV] + s[:, S_X2H] * T)
    ym = np.where(velfree, y_obs, y_dif)
    x2_dif = np.where(first, 0.0, (y_dif - s[:, S_YPREV]) / T)
    x2h = np.where(velfree, s[:, S_X2H], x2_dif)
    xe1h = s[:, S_XE1H] * g[:, G_DISTCOMP]
    xe2h = s[:, S_XE2H] * g[:, G_DISTCOMP]

    D = g[:, G_LAT]
    uprev = np.where(first, 0.0, s[:, S_UPREV])
    x2p = x2h + D * (x3m - Bm * x2h + xe1h)  # latency predictor, (11)
    x3p = x3m + D * (_f2(x3m, _sign(uprev), p) * uprev - theta1 * x2h + xe2h)  # (14)
    e1 = ym - x1d  # (22)
    alpha1 = _alpha1(e1, x1d_dot, g[:, G_K1])  # (26)
    a1f = np.where(first, alpha1, s[:, S_A1F])
    a1f_next, a1f_dot = _filter(alpha1, a1f, g[:, G_TAU1], T)  # (21)
    e2 = x2p - a1f
    alpha2 = _alpha2(e1, e2, x2p, xe1h, a1f_dot, g[:, G_K2], Bm)  # (30)
    a2f = np.where(first, alpha2, s[:, S_A2F])
    a2f_next, a2f_dot = _filter(alpha2, a2f, g[:, G_TAU2], T)  # (21)
    e3 = x3p - a2f
    num = _num(e2, e3, x2p, xe2h, a2f_dot, g[:, G_K3], theta1)  # (34)
    gain = _f2(x3p, _sign(num), p)
    umax = p[:, P_UMAX]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(gain > 1e-12, num / np.where(gain > 1e-12, gain, 1.0), _sign(num) * umax)
    u = np.clip(u, -umax, umax)

    xi = _xi(s[:, S_XI1], s[:, S_XI2], s[:, S_XI3], alpha1, a1f, alpha2, a2f,
             g[:, G_K1], g[:, G_K2], g[:, G_K3], T)  # (24, 28, 32)
    w1 = g[:, G_OMEGA01] * _sigma(t, g[:, G_D11], g[:, G_D21], g[:, G_D31], g[:, G_TC])  # (12)
    w2 = g[:, G_OMEGA02] * _sigma(t, g[:, G_D12], g[:, G_D22], g[:, G_D32], g[:, G_TC])  # (12)
    uprev = np.where(first, u, uprev)
    lag = np.minimum(g[:, G_LAT] / T, 1.0)
    f2u = lag * _f2(x3m, _sign(uprev), p) * uprev + (1.0 - lag) * _f2(x3m, _sign(u), p) * u
    ey = np.where(have_y, y - s[:, S_X1H], 0.0)
    e3o = np.where(have_x3, x3 - s[:, S_X3H], 0.0)
    est = _aeso(s[:, S_X1H], s[:, S_X2H], s[:, S_XE1H], s[:, S_X3H], s[:, S_XE2H], ey, e3o,
                x3m, f2u, w1, w2, Bm, theta1, T)
    s[:, S_X1H] = np.where(velfree, est[0], ym)
    s[:, S_X2H] = np.where(velfree, est[1], x2h)
    s[:, S_XE1H] = np.where(velfree, est[2], s[:, S_XE1H])
    s[:, S_X3H] = np.where(velfree, est[3], x3m)
    s[:, S_XE2H] = np.where(velfree, est[4], s[:, S_XE2H])
    s[:, S_OMEGA1] = np.where(velfree, w1, s[:, S_OMEGA1])
    s[:, S_OMEGA2] = np.where(velfree, w2, s[:, S_OMEGA2])
    s[:, S_XI1], s[:, S_XI2], s[:, S_XI3] = xi
    s[:, S_A1F], s[:, S_A2F] = a1f_next, a2f_next
    s[:, S_ALPHA1], s[:, S_ALPHA2], s[:, S_A1FD], s[:, S_A2FD] = alpha1, alpha2, a1f_dot, a2f_dot
    s[:, S_E1], s[:, S_E2], s[:, S_E3] = e1, e2, e3
    s[:, S_YPREV] = ym
    s[:, S_UPREV] = u
    s[:, S_U] = u
    s[:, S_FIRST] = 0.0
    s[:, S_T] = t + T
    u_out[:] = u


def pid_step_numpy(state, gains, params, y, x3, x1d, x1d_dot, have_y, have_x3, u_out) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.pid_step`."""
    s, g, p = state, gains, params
    T = g[:, G_T]
    first = s[:, S_FIRST] != 0.0
    ym = np.where(have_y, y, s[:, S_YPREV] + s[:, S_VF] * T)
    v_raw = np.where(first, 0.0, (ym - s[:, S_YPREV]) / T)
    vf = s[:, S_VF] + (1.0 - np.exp(-g[:, G_WD] * T)) * (v_raw - s[:, S_VF])
    e = x1d - ym
    ff = g[:, G_KFF] * p[:, P_A] / (p[:, P_KT] * np.sqrt(p[:, P_PS] - p[:, P_PR])) * x1d_dot
    u = ff + g[:, G_KP] * e + g[:, G_KI] * s[:, S_INT] + g[:, G_KD] * (x1d_dot - vf)
    umax = p[:, P_UMAX]
    inside = (u <= umax) & (u >= -umax)
    u = np.clip(u, -umax, umax)
    s[:, S_INT] += np.where(inside, e * T, 0.0)
    s[:, S_VF] = vf
    s[:, S_X1H] = ym
    s[:, S_X2H] = vf
    s[:, S_X3H] = np.where(have_x3, x3, s[:, S_X3H])
    s[:, S_E1] = -e
    s[:, S_YPREV] = ym
    s[:, S_UPREV] = u
    s[:, S_U] = u
    s[:, S_FIRST] = 0.0
    s[:, S_T] = s[:, S_T] + T
    u_out[:] = u


def control_step_numpy(kind, state, gains, params, y, x3, x1d, x1d_dot, have_y, have_x3,
                       u_out) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.control_step`."""
    step = pid_step_numpy if kind == KIND_PID else cf_step_numpy
    step(state, gains, params, y, x3, x1d, x1d_dot, have_y, have_x3, u_out)
