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
from ehs_rt.control.gains import (G_BM, G_D11, G_D12, G_D21, G_D22, G_D31, G_D32, G_DISTCOMP,
                                  G_DP0, G_EF1, G_EF2, G_EK1, G_EK2, G_EK3, G_EWD, G_F2C,
                                  G_K1, G_K2, G_K3, G_KD, G_KFF, G_KI, G_KP, G_KX3, G_LAT,
                                  G_OMEGA01, G_OMEGA02, G_PLX, G_T, G_TC, G_THETA1, G_UFF,
                                  G_VELFREE, NG)
from ehs_rt.control.kernel import KIND_PID
from ehs_rt.control.laws import alpha1_law, alpha2_law, u_numerator
from ehs_rt.control.schedule import sigma
from ehs_rt.control.state import (NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2, S_E1,
                                  S_E2, S_E3, S_FIRST, S_INT, S_OMEGA1, S_OMEGA2, S_T,
                                  S_U, S_UPREV, S_VF, S_X1H, S_X2H, S_X3H, S_XE1H, S_XE2H,
                                  S_XI1, S_XI2, S_XI3, S_YPREV)
from ehs_rt.physics.params import P_UMAX

_aeso = aeso_advance.py_func
_filter = filter_advance.py_func
_xi = xi_advance.py_func
_alpha1 = alpha1_law.py_func
_alpha2 = alpha2_law.py_func
_num = u_numerator.py_func
_sigma = sigma.py_func


def _f2(x3: np.ndarray, su: np.ndarray, g: np.ndarray) -> np.ndarray:
    """f2(x3, u) of eq. (6) for every axis [m/s^3 per V], root argument clamped at 0."""
    return g[:, G_F2C] * np.sqrt(np.maximum(g[:, G_DP0] - su * g[:, G_PLX] * x3, 0.0))


def _sign(v: np.ndarray) -> np.ndarray:
    """s(v) of eq. (2): +1 where v >= 0, else -1."""
    return np.where(v >= 0.0, 1.0, -1.0)


def _split(block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return block[:, :NS], block[:, NS:NS + NG], block[:, NS + NG:]


def cf_step_numpy(block, y, x3, x1d, x1d_dot, have_y, have_x3) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.cf_step` (same arguments and effects).

    All axes of one block share the controller kind, the period T, the latency D and the
    start flag (a :class:`~ehs_rt.control.Controller` guarantees it), so those branches
    are taken once, in Python, instead of per element.
    """
    s, g, p = _split(block)
    T = float(g[0, G_T])
    D = float(g[0, G_LAT])
    t = float(s[0, S_T])
    first = s[0, S_FIRST] != 0.0
    velfree = g[0, G_VELFREE] != 0.0
    Bm, theta1 = g[:, G_BM], g[:, G_THETA1]
    x3m = np.where(have_x3, x3, s[:, S_X3H])
    if velfree:
        ym = np.where(have_y, y, s[:, S_X1H])
        x2h = s[:, S_X2H].copy()
    else:  # CFTC: backward difference of the measured position
        ym = np.where(have_y, y, s[:, S_YPREV] + s[:, S_X2H] * T)
        x2h = np.zeros_like(ym) if first else (ym - s[:, S_YPREV]) / T
    xe1h = s[:, S_XE1H] * g[:, G_DISTCOMP]
    xe2h = s[:, S_XE2H] * g[:, G_DISTCOMP]

    uprev = s[:, S_UPREV]
    if first:
        uprev = np.zeros_like(uprev)
    f2u_prev = _f2(x3m, _sign(uprev), g) * uprev
    x2p = x2h + D * (x3m - Bm * x2h + xe1h)  # latency predictor, (11)
    x3p = x3m + D * (f2u_prev - theta1 * x2h + xe2h)  # (14)
    e1 = ym - x1d  # (22)
    alpha1 = _alpha1(e1, x1d_dot, g[:, G_K1])  # (26)
    a1f = alpha1 if first else s[:, S_A1F]
    a1f_next, a1f_dot = _filter(alpha1, a1f, g[:, G_EF1], T)  # (21)
    e2 = x2p - 0.5 * (a1f + a1f_next)  # (22), alpha1f at mid-period
    alpha2 = _alpha2(e1, e2, x2p, xe1h, a1f_dot, g[:, G_K2], Bm)  # (30)
    a2f = alpha2 if first else s[:, S_A2F]
    a2f_next, a2f_dot = _filter(alpha2, a2f, g[:, G_EF2], T)  # (21)
    e3 = x3p - 0.5 * (a2f + a2f_next)  # (22), alpha2f at mid-period
    num = _num(e2, e3, x2p, xe2h, a2f_dot, g[:, G_K3], theta1)  # (34)
    su = _sign(num)
    gain = _f2(x3p, su, g)
    umax = p[:, P_UMAX]
    ok = gain > 1e-12
    u = np.clip(np.where(ok, num / np.where(ok, gain, 1.0), su * umax), -umax, umax)

    xi = _xi(s[:, S_XI1], s[:, S_XI2], s[:, S_XI3], alpha1, a1f, alpha2, a2f,
             g[:, G_K1], g[:, G_K2], g[:, G_K3], g[:, G_EK1], g[:, G_EK2], g[:, G_EK3])  # (24, 28, 32)
    if velfree:
        w1 = g[:, G_OMEGA01] * _sigma(t, g[:, G_D11], g[:, G_D21], g[:, G_D31], g[:, G_TC])  # (12)
        w2 = g[:, G_OMEGA02] * _sigma(t, g[:, G_D12], g[:, G_D22], g[:, G_D32], g[:, G_TC])  # (12)
        f2u = _f2(x3m, _sign(u), g) * u
        if D > 0.0 and not first:  # the previous command holds the valve until t_k + D
            lag = min(D / T, 1.0)
            f2u = lag * f2u_prev + (1.0 - lag) * f2u
        ey = np.where(have_y, y - s[:, S_X1H], 0.0)
        e3o = np.where(have_x3, x3 - s[:, S_X3H], 0.0)
        est = _aeso(s[:, S_X1H], s[:, S_X2H], s[:, S_XE1H], s[:, S_X3H], s[:, S_XE2H], ey, e3o,
                    x3m, f2u, w1, w2, Bm, theta1, T)
        s[:, S_X1H], s[:, S_X2H], s[:, S_XE1H], s[:, S_X3H], s[:, S_XE2H] = est
        s[:, S_OMEGA1], s[:, S_OMEGA2] = w1, w2
    else:
        s[:, S_X1H], s[:, S_X2H], s[:, S_X3H] = ym, x2h, x3m
    s[:, S_XI1], s[:, S_XI2], s[:, S_XI3] = xi
    s[:, S_A1F], s[:, S_A2F] = a1f_next, a2f_next
    s[:, S_ALPHA1], s[:, S_ALPHA2], s[:, S_A1FD], s[:, S_A2FD] = alpha1, alpha2, a1f_dot, a2f_dot
    s[:, S_E1], s[:, S_E2], s[:, S_E3] = e1, e2, e3
    s[:, S_YPREV] = ym
    s[:, S_UPREV] = u
    s[:, S_U] = u
    s[:, S_FIRST] = 0.0
    s[:, S_T] = t + T


def pid_step_numpy(block, y, x3, x1d, x1d_dot, have_y, have_x3) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.pid_step`."""
    s, g, p = _split(block)
    T = float(g[0, G_T])
    first = s[0, S_FIRST] != 0.0
    ym = np.where(have_y, y, s[:, S_YPREV] + s[:, S_VF] * T)
    v_raw = np.zeros_like(ym) if first else (ym - s[:, S_YPREV]) / T
    vf = s[:, S_VF] + (1.0 - g[:, G_EWD]) * (v_raw - s[:, S_VF])
    e = x1d - ym
    ff = g[:, G_KFF] * g[:, G_UFF] * x1d_dot
    x3m = np.where(have_x3, x3, s[:, S_X3H])
    u = (ff + g[:, G_KP] * e + g[:, G_KI] * s[:, S_INT] + g[:, G_KD] * (x1d_dot - vf)
         - g[:, G_KX3] * x3m)
    umax = p[:, P_UMAX]
    inside = (u <= umax) & (u >= -umax)
    u = np.clip(u, -umax, umax)
    s[:, S_INT] += np.where(inside, e * T, 0.0)
    s[:, S_VF] = vf
    s[:, S_X1H] = ym
    s[:, S_X2H] = vf
    s[:, S_X3H] = x3m
    s[:, S_E1] = -e
    s[:, S_YPREV] = ym
    s[:, S_UPREV] = u
    s[:, S_U] = u
    s[:, S_FIRST] = 0.0
    s[:, S_T] = s[:, S_T] + T


def control_step_numpy(kind, block, y, x3, x1d, x1d_dot, have_y, have_x3) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.control_step`."""
    step = pid_step_numpy if kind == KIND_PID else cf_step_numpy
    step(block, y, x3, x1d, x1d_dot, have_y, have_x3)
