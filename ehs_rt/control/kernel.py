"""The numba step kernels: one sample period of every axis, in place, allocation-free.

``cf_step`` is the command-filtered controller (CFVFTC-ADC, CFVFTC-DC and CFTC differ only
in their packed gains: schedule on/off, observer or backward difference, disturbance
compensation on/off); ``pid_step`` the baseline. ``control_step`` dispatches on a kind
code so the offline simulation loop can be a single compiled function.
Order within a period (sample at t_k): errors and law from the estimates at t_k (x2^ and
x3 predicted to t_k + D when the gains' ``latency`` D > 0; the command filters' outputs
at mid-period, see :mod:`ehs_rt.control.command_filter`), command saturated, then filters,
xi and observers advanced to t_{k+1} with the command as the valve sees it (the previous one
for the first D of the period, the new one after).
The kernels take the block only (inputs in its columns ``S_Y_IN`` .. ``S_HAVE_X3``, see
:mod:`ehs_rt.control.state`): one array argument is the cheapest call numba has.
"""

from __future__ import annotations

import math

from ehs_rt._jit import njit
from ehs_rt.control.aeso import aeso_advance
from ehs_rt.control.command_filter import filter_advance
from ehs_rt.control.compensation import xi_advance
from ehs_rt.control.gains import (G_D11, G_D12, G_D21, G_D22, G_D31, G_D32, G_DISTCOMP,
                                  G_BM, G_CROSS, G_DP0, G_EF3, G_F2C, G_PLX, G_EF1, G_EF2, G_EK1,
                                  G_EK2, G_EK3, G_EWD, G_K4, G_RAMP, G_AUTH, G_LOOK, G_S1A11, G_S2A11, G_SPOOL,
                                  G_THETA1, G_TV, G_UFF,
                                  G_K1, G_K2, G_K3, G_KD, G_KX3, G_KFF, G_KI, G_KP, G_LAT,
                                  G_OMEGA01, G_OMEGA02, G_T, G_TC,
                                  G_VELFREE, NG)
from ehs_rt.control.laws import alpha1_law, alpha2_law, u_numerator
from ehs_rt.control.schedule import sigma
from ehs_rt.control.state import (NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2, S_E1,
                                  S_E2, S_E3, S_E3O, S_EY, S_F2U, S_F2UP, S_FIRST, S_GX2, S_GX3, S_HAVE_X3,
                                  S_HAVE_Y, S_INT, S_NUM, S_OMEGA1, S_OMEGA2, S_Q1, S_Q2, S_T,
                                  S_U, S_VF, S_X1D_IN, S_X1DD_IN, S_X1H, S_X2H, S_X2P, S_X3_IN,
                                  S_X3H, S_X3M, S_X3P, S_XE1H, S_XE2H, S_XI1, S_XI2, S_XI3,
                                  S_Y_IN, S_YM, S_X1DD_PREV, S_R1, S_R1D, S_XV, S_XVD, S_XVP,
                                  S_ALPHA3, S_A3F, S_A3FD, S_E4, S_TR, S_HOLD)
from ehs_rt.physics.params import P_UMAX

#: Floor of f2 [m/s^3 per V] in the division of eq. (34): at (or beyond) the supply pressure
#: f2 = 0 and u = num / 1e-12 saturates at +-u_max with the sign of the numerator.
F2_FLOOR = 1e-12

KIND_CF = 0
KIND_PID = 1


@njit
def _f2(x3, su, g):
    """f2(x3, u) [m/s^3 per V] of eq. (6) from the gain row's precomputed model constants
    (``su`` = s(u); root argument clamped at 0 as in :func:`ehs_rt.physics.model.f2`)."""
    dp = g[G_DP0] - su * g[G_PLX] * x3
    return g[G_F2C] * math.sqrt(dp) if dp > 0.0 else 0.0


@njit
def _valve_term(x3, u, g):
    """f2(x3, u) u [m/s^3] (eq. 5)."""
    return _f2(x3, 1.0 if u >= 0.0 else -1.0, g) * u


@njit
def spool_segment_advance(xv, xvd, u, g, c):
    """The nominal spool lag over one segment of the period with ``u`` [V] held, from
    (xv [V], xv' [V/s]); ``c`` is the segment's first gain column (``G_S1A11`` or
    ``G_S2A11``: its exact transition and mean). Returns (xv, xv', mean xv) [V, V/s, V]."""
    e0 = xv - u
    e = g[c] * e0 + g[c + 1] * xvd
    v = g[c + 2] * e0 + g[c + 3] * xvd
    return u + e, v, u + (g[c + 4] * e0 + g[c + 5] * xvd)


@njit
def cf_step(block):
    """One period of the command-filtered controller on every axis (eq. 11-34).

    ``block`` (n_axes, NB) holds inputs + state | packed gains | nominal model parameters
    (see :mod:`ehs_rt.control.state`). Inputs, written by the caller: y [m], x3 [m/s^2]
    measured, x1d [m], x1d_dot [m/s], have_y/have_x3 (0.0: that observer predicts without
    innovation). Writes the state, including the command u [V] in column ``S_U``.
    The schedule (12) is evaluated again only for an axis whose time or schedule gains differ
    from the previous axis's (two tanh per axis were a third of a 64-axis step).
    """
    nan = math.nan
    last = (nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)  # what w1, w2 were computed from
    w1 = w2 = 0.0
    for i in range(block.shape[0]):
        s = block[i, :NS]
        g = block[i, NS:NS + NG]
        p = block[i, NS + NG:]
        have_y = s[S_HAVE_Y] != 0.0
        have_x3 = s[S_HAVE_X3] != 0.0
        T = g[G_T]
        t = s[S_T]
        Bm = g[G_BM]
        theta1 = g[G_THETA1]
        first = s[S_FIRST] != 0.0
        if g[G_VELFREE] != 0.0:
            # the innovations, held without a sample: the position and x3 the law sees
            # (estimate + innovation) stay continuous through a lost sample or a skipped
            # deadline, and the observer keeps the correction that a steady innovation
            # stands for (x2^ lags by l11 ey on a ramp): predicting without it drifts
            # ~0.15 um a period, and the law's command filters differentiate (a step of
            # the usual 0.3 um innovation kicks the command by volts)
            if have_y:
                ym = s[S_Y_IN]
                s[S_EY] = ym - s[S_X1H]
            else:
                ym = s[S_X1H] + s[S_EY]
            if have_x3:
                x3m = s[S_X3_IN]
                s[S_E3O] = x3m - s[S_X3H]
            else:
                x3m = s[S_X3H] + s[S_E3O]
            x2h = s[S_X2H]
        else:  # CFTC: backward difference of the measured position
            x3m = s[S_X3_IN] if have_x3 else s[S_X3H]
            ym = s[S_Y_IN] if have_y else s[S_YM] + s[S_X2H] * T
            x2h = 0.0 if first else (ym - s[S_YM]) / T
            s[S_X2H] = x2h
        dc = g[G_DISTCOMP]
        xe1h = s[S_XE1H] * dc
        xe2h = s[S_XE2H] * dc
        D = g[G_LAT]
        uprev = 0.0 if first else s[S_U]
        spool = g[G_SPOOL] != 0.0
        if spool:  # the spool under the previous command until t_k + D
            xvp, xvdp, xv1 = spool_segment_advance(s[S_XV], s[S_XVD], uprev, g, G_S1A11)
            f2u_prev = _valve_term(x3m, xv1, g)
        else:
            xvp = xvdp = xv1 = 0.0
            f2u_prev = _valve_term(x3m, uprev, g)
        xv2 = 0.0
        # latency predictor: x2, x3 carried to t_k + D, when the command takes effect,
        # under the previous command that holds the valve until then
        x2p = x2h + D * (x3m - Bm * x2h + xe1h)  # (11) without innovation
        x3p = x3m + D * (f2u_prev - theta1 * x2h + xe2h)  # (14)
        r1, r1d = s[S_X1D_IN], s[S_X1DD_IN]
        x1p = ym
        look = g[G_LOOK]
        if look > 0.0:  # reference and position carried to t_k + lookahead
            acc = 0.0 if first else (r1d - s[S_X1DD_PREV]) / T
            r1 = r1 + look * (r1d + 0.5 * look * acc)
            r1d = r1d + look * acc
            x1p = ym + look * x2h
        e1 = x1p - r1  # (22)
        alpha1 = alpha1_law(e1, r1d, g[G_K1])  # (26)
        a1f = alpha1 if first else s[S_A1F]
        a1f_next, a1f_dot = filter_advance(alpha1, a1f, g[G_EF1], T)  # (21)
        e2 = x2p - 0.5 * (a1f + a1f_next)  # (22), alpha1f at mid-period
        alpha2 = alpha2_law(e1, e2, x2p, xe1h, a1f_dot, g[G_K2], Bm)  # (30)
        a2f = alpha2 if first else s[S_A2F]
        a2f_next, a2f_dot = filter_advance(alpha2, a2f, g[G_EF2], T)  # (21)
        e3 = x3p - 0.5 * (a2f + a2f_next)  # (22), alpha2f at mid-period
        num = u_numerator(e2, e3, x2p, xe2h, a2f_dot, g[G_K3], theta1)  # (34)
        xi1, xi2, xi3 = xi_advance(s[S_XI1], s[S_XI2], s[S_XI3], alpha1, a1f, alpha2, a2f,
                                   g[G_K1], g[G_K2], g[G_K3], g[G_EK1], g[G_EK2], g[G_EK3])  # (24, 28, 32)
        gain = _f2(x3p, 1.0 if num >= 0.0 else -1.0, g)
        gain = gain if gain > F2_FLOOR else F2_FLOOR
        u = num / gain  # alpha3: the spool position wanted
        umax = p[P_UMAX]
        if u > umax:
            u = umax
        elif u < -umax:
            u = -umax
        if spool:  # step 4: the command that brings the spool (lag Tv) to alpha3
            alpha3 = u
            a3f = alpha3 if first else s[S_A3F]
            a3f_next, a3f_dot = filter_advance(alpha3, a3f, g[G_EF3], T)  # (21)
            e4 = xvp - 0.5 * (a3f + a3f_next)
            Tv = g[G_TV]
            u = xvp + Tv * (a3f_dot - g[G_K4] * e4 - g[G_CROSS] * gain * e3)
            ramp, since = g[G_RAMP], s[S_TR]
            if since < ramp:  # faded in after a (re)start: no kick from the first errors
                u = alpha3 + (since / ramp) * (u - alpha3)
            auth = g[G_AUTH]  # and never more than this from alpha3 (after a stall)
            if u > alpha3 + auth:
                u = alpha3 + auth
            elif u < alpha3 - auth:
                u = alpha3 - auth
            if u > umax:
                u = umax
            elif u < -umax:
                u = -umax
            s[S_ALPHA3], s[S_A3F], s[S_A3FD], s[S_E4] = alpha3, a3f_next, a3f_dot, e4
            s[S_XVP] = xvp
        if s[S_HOLD] != 0.0:  # no command goes out this period: the valve keeps the last
            u = uprev
        if spool:
            # the spool from t_k + D to t_{k+1} under the new command
            xv, xvd, xv2 = spool_segment_advance(xvp, xvdp, u, g, G_S2A11)
            s[S_XV], s[S_XVD] = xv, xvd

        s[S_GX2] = x3m - Bm * x2h + s[S_XE1H]  # (11), the drift of x2^
        s[S_GX3] = -theta1 * x2h + s[S_XE2H]  # (14), the drift of x3^ but the valve term
        if D > 0.0:
            s[S_F2UP] = f2u_prev
        if g[G_VELFREE] != 0.0:
            key = (t, g[G_OMEGA01], g[G_D11], g[G_D21], g[G_D31], g[G_OMEGA02], g[G_D12],
                   g[G_D22], g[G_D32], g[G_TC])
            if key != last:
                w1 = g[G_OMEGA01] * sigma(t, g[G_D11], g[G_D21], g[G_D31], g[G_TC])  # (12)
                w2 = g[G_OMEGA02] * sigma(t, g[G_D12], g[G_D22], g[G_D32], g[G_TC])  # (12)
                last = key
            lag = D / T if D < T else 1.0
            if spool:  # the valve term as the spool delivers it, segment by segment
                f2u = lag * f2u_prev + (1.0 - lag) * _valve_term(x3m, xv2, g)
            else:
                f2u = _valve_term(x3m, u, g)
                if D > 0.0 and not first:  # the previous command holds the valve to t_k + D
                    f2u = lag * f2u_prev + (1.0 - lag) * f2u
            ey, e3o = s[S_EY], s[S_E3O]
            s[S_F2U] = f2u
            (s[S_X1H], s[S_X2H], s[S_XE1H], s[S_X3H], s[S_XE2H]) = aeso_advance(
                s[S_X1H], s[S_X2H], s[S_XE1H], s[S_X3H], s[S_XE2H], ey, e3o, x3m, f2u,
                w1, w2, Bm, theta1, T)
            s[S_OMEGA1] = w1
            s[S_OMEGA2] = w2
        else:
            s[S_X1H] = ym
            s[S_X3H] = x3m
        s[S_XI1], s[S_XI2], s[S_XI3] = xi1, xi2, xi3
        s[S_A1F], s[S_A2F] = a1f_next, a2f_next
        s[S_ALPHA1], s[S_ALPHA2], s[S_A1FD], s[S_A2FD] = alpha1, alpha2, a1f_dot, a2f_dot
        s[S_E1], s[S_E2], s[S_E3] = e1, e2, e3
        s[S_YM], s[S_X3M], s[S_X2P], s[S_X3P] = ym, x3m, x2p, x3p
        s[S_Q1] = Bm * x2p - xe1h  # -f1(x2p) - xe1^ of (30)
        s[S_Q2] = theta1 * x2p - xe2h  # -f3(x2p) - xe2^ of (34)
        s[S_NUM] = num
        s[S_R1], s[S_R1D], s[S_X1DD_PREV] = r1, r1d, s[S_X1DD_IN]
        s[S_U] = u
        s[S_FIRST] = 0.0
        s[S_T] = t + T
        s[S_TR] = s[S_TR] + T


@njit
def pid_step(block):
    """One period of the PID baseline with velocity feed-forward, every axis.

    u = kff x1d' A / (kt sqrt(Ps - Pr)) + kp e + ki int(e) + kd (x1d' - v),  e = x1d - y,
    v the measured velocity (backward difference, first-order filter at omega_d), kx3 the
    load-pressure feedback that damps the hydraulic resonance (x3 = A P_L / m);
    conditional integration (anti-windup) at the +-u_max limit. Inputs as for ``cf_step``.
    """
    for i in range(block.shape[0]):
        s = block[i, :NS]
        g = block[i, NS:NS + NG]
        p = block[i, NS + NG:]
        T = g[G_T]
        first = s[S_FIRST] != 0.0
        x1d_dot = s[S_X1DD_IN]
        ym = s[S_Y_IN] if s[S_HAVE_Y] != 0.0 else s[S_YM] + s[S_VF] * T
        v_raw = 0.0 if first else (ym - s[S_YM]) / T
        vf = s[S_VF] + (1.0 - g[G_EWD]) * (v_raw - s[S_VF])
        e = s[S_X1D_IN] - ym
        ff = g[G_KFF] * g[G_UFF] * x1d_dot
        x3m = s[S_X3_IN] if s[S_HAVE_X3] != 0.0 else s[S_X3H]
        u = (ff + g[G_KP] * e + g[G_KI] * s[S_INT] + g[G_KD] * (x1d_dot - vf)
             - g[G_KX3] * x3m)
        umax = p[P_UMAX]
        if u > umax:
            u = umax
        elif u < -umax:
            u = -umax
        else:
            s[S_INT] += e * T
        s[S_VF] = vf
        s[S_X1H] = ym
        s[S_X2H] = vf
        s[S_X3H] = x3m
        s[S_E1] = -e
        s[S_YM] = ym
        s[S_U] = u
        s[S_FIRST] = 0.0
        s[S_T] = s[S_T] + T


@njit
def control_step(kind, block):
    """Dispatch one period to ``cf_step`` (kind 0) or ``pid_step`` (kind 1)."""
    if kind == KIND_PID:
        pid_step(block)
    else:
        cf_step(block)


@njit
def load_and_step(kind, block, y, x3, x1d, x1d_dot, have_y, have_x3):
    """Copy the six input arrays (n_axes,) into the block's input columns, then
    :func:`control_step`: the one compiled call behind ``Controller.step``."""
    for i in range(block.shape[0]):
        s = block[i]
        s[S_Y_IN] = y[i]
        s[S_X3_IN] = x3[i]
        s[S_X1D_IN] = x1d[i]
        s[S_X1DD_IN] = x1d_dot[i]
        s[S_HAVE_Y] = 1.0 if have_y[i] else 0.0
        s[S_HAVE_X3] = 1.0 if have_x3[i] else 0.0
    control_step(kind, block)
