"""The pure-numpy step: the same equations as :mod:`ehs_rt.control.kernel`, vectorised
over axes with numpy arrays instead of compiled loops.

It is the reference the numba kernels are tested against (1e-9 relative over 1e4 steps)
and the path that runs when numba cannot be imported. A numpy call costs about as much as
one ``np.add`` on one-element arrays whatever its size (``ehs-rt bench step`` prints that
calibration), so the step is written for few calls, each on a contiguous range of block
columns (see
:mod:`ehs_rt.control.state`):

- the part of the period that is linear in its signals, the latency predictor, errors (22)
  through the numerator of (34) with both command filters (21), the compensation xi (24, 28,
  32) and the observer drifts, is one matrix per axis (its nominal model and gains are
  constants): one product a step. :func:`law_matrix` builds them once by running those
  equations, written here a second time and independently of the kernel, on unit vectors;
- the observer (11, 14) is one matrix over its estimates, innovations, drifts and valve
  term, whose five bandwidth entries follow w1, w2 (12) and are rewritten when they change;
- the nonlinear parts (f2 of eq. 6 with its square root, the division of (34), saturation,
  the valve term as the valve sees it, the sample-or-estimate choice as a 0/1 mask, the
  backward difference of CFTC) are elementwise, f2 at x3 and at the predicted x3 in one call.

All axes of one block share the controller kind, gains, T, latency D, start flag and time
(a :class:`~ehs_rt.control.Controller` packs one gain set for all axes; the nominal model
may differ per axis): :class:`NumpyStep` reads gains and model once, when it is built, and
branches on them in Python. Have flags are 0.0 or 1.0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ehs_rt.control.gains import (G_BM, G_CROSS, G_D11, G_D12, G_D21, G_D22, G_D31, G_D32,
                                  G_DISTCOMP, G_DP0, G_EF1, G_EF2, G_EF3, G_EK1, G_EK2, G_EK3,
                                  G_EWD, G_F2C, G_K1, G_K2, G_K3, G_K4, G_KD, G_RAMP, G_AUTH, G_KFF, G_KI, G_KP,
                                  G_KX3, G_LAT, G_LOOK, G_OMEGA01, G_OMEGA02, G_PLX, G_S1A11,
                                  G_S2A11, G_SPOOL, G_T, G_TC, G_THETA1, G_TV, G_UFF, G_UMIN,
                                  G_VELFREE, NG)
from ehs_rt.control.kernel import F2_FLOOR, KIND_PID
from ehs_rt.control.state import (NS, S_A1F, S_A1FD, S_A2F, S_A2FD, S_ALPHA1, S_ALPHA2, S_E1,
                                  S_E2, S_E3, S_E3O, S_EY, S_F2U, S_F2UP, S_FIRST, S_GX2,
                                  S_GX3, S_HAVE_X3, S_HAVE_Y, S_INT, S_NUM, S_OMEGA1,
                                  S_OMEGA2, S_Q1, S_Q2, S_T, S_U, S_VF, S_X1D_IN, S_X1DD_IN,
                                  S_X1H, S_X2H, S_X2P, S_X3_IN, S_X3H, S_X3M, S_X3P, S_XE1H,
                                  S_XE2H, S_XI1, S_XI2, S_XI3, S_Y_IN, S_YM, S_X1DD_PREV, S_R1,
                                  S_R1D, S_XV, S_XVD, S_XVP, S_ALPHA3, S_A3F, S_A3FD, S_E4, S_TR, S_HOLD)
from ehs_rt.physics.params import P_UMAX

add, sub, mul, div = np.add, np.subtract, np.multiply, np.divide

# Column ranges of the two matrix products (see ehs_rt.control.state).
LAW_IN = slice(S_X1D_IN, S_X3M + 1)   # x1d, x1d', f2u_prev, the observer's, filters, xi, ym, x3m
LAW_OUT = slice(S_GX2, S_R1D + 1)     # drifts, (f2u), filters+, xi+, ym, x3m, x2p, x3p, q, e, ...
OBS_IN = slice(S_X1H, S_F2U + 1)      # x1^, x3^, x2^, xe1^, xe2^, ey, e3o, drifts, f2u
OBS_OUT = slice(S_X1H, S_XE2H + 1)


def law_matrix(g: np.ndarray, first: bool) -> np.ndarray:
    """(21, 25) matrix M of one axis with ``block[i, LAW_OUT] = block[i, LAW_IN] @ M``.

    ``g`` is the axis's packed gain row (gains and nominal-model constants). Each input is
    a unit vector and the equations below, run on them, give each output's coefficients:
    the drifts of (11), (14), the latency predictor, the errors (22), the laws (26, 30, 34)
    up to the division by f2, the exact filters (21) and xi (24, 28, 32). ``first``: the
    filters start at their inputs. The valve-term column ``S_F2U`` comes out 0 (it is not
    linear in the inputs: the step writes it).
    """
    cols = range(LAW_IN.start, LAW_IN.stop)
    v = dict(zip(cols, np.eye(len(cols))))
    T, D, dc = g[G_T], g[G_LAT], g[G_DISTCOMP]
    f1, f3 = -g[G_BM] * v[S_X2H], -g[G_THETA1] * v[S_X2H]  # f1(x2^), f3(x2^) (6)
    xe1, xe2 = dc * v[S_XE1H], dc * v[S_XE2H]  # compensated disturbances
    drift2 = v[S_X3M] + f1 + v[S_XE1H]  # x2^' without innovation (11)
    drift3 = f3 + v[S_XE2H]  # x3^' without innovation and valve term (14)
    x2p = v[S_X2H] + D * (drift2 + (xe1 - v[S_XE1H]))  # predicted to t_k + D
    x3p = v[S_X3M] + D * (drift3 + (xe2 - v[S_XE2H]) + v[S_F2UP])
    q1 = g[G_BM] * x2p - xe1  # -f1(x2p) - xe1^ (30)
    q2 = g[G_THETA1] * x2p - xe2  # -f3(x2p) - xe2^ (34)
    look = g[G_LOOK]  # reference and position carried to t_k + look
    acc = 0.0 * v[S_X1DD_IN] if first else (v[S_X1DD_IN] - v[S_X1DD_PREV]) / T
    r1 = v[S_X1D_IN] + look * (v[S_X1DD_IN] + 0.5 * look * acc)
    r1d = v[S_X1DD_IN] + look * acc
    e1 = v[S_YM] + look * v[S_X2H] - r1  # (22)
    alpha1 = r1d - g[G_K1] * e1  # (26)
    af1 = alpha1 if first else v[S_A1F]
    af1_next = alpha1 + (af1 - alpha1) * g[G_EF1]  # (21), exact
    af1_dot = (af1_next - af1) / T
    e2 = x2p - (af1 + af1_next) / 2.0  # (22) at mid-period
    alpha2 = q1 + af1_dot - e1 - g[G_K2] * e2  # (30)
    af2 = alpha2 if first else v[S_A2F]
    af2_next = alpha2 + (af2 - alpha2) * g[G_EF2]  # (21), exact
    af2_dot = (af2_next - af2) / T
    e3 = x3p - (af2 + af2_next) / 2.0  # (22) at mid-period
    num = q2 + af2_dot - e2 - g[G_K3] * e3  # (34): f2 u
    xi1, xi2, xi3 = v[S_XI1], v[S_XI2], v[S_XI3]
    drive = ((af1 - alpha1) + xi2, (af2 - alpha2) - xi1 + xi3, -xi2)  # (24, 28, 32)
    xi_next = [x * E + d * (1.0 - E) / k for x, d, E, k in
               zip((xi1, xi2, xi3), drive, (g[G_EK1], g[G_EK2], g[G_EK3]),
                   (g[G_K1], g[G_K2], g[G_K3]))]  # exact over the period, drive held
    out = {S_GX2: drift2, S_GX3: drift3, S_F2U: 0.0 * e1, S_A1F: af1_next, S_A2F: af2_next,
           S_XI1: xi_next[0], S_XI2: xi_next[1], S_XI3: xi_next[2], S_YM: v[S_YM],
           S_X3M: v[S_X3M], S_X3P: x3p, S_X2P: x2p, S_Q1: q1, S_Q2: q2, S_E1: e1, S_E2: e2,
           S_E3: e3, S_ALPHA1: alpha1, S_ALPHA2: alpha2, S_A1FD: af1_dot, S_A2FD: af2_dot,
           S_NUM: num, S_X1DD_PREV: v[S_X1DD_IN], S_R1: r1, S_R1D: r1d}
    return np.stack([out[c] for c in range(LAW_OUT.start, LAW_OUT.stop)], axis=1)


def observer_matrix(T: float) -> np.ndarray:
    """(10, 5) matrix M with ``block[:, OBS_OUT] = block[:, OBS_IN] @ M`` (eq. 11, 14, Euler)
    without the bandwidth terms, which :func:`set_observer_bandwidths` writes."""
    m = np.zeros((OBS_IN.stop - OBS_IN.start, OBS_OUT.stop - OBS_OUT.start))
    r = OBS_IN.start
    for c in range(OBS_OUT.start, OBS_OUT.stop):
        m[c - r, c - r] = 1.0
    m[S_X2H - r, S_X1H - r] = T  # x1^' = x2^ + l11 ey        (11)
    m[S_GX2 - r, S_X2H - r] = T  # x2^' = x3 + f1 + xe1^ + l12 ey
    m[S_GX3 - r, S_X3H - r] = T  # x3^' = f2 u + f3 + xe2^ + l21 e3o   (14)
    m[S_F2U - r, S_X3H - r] = T
    return m


def set_observer_bandwidths(m: np.ndarray, w1: float, w2: float, T: float) -> None:
    """The innovation gains of :func:`observer_matrix` at w1, w2 [rad/s] (eq. 13, 15)."""
    r = OBS_IN.start
    m[S_EY - r, S_X1H - r] = T * 2.0 * w1  # l11 = 2 w1
    m[S_EY - r, S_X2H - r] = T * 2.0 * w1 * w1  # l12 = 2 w1^2
    m[S_EY - r, S_XE1H - r] = T * w1 * w1 * w1  # l13 = w1^3
    m[S_E3O - r, S_X3H - r] = T * 2.0 * w2  # l21 = 2 w2
    m[S_E3O - r, S_XE2H - r] = T * w2 * w2  # l22 = w2^2


class _Group:
    """A named group of a step's arrays and constants (attributes set by its owner)."""

    def __getattr__(self, name: str) -> Any:  # (for the type checker: set in __init__)
        raise AttributeError(name)

    def __setattr__(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)


class NumpyStep:
    """One period of every axis of ``block`` on the numpy path: ``NumpyStep(kind, block)()``.

    Holds the column views, scratch arrays and matrices of that block (built once: a slice
    costs as much as the arithmetic on it); a call allocates nothing. Same
    effects on the block as :func:`ehs_rt.control.kernel.control_step`.
    """

    def __init__(self, kind: int, block: np.ndarray) -> None:
        g = block[:, NS:NS + NG]
        if np.any(g[:, :G_BM] != g[0, :G_BM]):
            raise ValueError("the numpy step needs one controller gain set for all axes "
                             "of a block (the nominal model may differ per axis)")
        self.kind = kind
        self.block = b = block
        n = block.shape[0]
        g0 = g[0]
        #: the groups of arrays the step works on: the law's and observer's products, the
        #: valve terms f2, the PID's own, the second-order spool lag's (step 4)
        self.products = lp = _Group()
        self.f2c = fc = _Group()
        self.pid = pc = _Group()
        self.valve_lag = sl = _Group()
        self.T, self.D = float(g0[G_T]), float(g0[G_LAT])
        self.velfree = g0[G_VELFREE] != 0.0
        self.lag = min(self.D / self.T, 1.0)
        self.schedule = tuple(float(g0[c]) for c in (G_OMEGA01, G_D11, G_D21, G_D31,
                                                     G_OMEGA02, G_D12, G_D22, G_D32, G_TC))
        lp.law = tuple(np.stack([law_matrix(g[i], first) for i in range(n)])
                         for first in (False, True))  # (n, 20, 22) each
        lp.obs = observer_matrix(self.T)
        lp.w = (math.nan, math.nan)
        self.r = np.zeros((7, n))  # scratch rows
        self.p = np.zeros((2, n, 2))  # scratch pairs
        fc.f2 = np.zeros((n, 2))  # f2 at (x3m, x3p)
        fc.f2_x3m, fc.gain = fc.f2[:, 0], fc.f2[:, 1]
        # scalars as 0-d arrays: a Python float operand costs a numpy call about as much again
        self.c_T = np.array(self.T)
        self.c_lag, self.c_lag1 = np.array(self.lag), np.array(1.0 - self.lag)

        def c(i: int) -> np.ndarray:
            return b[:, i]

        def r(i: int, j: int) -> np.ndarray:
            return b[:, i:j + 1]

        self.have = r(S_HAVE_Y, S_HAVE_X3)
        self.yx_in = r(S_Y_IN, S_X3_IN)
        self.y_in, self.x3_in, self.x1d, self.x1dd = c(S_Y_IN), c(S_X3_IN), c(S_X1D_IN), c(S_X1DD_IN)
        self.have_y, self.have_x3 = c(S_HAVE_Y), c(S_HAVE_X3)
        self.ym_x3m, self.ym, self.x3m = r(S_YM, S_X3M), c(S_YM), c(S_X3M)
        self.f2up, self.u = c(S_F2UP), c(S_U)
        self.x1h_x3h, self.x1h, self.x3h, self.x2h = r(S_X1H, S_X3H), c(S_X1H), c(S_X3H), c(S_X2H)
        self.inn = r(S_EY, S_E3O)
        self.omega1, self.omega2 = c(S_OMEGA1), c(S_OMEGA2)
        self.t, self.first, self.since = c(S_T), c(S_FIRST), c(S_TR)
        pc.vf, pc.int, pc.e1 = c(S_VF), c(S_INT), c(S_E1)  # PID
        # the products write scratch arrays, copied to the block when the step is done
        # with them; one axis: 1-D views and np.dot, the cheapest product numpy has
        lp.law_scr = np.zeros((n, LAW_OUT.stop - LAW_OUT.start))
        lp.obs_scr = np.zeros((n, OBS_OUT.stop - OBS_OUT.start))
        lp.law_out, lp.obs_out = b[:, LAW_OUT], b[:, OBS_OUT]
        if n == 1:
            lp.law_args = ((b[0, LAW_IN], lp.law[0][0], lp.law_scr[0]),
                           (b[0, LAW_IN], lp.law[1][0], lp.law_scr[0]))
            lp.law_prod = np.dot
            lp.obs_args = (b[0, OBS_IN], lp.obs, lp.obs_scr[0])
        else:
            lp.law_args = tuple((b[:, None, LAW_IN], m, lp.law_scr[:, None, :])
                                for m in lp.law)
            lp.law_prod = np.matmul  # one (1, 20) @ (20, 22) product per axis
            lp.obs_args = (b[:, OBS_IN], lp.obs, lp.obs_scr)
        o = S_GX2  # scratch columns = LAW_OUT columns - S_GX2
        lp.s_x3m_x3p = lp.law_scr[:, S_X3M - o:S_X3P - o + 1]
        lp.s_num, lp.s_num_col = lp.law_scr[:, S_NUM - o], lp.law_scr[:, S_NUM - o:S_NUM - o + 1]
        lp.s_f2u = lp.law_scr[:, S_F2U - o]
        lp.s_e3 = lp.law_scr[:, S_E3 - o]
        sl.xvdp, sl.xv1, sl.xv2 = np.zeros(n), np.zeros(n), np.zeros(n)
        self.uprev = np.zeros(n)  # the held command of a period without one (S_HOLD)
        # f2 = F2C sqrt(DP0 - s(u) PLX x3) (6) as sqrt(k0 - s(u) k1 x3): per axis, and for
        # the pair (x3m, x3p) whose second member, the divisor of (34), is floored
        f2c2 = b[:, NS + G_F2C] ** 2
        fc.k1, fc.k0 = f2c2 * b[:, NS + G_PLX], f2c2 * b[:, NS + G_DP0]
        fc.k1_2, fc.k0_2 = np.repeat(fc.k1[:, None], 2, 1), np.repeat(fc.k0[:, None], 2, 1)
        fc.lo, fc.lo_2 = np.zeros(n), np.zeros((n, 2))
        fc.lo_2[:, 1] = F2_FLOOR ** 2
        self.umin, self.umax = c(NS + G_UMIN), c(NS + NG + P_UMAX)
        pc.kff_uff = g[:, G_KFF] * g[:, G_UFF]  # PID feed-forward volts per m/s
        pc.c_ewd1 = np.array(1.0 - g0[G_EWD])
        pc.inside = np.zeros(n)  # 1.0 where the PID command is not saturated
        pc.c_pid = tuple(np.array(g0[c]) for c in (G_KP, G_KI, G_KD, G_KX3))
        # step 4 (second-order nominal valve): the spool lag's segments as column views
        self.spool = bool(g0[G_SPOOL] != 0.0)
        if self.spool and np.any(g[:, G_SPOOL] == 0.0):
            raise ValueError("the numpy step needs the same nominal valve model on all axes")
        sl.seg1 = tuple(c(NS + G_S1A11 + j) for j in range(6))
        sl.seg2 = tuple(c(NS + G_S2A11 + j) for j in range(6))
        sl.xv, sl.xvd, sl.xvp = c(S_XV), c(S_XVD), c(S_XVP)
        sl.alpha3, sl.a3f, sl.a3fd, sl.e4 = c(S_ALPHA3), c(S_A3F), c(S_A3FD), c(S_E4)
        sl.c_ef3 = np.array(g0[G_EF3])
        sl.c_tv = np.array(g0[G_TV])
        sl.c_k4, sl.c_cross = np.array(g0[G_K4]), np.array(g0[G_CROSS])
        sl.ramp = float(g0[G_RAMP])
        sl.c_auth = np.array(g0[G_AUTH])
        sl.sp = np.zeros((8, n))  # spool scratch rows
        sl.f2s = np.zeros(n)  # f2 of a spool position
        sl.zero = np.zeros(n)

    def __call__(self) -> None:
        if self.kind == KIND_PID:
            self._pid()
        else:
            self._cf()

    @staticmethod
    def _f2(k1: np.ndarray, k0: np.ndarray, lo: np.ndarray, x3: np.ndarray, sign: np.ndarray,
            out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        """out = f2(x3, s(sign)) = sqrt(max(k0 - s(sign) k1 x3, lo)) [m/s^3 per V] of eq. (6),
        k0 = F2C^2 (Ps - Pr), k1 = F2C^2 m/A (> 0) per axis, ``lo`` 0 or F2_FLOOR^2
        (s(v) = +1 for v >= 0, else -1; copysign gives -1 for v = -0.0, where only the
        product f2 u = 0 is used). ``a``, ``b``: scratch shaped like ``out``."""
        np.copysign(k1, sign, a)
        mul(a, x3, b)
        sub(k0, b, a)
        np.maximum(a, lo, out=b)
        np.sqrt(b, out)

    def _position(self, v: np.ndarray, first: bool, y: np.ndarray, diff: np.ndarray) -> None:
        """y = the sampled position, or ym + v T without a sample (ym the last one used, v
        [m/s] the last velocity); diff = (y - ym) / T, 0 on the first step. ``diff`` may
        be ``v``; ``y`` must not be a scratch row 5, 6."""
        a, b = self.r[5], self.r[6]
        mul(v, self.c_T, a)
        add(self.ym, a, b)  # y predicted without a sample
        sub(self.y_in, b, a)
        mul(a, self.have_y, diff)
        add(b, diff, y)
        if first:
            diff.fill(0.0)
        else:
            sub(y, self.ym, a)
            div(a, self.c_T, diff)

    def _segment(self, seg: tuple[np.ndarray, ...], xv: np.ndarray, xvd: np.ndarray,
                 u: np.ndarray, xv_out: np.ndarray, xvd_out: np.ndarray,
                 mean_out: np.ndarray) -> None:
        """The nominal spool lag over one segment with ``u`` [V] held (see
        :func:`ehs_rt.control.gains.spool_segment`): e = xv - u, (e, e')+ = A (e, e'),
        mean = u + m1 e + m2 e'. Outputs must not be inputs."""
        sl = self.valve_lag
        a11, a12, a21, a22, m1, m2 = seg
        e0, a, b = sl.sp[0], sl.sp[1], sl.sp[2]
        sub(xv, u, e0)
        mul(a11, e0, a)
        mul(a12, xvd, b)
        add(a, b, sl.sp[3])
        add(u, sl.sp[3], xv_out)  # xv+
        mul(a21, e0, a)
        mul(a22, xvd, b)
        add(a, b, xvd_out)  # xv'+
        mul(m1, e0, a)
        mul(m2, xvd, b)
        add(a, b, sl.sp[3])
        add(u, sl.sp[3], mean_out)  # the segment's mean position

    def _spool_term(self, x3: np.ndarray, xv: np.ndarray, out: np.ndarray) -> None:
        """out = f2(x3, s(xv)) xv [m/s^3]: the valve term of a spool position xv [V] (5)."""
        fc, sl = self.f2c, self.valve_lag
        self._f2(fc.k1, fc.k0, fc.lo, x3, xv, sl.f2s, sl.sp[4], sl.sp[5])
        mul(sl.f2s, xv, out)

    def _spool_step(self, first: bool) -> None:
        """Step 4: ``u`` holds alpha3 (the saturated (34)); the command that brings the
        spool, predicted to t_k + D in ``xvp``, to alpha3f, then the spool over the rest of
        the period (kernel: the ``spool`` branch of ``cf_step``)."""
        lp, fc, sl = self.products, self.f2c, self.valve_lag
        u, a3, a3f = self.u, sl.alpha3, sl.a3f
        a, b, c = sl.sp[5], sl.sp[6], sl.sp[7]
        np.copyto(a3, u)
        if first:
            np.copyto(a3f, a3)
        sub(a3f, a3, a)
        mul(a, sl.c_ef3, b)
        add(a3, b, c)  # alpha3f+ (21), exact
        sub(c, a3f, a)
        div(a, self.c_T, sl.a3fd)
        add(a3f, c, a)
        mul(a, 0.5, b)
        sub(sl.xvp, b, sl.e4)  # e4 = xv^(t_k + D) - alpha3f at mid-period
        np.copyto(a3f, c)
        mul(sl.e4, sl.c_k4, a)
        sub(sl.a3fd, a, b)
        mul(fc.gain, lp.s_e3, a)
        mul(a, sl.c_cross, c)
        sub(b, c, a)
        mul(a, sl.c_tv, b)
        add(sl.xvp, b, a)
        since = self.block.item(0, S_TR)
        if since < sl.ramp:  # faded in after a (re)start (kernel: the same)
            sub(a, a3, b)
            mul(b, since / sl.ramp, c)
            add(a3, c, a)
        add(a3, sl.c_auth, b)  # never more than the authority from alpha3
        np.minimum(a, b, out=c)
        sub(a3, sl.c_auth, b)
        np.maximum(c, b, out=a)
        np.maximum(a, self.umin, out=b)
        np.minimum(b, self.umax, out=u)

    # No numpy call below writes over one of its inputs: for one-element arrays that costs
    # twice a call with a separate output (numpy 2.4 here), so the scratch rows alternate.

    def _cf(self) -> None:
        """Numpy twin of :func:`ehs_rt.control.kernel.cf_step`."""
        lp, fc, sl = self.products, self.f2c, self.valve_lag
        b = self.block
        first = b.item(0, S_FIRST) != 0.0
        r0, r1, r2, _, r4 = self.r[:5]
        hold = b.item(0, S_HOLD) != 0.0
        if hold:
            if first:
                self.uprev.fill(0.0)
            else:
                np.copyto(self.uprev, self.u)
        p0, p1 = self.p
        ym, x3m, x2h, u = self.ym, self.x3m, self.x2h, self.u
        if self.velfree:  # signals as used: estimate + innovation (held without a sample)
            sub(self.yx_in, self.x1h_x3h, p0)
            sub(p0, self.inn, p1)
            mul(p1, self.have, p1)
            add(self.inn, p1, self.inn)
            add(self.x1h_x3h, self.inn, self.ym_x3m)
        else:  # CFTC: backward difference of the measured position
            self._position(x2h, first, r0, x2h)
            np.copyto(ym, r0)
            sub(self.x3_in, self.x3h, r1)
            mul(r1, self.have_x3, r2)
            add(self.x3h, r2, x3m)
        f2u_prev = self.f2up
        if self.spool:  # the spool under the previous command until t_k + D
            self._segment(sl.seg1, sl.xv, sl.xvd, sl.zero if first else u,
                          sl.xvp, sl.xvdp, sl.xv1)
            if self.D > 0.0:
                self._spool_term(x3m, sl.xv1, f2u_prev)
        elif self.D > 0.0:  # the valve term of the previous command, for the predictor
            if first:
                f2u_prev.fill(0.0)
            else:
                self._f2(fc.k1, fc.k0, fc.lo, x3m, u, r0, r1, r2)
                mul(r0, u, f2u_prev)

        # predictor, law up to the division by f2, filters, xi, drifts: one product
        lp.law_prod(*lp.law_args[first])

        # u = num / f2(x3p, s(num)), floored and saturated (34); f2(x3m, s(u)) alongside
        self._f2(fc.k1_2, fc.k0_2, fc.lo_2, lp.s_x3m_x3p, lp.s_num_col, fc.f2, p0, p1)
        div(lp.s_num, fc.gain, r0)
        np.maximum(r0, self.umin, out=r1)
        np.minimum(r1, self.umax, out=u)
        if self.spool:
            self._spool_step(first)
        if hold:  # no command goes out this period: the valve keeps the last one
            np.copyto(u, self.uprev)
        if self.spool:  # the spool from t_k + D to t_{k+1} under the command
            self._segment(sl.seg2, sl.xvp, sl.xvdp, u, sl.xv, sl.xvd, sl.xv2)

        if self.velfree:
            f2u = lp.s_f2u  # the valve term f2(x3, u) u (5) as the valve sees it
            if self.spool:  # as the spool delivers it, segment by segment
                self._spool_term(x3m, sl.xv2, r0)
                mul(r0, self.c_lag1, r1)
                if self.D > 0.0:
                    mul(f2u_prev, self.c_lag, r2)
                    add(r2, r1, f2u)
                else:
                    np.copyto(f2u, r1)
            elif self.D > 0.0 and not first:  # the previous command holds the valve to t_k + D
                mul(fc.f2_x3m, u, r0)
                mul(r0, self.c_lag1, r1)
                mul(f2u_prev, self.c_lag, r2)
                add(r2, r1, f2u)
            else:
                mul(fc.f2_x3m, u, f2u)
            np.copyto(lp.law_out, lp.law_scr)
            o01, d11, d21, d31, o02, d12, d22, d32, tc = self.schedule
            t = b.item(0, S_T)
            w = (o01 * (d11 * math.tanh(d21 * (t - tc)) + d31),  # (12)
                 o02 * (d12 * math.tanh(d22 * (t - tc)) + d32))
            if w != lp.w or first:
                set_observer_bandwidths(lp.obs, w[0], w[1], self.T)
                lp.w = w
                self.omega1.fill(w[0])
                self.omega2.fill(w[1])
            np.dot(*lp.obs_args)  # (11, 14)
            np.copyto(lp.obs_out, lp.obs_scr)
        else:
            np.copyto(lp.law_out, lp.law_scr)
            np.copyto(self.x1h, ym)
            np.copyto(self.x3h, x3m)
        if first:
            self.first.fill(0.0)
        add(self.t, self.c_T, r4)
        np.copyto(self.t, r4)
        add(self.since, self.c_T, r4)
        np.copyto(self.since, r4)

    def _pid(self) -> None:
        """Numpy twin of :func:`ehs_rt.control.kernel.pid_step` (same order of operations)."""
        pc = self.pid
        first = self.block.item(0, S_FIRST) != 0.0
        ym, v, e, t1, a = self.r[:5]
        vf, x3m, u, integ = pc.vf, self.x3h, self.u, pc.int
        self._position(vf, first, ym, v)  # y used and its backward difference
        sub(v, vf, t1)
        mul(t1, pc.c_ewd1, a)
        add(vf, a, t1)
        np.copyto(vf, t1)  # first-order filter at omega_d
        sub(self.x1d, ym, e)
        sub(self.x3_in, x3m, t1)
        mul(t1, self.have_x3, a)
        add(x3m, a, t1)
        np.copyto(x3m, t1)  # x3 used: the sample, or the last one
        kp, ki, kd, kx3 = pc.c_pid
        mul(pc.kff_uff, self.x1dd, a)  # velocity feed-forward
        mul(e, kp, t1)
        add(a, t1, v)
        mul(integ, ki, t1)
        add(v, t1, a)
        sub(self.x1dd, vf, t1)
        mul(t1, kd, v)
        add(a, v, t1)
        mul(x3m, kx3, a)
        sub(t1, a, v)  # v: the command before saturation
        np.maximum(v, self.umin, out=a)
        np.minimum(a, self.umax, out=u)
        np.equal(v, u, pc.inside)  # not saturated: integrate (conditional integration)
        mul(e, self.c_T, t1)
        mul(t1, pc.inside, a)
        add(integ, a, t1)
        np.copyto(integ, t1)
        np.copyto(self.x1h, ym)
        np.copyto(self.x2h, vf)
        np.negative(e, pc.e1)
        np.copyto(self.ym, ym)
        if first:
            self.first.fill(0.0)
        add(self.t, self.c_T, a)
        np.copyto(self.t, a)
