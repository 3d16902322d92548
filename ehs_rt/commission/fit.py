"""Fit m, B, beta_e, kt, Ct, the spool's natural frequency and damping and the latency to
a recording (:class:`~ehs_rt.commission.recording.Samples`) with scipy's ``least_squares``.

Known: the geometry and the supply (A, Vt, Ps, Pr, u_max of the nominal ``[model]``).
Two parts, each from measured inputs (:mod:`ehs_rt.commission.fitmodel`):

1. valve and pressures. Equation error first: over each period the exact mean of the
   piston velocity is (y_{k+1} - y_k) / T and the spool's mean follows from the delayed
   commands, so (P_{k+1} - P_k) / T = a G_k - b V_k - d P_k (G_k the valve's flow term,
   V_k the velocity, P_k the mean load pressure) is linear in a = 4 beta_e kt / Vt,
   b = 4 beta_e A / Vt, d = 4 beta_e Ct / Vt; the spool and latency that fit it best on a
   grid start the output-error refinement, which simulates the recorded commands through
   the spool and the pressure equation and fits the load pressure (and the spool the valve
   reported, at the sample offset that matches it best);
2. mechanics. Equation error first: A int P_L = m y' + B y - int F, linear in m, B and a
   spline F(t) (the load force the fit does not see); then output error: the position
   simulated from the measured load pressure, variable projection over m and B (the
   spline and the initial state solved linearly inside).

Residuals are weighted by their part's RMS at the start. The 95 % intervals come from the
Jacobian at the solution (1.96 standard deviations), the residual variance inflated for
their correlation from sample to sample (lag-1 autocorrelation rho: (1 + rho) / (1 - rho));
they say how well the recording pins a parameter down, not how far the model's structure
is from the rig's. The fit's ``residual`` report
gives each part's RMS residual and normalised RMS (RMS residual over the RMS of the
signal's variation).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ehs_rt.commission.fitmodel import mechanics_responses, simulate_valve, spool_means
from ehs_rt.commission.recording import Samples
from ehs_rt.config import ConfigError
from ehs_rt.physics.params import PlantParams, pack_params
from ehs_rt.physics.valve import ValveParams

#: identified parameters, in the order of the table and the JSON
PARAMS = ("m", "B", "beta_e", "kt", "Ct", "natural_frequency_hz", "damping", "latency_s")
UNITS = {"m": "kg", "B": "N s/m", "beta_e": "Pa", "kt": "m^4/(s V N^0.5)", "Ct": "m^5/(N s)",
         "natural_frequency_hz": "Hz", "damping": "", "latency_s": "s"}
#: the spool is assumed at rest this long after the start: the first periods are not fitted
BURN_IN_S = 0.02
#: spline knot spacing of the unseen load force [s]
FORCE_KNOT_S = 0.5
#: equation-error grid: latency [s] and spool frequency / damping around the nominal ones
GRID_LATENCY_S = np.arange(0.0, 3.01e-3, 0.25e-3)
GRID_WN = (0.5, 0.7, 0.85, 1.0, 1.2, 1.5, 2.0)
GRID_ZETA = (0.4, 0.7, 1.0)
#: quantisation floors of the residual weights: 500 Pa pressure counts, 0.0061 % spool
PRESSURE_FLOOR_PA = 500.0 / math.sqrt(12.0)
SPOOL_FLOOR_PCT = 100.0 / 16384.0 / math.sqrt(12.0)
Z95 = 1.959963984540054


@dataclass
class FitResult:
    """The identified parameters, their 95 % half-intervals, the fit's residuals."""

    params: dict[str, float]
    ci95: dict[str, float]
    start: dict[str, float]
    fit: dict[str, Any]
    series: dict[str, np.ndarray] = field(default_factory=dict)
    #: the sensors' white noise (:mod:`~ehs_rt.commission.noise`): position_noise_m,
    #: pressure_noise_pa and their 95 % half-intervals (``*_ci95``), the window's samples
    sensors: dict[str, float] = field(default_factory=dict)

    def plant(self, nominal: PlantParams) -> PlantParams:
        """``nominal`` with the identified m, B, beta_e, kt, Ct."""
        p = self.params
        return replace(nominal, m=p["m"], B=p["B"], beta_e=p["beta_e"], kt=p["kt"], Ct=p["Ct"])

    def valve(self, nominal: ValveParams) -> ValveParams:
        """``nominal`` (travel and slew limits) with the identified second-order spool."""
        return replace(nominal, spool_model="second_order",
                       natural_frequency_hz=self.params["natural_frequency_hz"],
                       damping=self.params["damping"])

    def as_json(self) -> dict[str, Any]:
        """``{"params", "ci95", "fit", "sensors"}`` of ``ehs-rt identify --json``."""
        return {"params": dict(self.params), "ci95": dict(self.ci95),
                "fit": {**self.fit, "start": dict(self.start)}, "sensors": dict(self.sensors)}


def _nrmse(res: np.ndarray, signal: np.ndarray) -> float:
    spread = float(np.std(signal))
    return float(np.sqrt(np.mean(res * res)) / spread) if spread > 0 else math.nan


def _ci(jac: np.ndarray, res: np.ndarray) -> np.ndarray:
    """1.96 standard deviations of each parameter from the Jacobian of the residuals
    ``res``, their variance inflated by (1 + rho) / (1 - rho), rho their lag-1
    autocorrelation (the effective number of independent residuals is that much smaller)."""
    n_par = jac.shape[1]
    rho = float(np.clip(np.corrcoef(res[:-1], res[1:])[0, 1], 0.0, 0.999)) if res.size > 2 else 0.0
    s2 = float(res @ res) / max(res.size - n_par, 1) * (1.0 + rho) / (1.0 - rho)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return np.full(n_par, math.inf)
    return Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))


class _ValvePart:
    """Valve, spool and pressures: equation error on a grid, then output error."""

    def __init__(self, smp: Samples, model: PlantParams, valve: ValveParams) -> None:
        self.smp = smp
        self.model = model
        self.valve = valve
        T = smp.T
        self.u = np.ascontiguousarray(smp.u[:-1])
        self.v = np.ascontiguousarray(np.diff(smp.y) / T)  # exact mean velocity per period
        self.p_meas = smp.pl[:-1]
        self.burn = max(1, int(round(BURN_IN_S / T)))
        ok = smp.ok[:-1] * smp.ok[1:]
        self.w = ok[self.burn:]
        self.stroke = valve.stroke_limit_pct / 100.0 * model.u_max
        self.row = pack_params(model)[0].copy()
        self.out_pl = np.zeros(self.u.size)
        self.out_xv = np.zeros(self.u.size)
        self.spool_rows = np.flatnonzero(np.isfinite(smp.spool[:-1]))
        self.spool_rows = self.spool_rows[self.spool_rows >= self.burn + 2]
        self.spool_offset = 0
        self.sigma_p = self.sigma_s = 1.0

    # ---- equation error --------------------------------------------------------------
    def equation_error(self) -> dict[str, float]:
        """Linear LS of (P_{k+1} - P_k) / T on the spool's flow term, the velocity and the
        pressure, for each grid point of latency, spool frequency and damping; the best."""
        smp, m = self.smp, self.model
        T = smp.T
        p0, p1 = smp.pl[:-1], smp.pl[1:]
        dp = (p1 - p0) / T
        pm = 0.5 * (p0 + p1)
        w = (smp.ok[:-1] * smp.ok[1:])
        w[: self.burn] = 0.0
        xm = np.zeros(self.u.size)
        best: tuple[float, Any] = (math.inf, None)
        for lat in GRID_LATENCY_S:
            for fw in GRID_WN:
                for zeta in GRID_ZETA:
                    wn = self.valve.wn * fw
                    spool_means(self.u, T, float(lat), wn, zeta, 0.0, xm)
                    g = np.sqrt(np.maximum(m.Ps - m.Pr - np.sign(xm) * pm, 0.0)) * xm
                    a = np.column_stack((g, -self.v, -pm)) * w[:, None]
                    coef, *_ = np.linalg.lstsq(a, dp * w, rcond=None)
                    ss = float(np.sum((a @ coef - dp * w) ** 2))
                    if ss < best[0] and coef[0] > 0 and coef[1] > 0:
                        best = (ss, (float(lat), wn, zeta, coef))
        if best[1] is None:
            raise ConfigError(f"{smp.source}: the pressures do not follow the valve command "
                              "(no positive flow gain fits): is the valve connected, the "
                              "excitation large enough?")
        lat, wn, zeta, (a_, b_, d_) = best[1]
        beta = b_ * m.Vt / (4.0 * m.A)
        return {"beta_e": beta, "kt": a_ * m.A / b_, "Ct": max(d_ * m.A / b_, 1e-3 * m.Ct),
                "natural_frequency_hz": wn / (2.0 * math.pi), "damping": zeta,
                "latency_s": lat}

    # ---- output error ----------------------------------------------------------------
    def simulate(self, beta: float, kt: float, ct: float, wn: float, zeta: float,
                 lat: float) -> None:
        from ehs_rt.physics.params import P_BETA, P_CT, P_KT

        row = self.row
        row[P_BETA], row[P_KT], row[P_CT] = beta, kt, ct
        simulate_valve(self.u, self.v, self.smp.T, lat, wn, zeta, self.stroke, row,
                       float(self.smp.pl[0]), 0.0, self.out_pl, self.out_xv)

    def _theta(self, p: dict[str, float]) -> np.ndarray:
        return np.array([math.log(p["beta_e"]), math.log(p["kt"]), math.log(p["Ct"]),
                         math.log(2.0 * math.pi * p["natural_frequency_hz"]), p["damping"],
                         p["latency_s"] / self.smp.T])

    def _unpack(self, th: np.ndarray) -> tuple[float, ...]:
        return (math.exp(th[0]), math.exp(th[1]), math.exp(th[2]), math.exp(th[3]),
                float(th[4]), float(th[5]) * self.smp.T)

    def residuals(self, th: np.ndarray) -> np.ndarray:
        self.simulate(*self._unpack(th))
        b = self.burn
        r = (self.out_pl[b:] - self.p_meas[b:]) * self.w / self.sigma_p
        if self.spool_rows.size:
            rows = self.spool_rows
            rs = (self.out_xv[rows - self.spool_offset] - self.smp.spool[rows]) / self.sigma_s
            r = np.concatenate((r, rs))
        return r

    def _choose_spool_offset(self) -> None:
        """The sample offset (0-2 periods) at which the reported spool matches the model's
        best: the Valve_Status of a cycle reaches the loop in that cycle or a later one."""
        rows = self.spool_rows
        errs = [np.sqrt(np.mean((self.out_xv[rows - j] - self.smp.spool[rows]) ** 2))
                for j in range(3)]
        self.spool_offset = int(np.argmin(errs))
        u_pct = 100.0 / self.model.u_max
        self.sigma_s = max(errs[self.spool_offset], SPOOL_FLOOR_PCT / u_pct)

    def output_error(self, start: dict[str, float]) -> tuple[dict[str, float], dict[str, float], dict[str, Any]]:
        from scipy.optimize import least_squares

        th0 = self._theta(start)
        self.simulate(*self._unpack(th0))
        b = self.burn
        r0 = (self.out_pl[b:] - self.p_meas[b:]) * self.w
        self.sigma_p = max(float(np.sqrt(np.mean(r0 * r0))), PRESSURE_FLOOR_PA)
        if self.spool_rows.size:
            self._choose_spool_offset()
        lo = np.array([-np.inf, -np.inf, -np.inf, -np.inf, 0.05, 0.0])
        hi = np.array([np.inf, np.inf, np.inf, np.inf, 2.0, 50.0])
        th0 = np.clip(th0, lo + 1e-9, hi - 1e-9)
        res = least_squares(self.residuals, th0, bounds=(lo, hi), x_scale="jac",
                            diff_step=1e-7, max_nfev=200)
        beta, kt, ct, wn, zeta, lat = self._unpack(res.x)
        ci = _ci(res.jac, res.fun)
        params = {"beta_e": beta, "kt": kt, "Ct": ct, "natural_frequency_hz": wn / (2 * math.pi),
                  "damping": zeta, "latency_s": lat}
        ci95 = {"beta_e": beta * ci[0], "kt": kt * ci[1], "Ct": ct * ci[2],
                "natural_frequency_hz": wn / (2 * math.pi) * ci[3], "damping": ci[4],
                "latency_s": ci[5] * self.smp.T}
        self.simulate(beta, kt, ct, wn, zeta, lat)
        rp = (self.out_pl[b:] - self.p_meas[b:])[self.w > 0]
        fit: dict[str, Any] = {
            "pressure_rms_pa": float(np.sqrt(np.mean(rp * rp))),
            "pressure_nrmse": _nrmse(rp, self.p_meas[b:][self.w > 0]),
            "nfev_valve": int(res.nfev),
        }
        if self.spool_rows.size:
            rows = self.spool_rows
            rs = self.out_xv[rows - self.spool_offset] - self.smp.spool[rows]
            fit["spool_rms_pct"] = float(np.sqrt(np.mean(rs * rs)) * 100.0 / self.model.u_max)
            fit["spool_samples"] = int(rows.size)
            fit["spool_offset_periods"] = self.spool_offset
        return params, ci95, fit


class _MechanicsPart:
    """m y'' + B y' = A P_L + F(t): equation error, then output error (variable
    projection over m and B)."""

    def __init__(self, smp: Samples, model: PlantParams) -> None:
        from scipy.interpolate import BSpline

        self.smp = smp
        self.model = model
        T = smp.T
        n = smp.n
        t = smp.t
        n_int = max(1, int(round(smp.duration_s / FORCE_KNOT_S)))
        inner = np.linspace(0.0, t[-1], n_int + 1)
        knots = np.concatenate(([0.0] * 3, inner, [t[-1]] * 3))
        self.basis = BSpline.design_matrix(t, knots, 3).toarray()  # (n, n_int + 3), sums to 1
        self.force = model.A * smp.pl
        self.w = smp.ok.copy()
        self.T = T
        self.n = n
        self.sigma_y = 1.0

    def equation_error(self) -> dict[str, float]:
        """A int_0^t P_L = m y' + B y + c - int F: linear in m, B, c and the spline."""
        T, y = self.T, self.smp.y
        lhs = np.concatenate(([0.0], np.cumsum(0.5 * (self.force[1:] + self.force[:-1]) * T)))
        vel = np.gradient(y, T)
        bint = np.vstack((np.zeros(self.basis.shape[1]),
                          np.cumsum(0.5 * (self.basis[1:] + self.basis[:-1]) * T, axis=0)))
        a = np.column_stack((vel, y, np.ones(self.n), -bint)) * self.w[:, None]
        coef, *_ = np.linalg.lstsq(a, lhs * self.w, rcond=None)
        m = float(coef[0]) if coef[0] > 0 else self.model.m
        return {"m": m, "B": max(float(coef[1]), 0.0)}

    def _design(self, m: float, B: float) -> tuple[np.ndarray, np.ndarray]:
        """The simulated response to the measured force, and the columns the fit solves
        linearly for: the spline force's responses, y(0), y'(0)."""
        cols = np.column_stack((self.force, self.basis))
        resp = mechanics_responses(self.T, m, B, cols)
        t = self.smp.t
        k = B / m
        free = (-np.expm1(-k * t) / k) if k > 1e-12 else t
        design = np.column_stack((resp[:, 1:], np.ones(self.n), free))
        return resp[:, 0], design

    def _project(self, m: float, B: float) -> tuple[np.ndarray, np.ndarray]:
        from scipy.linalg import lstsq

        y_p, design = self._design(m, B)
        target = (self.smp.y - y_p) * self.w
        coef = lstsq(design * self.w[:, None], target, lapack_driver="gelsy",
                     check_finite=False)[0]
        model_y = y_p + design @ coef
        return model_y, coef

    def residuals(self, th: np.ndarray) -> np.ndarray:
        model_y, _ = self._project(th[0], th[1])
        return (model_y - self.smp.y) * self.w / self.sigma_y

    def output_error(self, start: dict[str, float]
                     ) -> tuple[dict[str, float], dict[str, float], dict[str, Any], np.ndarray]:
        from scipy.optimize import least_squares

        th0 = np.array([start["m"], max(start["B"], 1e-3)])
        r0 = self.residuals(th0)
        self.sigma_y = max(float(np.sqrt(np.mean(r0 * r0))), 1e-9)
        res = least_squares(self.residuals, th0, bounds=([1e-6, 0.0], [np.inf, np.inf]),
                            x_scale="jac", diff_step=1e-5, max_nfev=100)
        ci = _ci(res.jac, res.fun)
        model_y, _ = self._project(res.x[0], res.x[1])
        ry = (model_y - self.smp.y)[self.w > 0]
        fit = {"position_rms_m": float(np.sqrt(np.mean(ry * ry))),
               "position_nrmse": _nrmse(ry, self.smp.y[self.w > 0]),
               "nfev_mechanics": int(res.nfev)}
        return ({"m": float(res.x[0]), "B": float(res.x[1])},
                {"m": float(ci[0]), "B": float(ci[1])}, fit, model_y)


def fit_recording(smp: Samples, model: PlantParams, valve: ValveParams) -> FitResult:
    """Identify the axis from one ACTIVE run (see the module doc).

    :param model: the nominal plant: its A, Vt, Ps, Pr and u_max are taken as known.
    :param valve: the nominal valve: the grid of the start is around its spool; its
        travel limit is kept.
    :raises ConfigError: the recording does not let the parameters be found.
    """
    t0 = time.perf_counter()
    valve_part = _ValvePart(smp, model, valve)
    mech = _MechanicsPart(smp, model)
    start = {**mech.equation_error(), **valve_part.equation_error()}
    vp, vci, vfit = valve_part.output_error(start)
    mp, mci, mfit, model_y = mech.output_error(start)
    params = {**mp, **vp}
    ci95 = {**mci, **vci}
    fit = {**vfit, **mfit, "samples": smp.n, "duration_s": smp.duration_s,
           "rows": list(smp.rows), "gaps": smp.gaps,
           "rate_hz": 1.0 / smp.T, "seconds": time.perf_counter() - t0}
    series = {"t": smp.t[:-1], "pl": smp.pl[:-1], "pl_model": valve_part.out_pl.copy(),
              "y": smp.y, "y_model": model_y, "u": smp.u,
              "xv_model": valve_part.out_xv.copy(), "spool": smp.spool[:-1],
              "spool_offset": np.array([valve_part.spool_offset])}
    return FitResult({k: params[k] for k in PARAMS}, {k: ci95[k] for k in PARAMS},
                     {k: start[k] for k in PARAMS}, fit, series)
