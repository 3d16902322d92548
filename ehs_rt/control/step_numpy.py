"""The pure-numpy step: the same equations as :mod:`ehs_rt.control.kernel`, vectorised
over axes with numpy arrays instead of compiled loops.

It is the reference the numba kernels are tested against (1e-9 relative over 1e4 steps)
and the path that runs when numba cannot be imported. A numpy call costs about 1 us
whatever its size here, so the step is written for few calls, each on a contiguous range
of block columns (see :mod:`ehs_rt.control.state`):

- the linear part of the law, errors (22) through the numerator of (34) with both command
  filters (21) and the compensation xi (24, 28, 32), is one matrix over the law's inputs
  (ym, x1d, x1d', x2p, x3p, the f1/f3 terms, filter and xi states): one ``matmul`` a step.
  The matrix is built once by evaluating the same equation helpers (``.py_func``) on unit
  vectors, so it reads as the equations do;
- the observer (11, 14) is one matrix over its estimates, innovations and drifts, whose
  five bandwidth entries follow w1, w2 (12) and are rewritten only when they change;
- the per-axis nonlinear parts (f2 of eq. 6 with its square root, the division of (34),
  saturation, the model terms f1, f3 with per-axis nominal parameters) are elementwise,
  with pairs evaluated in one call (f2 at x3 and at the predicted x3).

All axes of one block share the controller kind, gains, T, latency D, start flag and time
(a :class:`~ehs_rt.control.Controller` packs one gain set for all axes; only the nominal
model may differ per axis): those are read once, at construction of :class:`NumpyStep`,
and branches on them are Python branches. Have flags are 0.0 or 1.0 (masks, not branches).
"""

from __future__ import annotations

import math

import numpy as np

from ehs_rt.control.command_filter import filter_advance
from ehs_rt.control.compensation import xi_advance
from ehs_rt.control.gains import (G_BM, G_D11, G_D12, G_D21, G_D22, G_D31, G_D32, G_DISTCOMP,
                                  G_DP0, G_EF1, G_EF2, G_EK1, G_EK2, G_EK3, G_EWD, G_F2C,
                                  G_K1, G_K2, G_K3, G_KD, G_KFF, G_KI, G_KP, G_KX3, G_LAT,
                                  G_OMEGA01, G_OMEGA02, G_PLX, G_T, G_TC, G_UFF, G_UMIN,
                                  G_VELFREE, NG)
from ehs_rt.control.kernel import F2_FLOOR, KIND_PID
from ehs_rt.control.laws import alpha1_law
from ehs_rt.control.state import (NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2, S_E1,
                                  S_E2, S_E3, S_E3O, S_EY, S_FIRST, S_GX2, S_GX3, S_HAVE_X3,
                                  S_HAVE_Y, S_INT, S_NUM, S_OMEGA1, S_OMEGA2, S_Q1, S_Q2, S_T,
                                  S_U, S_VF, S_X1D_IN, S_X1DD_IN, S_X1H, S_X2H, S_X2P, S_X3_IN,
                                  S_X3H, S_X3M, S_X3P, S_XE1H, S_XE2H, S_XI1, S_XI2, S_XI3,
                                  S_Y_IN, S_YM)
from ehs_rt.physics.params import P_UMAX

_filter = filter_advance.py_func
_xi = xi_advance.py_func
_alpha1 = alpha1_law.py_func
add, sub, mul, div = np.add, np.subtract, np.multiply, np.divide

# Column ranges of the two matrix products (see ehs_rt.control.state).
LAW_IN = slice(S_X1D_IN, S_XI3 + 1)    # x1d, x1d', ym, x3m, x3p, x2p, q1, q2, a1f, a2f, xi1..3
LAW_OUT = slice(S_A1F, S_NUM + 1)      # a1f+, a2f+, xi1..3+, e1..3, alpha1, alpha2, a1f', a2f', num
OBS_IN = slice(S_X1H, S_GX3 + 1)       # x1^, x3^, x2^, xe1^, xe2^, ey, e3o, drift of x2^, x3^
OBS_OUT = slice(S_X1H, S_XE2H + 1)


def law_matrix(g: np.ndarray, first: bool) -> np.ndarray:
    """(13, 13) matrix M with ``block[:, LAW_OUT] = block[:, LAW_IN] @ M`` (eq. 21-34).

    ``g`` is one packed gain row. Each input is a unit vector; the equations below, run on
    them, give each output's coefficients (they are linear once q1 = -f1(x2p) - xe1^ and
    q2 = -f3(x2p) - xe2^ are inputs). ``first``: the filters start at their inputs.
    """
    cols = range(LAW_IN.start, LAW_IN.stop)
    v = dict(zip(cols, np.eye(len(cols))))
    T, k1, k2, k3 = g[G_T], g[G_K1], g[G_K2], g[G_K3]
    e1 = v[S_YM] - v[S_X1D_IN]  # (22)
    alpha1 = _alpha1(e1, v[S_X1DD_IN], k1)  # (26)
    a1f = alpha1 if first else v[S_A1F]
    a1f_next, a1f_dot = _filter(alpha1, a1f, g[G_EF1], T)  # (21)
    e2 = v[S_X2P] - 0.5 * (a1f + a1f_next)  # (22), alpha1f at mid-period
    alpha2 = -k2 * e2 + v[S_Q1] + a1f_dot - e1  # (30)
    a2f = alpha2 if first else v[S_A2F]
    a2f_next, a2f_dot = _filter(alpha2, a2f, g[G_EF2], T)  # (21)
    e3 = v[S_X3P] - 0.5 * (a2f + a2f_next)  # (22), alpha2f at mid-period
    num = v[S_Q2] + a2f_dot - e2 - k3 * e3  # (34)
    xi = _xi(v[S_XI1], v[S_XI2], v[S_XI3], alpha1, a1f, alpha2, a2f, k1, k2, k3,
             g[G_EK1], g[G_EK2], g[G_EK3])  # (24, 28, 32)
    out = {S_A1F: a1f_next, S_A2F: a2f_next, S_XI1: xi[0], S_XI2: xi[1], S_XI3: xi[2],
           S_E1: e1, S_E2: e2, S_E3: e3, S_ALPHA1: alpha1, S_ALPHA2: alpha2,
           S_A1FD: a1f_dot, S_A2FD: a2f_dot, S_NUM: num}
    return np.ascontiguousarray(np.stack([out[c] for c in range(LAW_OUT.start, LAW_OUT.stop)],
                                         axis=1))


def observer_matrix(T: float) -> np.ndarray:
    """(9, 5) matrix M with ``block[:, OBS_OUT] = block[:, OBS_IN] @ M`` (eq. 11, 14, Euler)
    without the bandwidth terms, which :func:`set_observer_bandwidths` writes."""
    m = np.zeros((OBS_IN.stop - OBS_IN.start, OBS_OUT.stop - OBS_OUT.start))
    r = OBS_IN.start
    for c in range(OBS_OUT.start, OBS_OUT.stop):
        m[c - r, c - r] = 1.0
    m[S_X2H - r, S_X1H - r] = T  # x1^' = x2^ + l11 ey        (11)
    m[S_GX2 - r, S_X2H - r] = T  # x2^' = x3 + f1 + xe1^ + l12 ey
    m[S_GX3 - r, S_X3H - r] = T  # x3^' = f2 u + f3 + xe2^ + l21 e3o   (14)
    return m


def set_observer_bandwidths(m: np.ndarray, w1: float, w2: float, T: float) -> None:
    """The innovation gains of :func:`observer_matrix` at w1, w2 [rad/s] (eq. 13, 15)."""
    r = OBS_IN.start
    m[S_EY - r, S_X1H - r] = T * 2.0 * w1  # l11 = 2 w1
    m[S_EY - r, S_X2H - r] = T * 2.0 * w1 * w1  # l12 = 2 w1^2
    m[S_EY - r, S_XE1H - r] = T * w1 * w1 * w1  # l13 = w1^3
    m[S_E3O - r, S_X3H - r] = T * 2.0 * w2  # l21 = 2 w2
    m[S_E3O - r, S_XE2H - r] = T * w2 * w2  # l22 = w2^2


class NumpyStep:
    """One period of every axis of ``block`` on the numpy path: ``NumpyStep(kind, block)()``.

    Holds the column views, scratch arrays and matrices of that block (built once: a slice
    costs ~0.5 us here, as much as the arithmetic on it); a call allocates nothing. Same
    effects on the block as :func:`ehs_rt.control.kernel.control_step`.
    """

    def __init__(self, kind: int, block: np.ndarray) -> None:
        g = block[:, NS:NS + NG]
        if np.any(g[:, :G_BM] != g[0, :G_BM]):
            raise ValueError("the numpy step needs one controller gain set for all axes "
                             "of a block (the nominal model may differ per axis)")
        self.kind = kind
        self.block = b = block
        g0 = g[0]
        self.T, self.D = float(g0[G_T]), float(g0[G_LAT])
        self.velfree, self.dc = g0[G_VELFREE] != 0.0, g0[G_DISTCOMP] != 0.0
        self.lag = min(self.D / self.T, 1.0)
        self.schedule = tuple(float(g0[c]) for c in (G_OMEGA01, G_D11, G_D21, G_D31,
                                                     G_OMEGA02, G_D12, G_D22, G_D32, G_TC))
        self.gains = g0.copy()
        self.law = (law_matrix(g0, False), law_matrix(g0, True))
        self.obs = observer_matrix(self.T)
        self.w = (np.nan, np.nan)
        n = block.shape[0]
        self.tmp = np.zeros((4, n))  # scratch rows
        self.f2 = np.zeros((n, 2))  # f2 at (x3m, x3p)
        self.f2_x3m, self.gain = self.f2[:, 0], self.f2[:, 1]
        self.zero2 = np.zeros((n, 2))
        self.gp = np.zeros((n, 2))
        # scalars as 0-d arrays: a Python float operand costs a numpy call ~0.5 us more
        self.c_T, self.c_D = np.array(self.T), np.array(self.D)
        self.c_lag, self.c_lag1 = np.array(self.lag), np.array(1.0 - self.lag)

        def c(i: int) -> np.ndarray:
            return b[:, i]

        def r(i: int, j: int) -> np.ndarray:
            return b[:, i:j + 1]

        # inputs, signals as used, predictor, model terms
        self.have = r(S_HAVE_Y, S_HAVE_X3)
        self.yx_in = r(S_Y_IN, S_X3_IN)
        self.y_in, self.x3_in, self.x1d, self.x1dd = c(S_Y_IN), c(S_X3_IN), c(S_X1D_IN), c(S_X1DD_IN)
        self.have_y, self.have_x3 = c(S_HAVE_Y), c(S_HAVE_X3)
        self.ym_x3m, self.ym, self.x3m = r(S_YM, S_X3M), c(S_YM), c(S_X3M)
        self.x3m_x3p, self.x2p, self.x3p = r(S_X3M, S_X3P), c(S_X2P), c(S_X3P)
        self.x2p_col = r(S_X2P, S_X2P)
        self.q = r(S_Q1, S_Q2)
        self.u = c(S_U)
        # observer
        self.x1h_x3h, self.x1h, self.x3h = r(S_X1H, S_X3H), c(S_X1H), c(S_X3H)
        self.x2h, self.x2h_col = c(S_X2H), r(S_X2H, S_X2H)
        self.xe = r(S_XE1H, S_XE2H)
        self.inn = r(S_EY, S_E3O)
        self.gx, self.gx2, self.gx3 = r(S_GX2, S_GX3), c(S_GX2), c(S_GX3)
        self.gp2, self.gp3 = self.gp[:, 0], self.gp[:, 1]
        self.omega1, self.omega2 = c(S_OMEGA1), c(S_OMEGA2)
        # both products go to one scratch, copied to the block at the end of the step in
        # one call (the law's outputs and the estimates are adjacent columns)
        assert OBS_OUT.start == LAW_OUT.stop
        self.law_in, self.obs_in = b[:, LAW_IN], b[:, OBS_IN]
        nl = LAW_OUT.stop - LAW_OUT.start
        self.scr = np.zeros((n, OBS_OUT.stop - LAW_OUT.start))
        self.law_scr, self.obs_scr = self.scr[:, :nl], self.scr[:, nl:]
        self.law_out, self.law_obs_out = b[:, LAW_OUT], b[:, LAW_OUT.start:OBS_OUT.stop]
        self.num, self.num_col = self.scr[:, S_NUM - S_A1F], self.scr[:, S_NUM - S_A1F:S_NUM - S_A1F + 1]
        self.prod = np.dot if n == 1 else np.matmul  # dot wants a C-contiguous out
        self.t, self.first = c(S_T), c(S_FIRST)
        # PID
        self.vf, self.int, self.e1 = c(S_VF), c(S_INT), c(S_E1)
        # nominal model: per axis (n,) and as (n, 1) against pairs
        self.model2 = b[:, NS + G_BM:NS + G_BM + 2]  # B/m, theta1
        # f2 = F2C sqrt(DP0 - s(u) PLX x3) (6) as sqrt(k0 - s(u) k1 x3): per axis, and for
        # the pair (x3m, x3p) whose second member, the divisor of (34), is floored
        f2c2 = b[:, NS + G_F2C] ** 2
        self.k1, self.k0 = f2c2 * b[:, NS + G_PLX], f2c2 * b[:, NS + G_DP0]
        self.k1_2, self.k0_2 = np.repeat(self.k1[:, None], 2, 1), np.repeat(self.k0[:, None], 2, 1)
        self.lo, self.lo_2 = np.zeros(n), np.zeros((n, 2))
        self.lo_2[:, 1] = F2_FLOOR ** 2
        self.umin, self.umax, self.uff = c(NS + G_UMIN), c(NS + NG + P_UMAX), c(NS + G_UFF)

    def __call__(self) -> None:
        if self.kind == KIND_PID:
            self._pid()
        else:
            self._cf()

    def _drift(self, xe: np.ndarray, out: np.ndarray, out_x2: np.ndarray) -> None:
        """out = [x3 + f1(x2^) + xe1^, f3(x2^) + xe2^] (the model part of eq. 11, 14);
        ``out_x2`` is ``out[:, 0]``."""
        mul(self.model2, self.x2h_col, out)
        sub(xe, out, out)
        add(out_x2, self.x3m, out_x2)

    @staticmethod
    def _f2(k1: np.ndarray, k0: np.ndarray, lo: np.ndarray, x3: np.ndarray, sign: np.ndarray,
            out: np.ndarray) -> None:
        """out = f2(x3, s(sign)) = sqrt(max(k0 - s(sign) k1 x3, lo)) [m/s^3 per V] of eq. (6),
        k0 = F2C^2 (Ps - Pr), k1 = F2C^2 m/A (> 0) per axis, ``lo`` 0 or F2_FLOOR^2
        (s(v) = +1 for v >= 0, else -1; copysign gives -1 for v = -0.0, where only the
        product f2 u = 0 is used)."""
        np.copysign(k1, sign, out)
        mul(out, x3, out)
        sub(k0, out, out)
        np.maximum(out, lo, out=out)
        np.sqrt(out, out)

    def _cf(self) -> None:
        """Numpy twin of :func:`ehs_rt.control.kernel.cf_step`."""
        b = self.block
        T, D = self.T, self.D
        first = b.item(0, S_FIRST) != 0.0
        tmp = self.tmp
        ym, x3m, x2h = self.ym, self.x3m, self.x2h
        if self.velfree:  # signals as used: the sample, or the estimate without one
            inn = self.inn
            sub(self.yx_in, self.x1h_x3h, inn)
            mul(inn, self.have, inn)
            add(self.x1h_x3h, inn, self.ym_x3m)
        else:  # CFTC: backward difference of the measured position
            pred, y = tmp[0], tmp[1]
            mul(x2h, self.c_T, pred)
            add(ym, pred, pred)  # y predicted without a sample
            sub(self.y_in, pred, y)
            mul(y, self.have_y, y)
            add(pred, y, y)
            if first:
                x2h.fill(0.0)
            else:
                sub(y, ym, x2h)
                div(x2h, self.c_T, x2h)
            np.copyto(ym, y)
            sub(self.x3_in, self.x3h, x3m)
            mul(x3m, self.have_x3, x3m)
            add(self.x3h, x3m, x3m)
        xe = self.xe if self.dc else self.zero2

        # latency predictor (11, 14 without innovation): x2, x3 at t_k + D under the
        # previous command; q1, q2 the model terms of (30), (34) at the prediction
        shared = self.velfree and self.dc
        g_pred, g2, g3 = (self.gx, self.gx2, self.gx3) if shared else (self.gp, self.gp2, self.gp3)
        self._drift(xe, g_pred, g2)
        x2p, x3p = self.x2p, self.x3p
        f2u_prev = tmp[2]
        if D > 0.0:
            if first:
                f2u_prev.fill(0.0)
            else:
                self._f2(self.k1, self.k0, self.lo, x3m, self.u, f2u_prev)
                mul(f2u_prev, self.u, f2u_prev)
            mul(g2, self.c_D, x2p)
            add(x2h, x2p, x2p)
            add(g3, f2u_prev, x3p)
            mul(x3p, self.c_D, x3p)
            add(x3m, x3p, x3p)
        else:
            np.copyto(x2p, x2h)
            np.copyto(x3p, x3m)
        q = self.q
        mul(self.model2, self.x2p_col, q)
        sub(q, xe, q)

        # the law (21-34) up to the division by f2, filters and xi advanced: one product
        self.prod(self.law_in, self.law[first], out=self.law_scr)

        # u = num / f2(x3p, s(num)), floored and saturated (34); f2(x3m, s(u)) alongside
        f2 = self.f2
        self._f2(self.k1_2, self.k0_2, self.lo_2, self.x3m_x3p, self.num_col, f2)
        u = self.u
        div(self.num, self.gain, u)
        np.maximum(u, self.umin, out=u)
        np.minimum(u, self.umax, out=u)

        if self.velfree:
            f2u = tmp[3]
            mul(self.f2_x3m, u, f2u)  # the valve term f2(x3, u) u (5)
            if D > 0.0 and not first:  # the previous command holds the valve until t_k + D
                mul(f2u, self.c_lag1, f2u)
                mul(f2u_prev, self.c_lag, tmp[1])
                add(tmp[1], f2u, f2u)
            if not self.dc:
                self._drift(self.xe, self.gx, self.gx2)
            add(self.gx3, f2u, self.gx3)
            o01, d11, d21, d31, o02, d12, d22, d32, tc = self.schedule
            t = b.item(0, S_T)
            w = (o01 * (d11 * math.tanh(d21 * (t - tc)) + d31),  # (12)
                 o02 * (d12 * math.tanh(d22 * (t - tc)) + d32))
            if w != self.w or first:
                set_observer_bandwidths(self.obs, w[0], w[1], T)
                self.w = w
                self.omega1.fill(w[0])
                self.omega2.fill(w[1])
            self.prod(self.obs_in, self.obs, out=self.obs_scr)  # (11, 14)
            np.copyto(self.law_obs_out, self.scr)
        else:
            np.copyto(self.law_out, self.law_scr)
            np.copyto(self.x1h, ym)
            np.copyto(self.x3h, x3m)
        if first:
            self.first.fill(0.0)
        add(self.t, self.c_T, self.t)

    def _pid(self) -> None:
        """Numpy twin of :func:`ehs_rt.control.kernel.pid_step`."""
        g = self.gains
        T = self.T
        first = self.block.item(0, S_FIRST) != 0.0
        ym, v_raw, e, dx3 = self.tmp
        vf = self.vf
        mul(vf, T, ym)
        add(self.ym, ym, ym)  # y predicted without a sample
        sub(self.y_in, ym, v_raw)
        mul(v_raw, self.have_y, v_raw)
        add(ym, v_raw, ym)
        if first:
            v_raw.fill(0.0)
        else:
            sub(ym, self.ym, v_raw)
            div(v_raw, T, v_raw)
        sub(v_raw, vf, v_raw)
        mul(v_raw, 1.0 - g[G_EWD], v_raw)
        add(vf, v_raw, vf)
        sub(self.x1d, ym, e)
        x3m = self.x3h
        sub(self.x3_in, x3m, dx3)
        mul(dx3, self.have_x3, dx3)
        add(x3m, dx3, x3m)
        u = self.u
        mul(self.uff, g[G_KFF] * self.x1dd, u)
        u += g[G_KP] * e + g[G_KI] * self.int + g[G_KD] * (self.x1dd - vf)
        u -= g[G_KX3] * x3m
        inside = (u <= self.umax) & (u >= self.umin)
        np.maximum(u, self.umin, out=u)
        np.minimum(u, self.umax, out=u)
        self.int += np.where(inside, e * T, 0.0)  # conditional integration
        np.copyto(self.x1h, ym)
        np.copyto(self.x2h, vf)
        np.negative(e, self.e1)
        np.copyto(self.ym, ym)
        if first:
            self.first.fill(0.0)
        add(self.t, self.c_T, self.t)


def cf_step_numpy(block: np.ndarray) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.cf_step` (builds its views each call:
    for repeated steps keep a :class:`NumpyStep`)."""
    NumpyStep(0, block)()


def pid_step_numpy(block: np.ndarray) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.pid_step` (see :func:`cf_step_numpy`)."""
    NumpyStep(KIND_PID, block)()


def control_step_numpy(kind: int, block: np.ndarray) -> None:
    """Numpy twin of :func:`ehs_rt.control.kernel.control_step`."""
    NumpyStep(kind, block)()
