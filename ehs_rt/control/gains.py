"""Controller gains: the paper's (section 4) and the shipped, latency-robust defaults.

Keys are named as the paper's symbols. ``ControllerGains()`` are the shipped defaults,
tuned to survive the 0.3-0.6 ms SYNC-to-command delay of a 1 Mbit/s CAN bus at 1 kHz:
the paper's k1, k2, k3, omega0 and tau, a latency predictor (D = 0.6 ms), and a faster
AESO schedule (sigma1 from 1 to 4, Tc = 0.1 s: w1 reaches 200 rad/s at once, since the
observers start seeded from the measurements). :func:`paper_gains` gives the paper's
exact values. One set serves all four controllers;
each uses the keys it needs (see ``docs/control.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ehs_rt.config import ConfigError, param, validate
from ehs_rt.physics.params import P_A, P_B, P_BETA, P_KT, P_M, P_PR, P_PS, P_UMAX, P_VT
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import ValveParams, lag_coefficients

# Column indices of the packed gain row (n_axes, NG) the kernels read.
(G_K1, G_K2, G_K3, G_OMEGA01, G_OMEGA02, G_TAU1, G_TAU2,
 G_D11, G_D21, G_D31, G_D12, G_D22, G_D32, G_TC, G_VELFREE, G_DISTCOMP,
 G_KP, G_KI, G_KD, G_KFF, G_WD, G_LAT, G_T, G_KX3,
 G_EF1, G_EF2, G_EK1, G_EK2, G_EK3, G_EWD,
 G_K4, G_EF3, G_CROSS, G_LOOK, G_RAMP, G_AUTH,
 G_BM, G_THETA1, G_F2C, G_PLX, G_DP0, G_UFF, G_UMIN,
 G_SPOOL, G_TV, G_H1, G_H2,
 G_S1A11, G_S1A12, G_S1A21, G_S1A22, G_S1M1, G_S1M2,
 G_S2A11, G_S2A12, G_S2A21, G_S2A22, G_S2M1, G_S2M2) = range(59)
NG = 59
# G_E*: per-period decays exp(-rate T); G_BM..G_UMIN: constants of the nominal model
# (B/m, theta1, 4 beta_e kt A/(m Vt), m/A, Ps - Pr, A/(kt sqrt(Ps - Pr)), -u_max),
# precomputed. G_BM, G_THETA1 are adjacent: the numpy step uses them as one pair.
# G_SPOOL..: the nominal valve (1.0: second-order spool, 0.0: the paper's static valve),
# its equivalent delay Tv = 2 zeta / wn [s], the two segments of a period the spool moves
# under one command (h1 = min(D, T) under the previous, h2 = T - h1 under the new one) and
# each segment's exact transition of the lag, (e, e')(h) = A (e, e')(0) with e = xv - u,
# and mean (1/h) int e = M1 e(0) + M2 e'(0) (:func:`spool_segment`).


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the command-filtered controllers (eq. 12, 21, 26, 30, 34) and of the PID.

    ``latency`` D is the sample-to-command delay (SYNC to valve) the controller assumes:
    the law uses x2^ and x3 predicted to t_k + D under the previous command, and the
    observer propagates with the previous command for the first D of each period. 0 gives
    the paper's controller exactly. The shipped D = 0.6 ms keeps the paper's k2 = k3 = 500
    stable and smooth for true delays 0-0.7 ms at 1 kHz (with D = 0 they fall into a
    +-10 V limit cycle from 0.2 ms).
    """

    k1: float = param(200.0, "1/s", gt=0, doc="position error gain (eq. 26)")
    k2: float = param(500.0, "1/s", gt=0, doc="velocity error gain (eq. 30)")
    k3: float = param(500.0, "1/s", gt=0, doc="pressure error gain (eq. 34)")
    omega01: float = param(50.0, "rad/s", gt=0, doc="third-order AESO base bandwidth (eq. 12)")
    omega02: float = param(20.0, "rad/s", gt=0, doc="second-order AESO base bandwidth (eq. 12)")
    tau1: float = param(2000.0, "1/s", gt=0, doc="command filter 1 bandwidth (eq. 21)")
    tau2: float = param(2000.0, "1/s", gt=0, doc="command filter 2 bandwidth (eq. 21)")
    delta11: float = param(1.5, "", ge=0, doc="sigma1 swing (eq. 12)")
    delta21: float = param(10.0, "1/s", ge=0, doc="sigma1 steepness (eq. 12)")
    delta31: float = param(2.5, "", gt=0, doc="sigma1 centre (eq. 12)")
    delta12: float = param(1.0, "", ge=0, doc="sigma2 swing (eq. 12)")
    delta22: float = param(10.0, "1/s", ge=0, doc="sigma2 steepness (eq. 12)")
    delta32: float = param(2.0, "", gt=0, doc="sigma2 centre (eq. 12)")
    Tc: float = param(0.1, "s", ge=0, doc="gain transition time (eq. 12)")
    leso_omega1: float = param(50.0, "rad/s", gt=0, doc="CFVFTC-DC third-order LESO bandwidth")
    leso_omega2: float = param(20.0, "rad/s", gt=0, doc="CFVFTC-DC second-order LESO bandwidth")
    latency: float = param(0.6e-3, "s", ge=0, lt=0.1, doc="sample-to-command delay the predictor assumes")
    horizon: float = param(0.0, "s", ge=0, lt=0.1,
                           doc="predicted further than latency: takes up step 4's command "
                               "filter lag (the kernels use latency + horizon)")
    kp: float = param(8.0, "V/m", ge=0, doc="PID proportional gain")
    ki: float = param(500.0, "V/(m s)", ge=0, doc="PID integral gain")
    kd: float = param(1.5, "V s/m", ge=0, doc="PID derivative gain")
    kff: float = param(1.0, "", ge=0, doc="PID velocity feed-forward, fraction of A/(kt sqrt(Ps-Pr))")
    omega_d: float = param(300.0, "rad/s", gt=0, doc="PID derivative filter bandwidth")
    kx3: float = param(0.01, "V s^2/m", ge=0, doc="PID load-pressure feedback (damping), per unit x3")
    k4: float = param(100.0, "1/s", gt=0,
                      doc="spool position error gain (step 4, second-order nominal valve only)")
    tau3: float = param(3000.0, "1/s", gt=0,
                        doc="command filter of the desired spool position alpha3 (21)")
    spool_coupling: float = param(0.0, "", ge=0, le=1,
                                  doc="weight of the cross term f2 e3 in step 4 (1: full cancellation)")
    lookahead: float = param(0.0, "s", ge=0, lt=0.1,
                             doc="reference and measured position taken this far ahead of t_k")
    spool_ramp: float = param(0.05, "s", ge=0,
                              doc="step 4 fades in over this time after each reset")
    spool_authority: float = param(5.0, "V", gt=0,
                                   doc="step 4 moves the command at most this far from alpha3")
    spool_model_scale: float = param(1.0, "", gt=0, le=2.0,
                                     doc="step 4 models the spool at this fraction of the "
                                         "nominal natural frequency (< 1: robust to a slower one)")

    def __post_init__(self) -> None:
        validate(self, "controller")
        for k in ("1", "2"):
            d1, d3 = getattr(self, "delta1" + k), getattr(self, "delta3" + k)
            if d1 >= d3:
                raise ConfigError(
                    f"[controller] delta1{k} = {d1!r} must be below delta3{k} = {d3!r} "
                    f"(sigma{k} = delta1{k} tanh(.) + delta3{k} must stay > 0)")

    def with_overrides(self, **kw: float) -> "ControllerGains":
        """A copy with some gains replaced (validated)."""
        return replace(self, **kw)


#: The valve-aware design (step 4 on): designs found by a robust search at the default
#: 150 Hz, zeta 0.7 nominal spool and 0.4 ms of bus latency, one per sensor: the white
#: position noise of the key [m] with the default sensor's rest (10 kPa RMS per pressure,
#: the DBC's LSBs), each the least RMS of e1 with at most 0.05 V of command noise
#: (du_rms_after_1s; the 1 um design 0.10 V, issue 19's line for that sensor) in every
#: corner of the uncertainty set of docs/control.md ("Sensor noise": the robustness grid
#: and faster true valves, on that sensor; ``tools/design_search.py``). Keys: the outer
#: loop's gains (tau: tau1 = tau2, delta31 = delta11 + 1), step 4's k4, command filter tau3
#: [1/s] and spool model scale, and the two lags the filter needs taken up, per unit of its
#: time constant 1 / tau3: the predictor's horizon beyond the bus latency
#: (``horizon_lag``: horizon = horizon_lag / tau3) and the reference look-ahead's
#: (``lookahead_lag``: lookahead = D + lookahead_lag / tau3).
#: The first row's k4 is the second's, not the search's 1246 /s: that put issue 22's rig
#: (125 Hz, zeta 0.55, 0.6 ms), a valve outside the search's grid, into a 4.5 V limit cycle
#: on its nominal model on a quiet sensor; on the default valve the lower k4 costs nothing
#: (3.11e-6 -> 3.12e-6 m; tests/test_sensor_design.py).
SPOOL_DESIGNS: dict[float, dict[str, float]] = {
    2.5e-7: {"k1": 302.3, "k2": 187.6, "k3": 66.71, "k4": 1011.0, "omega01": 110.7,
             "omega02": 59.16, "tau": 589.2, "tau3": 60.4, "spool_model_scale": 0.5207,
             "delta11": 0.9677, "horizon_lag": 0.1843, "lookahead_lag": 0.2206},
    5e-7: {"k1": 289.3, "k2": 177.8, "k3": 71.74, "k4": 1011.0, "omega01": 100.5, "omega02": 51.76,
           "tau": 603.6, "tau3": 60.4, "spool_model_scale": 0.537, "delta11": 1.053,
           "horizon_lag": 0.1916, "lookahead_lag": 0.2224},
    # python tools/design_search.py --noise-um 1 --start 5e-7 --du-max 0.10 --iterations 25
    1e-6: {"k1": 325.8, "k2": 151.7, "k3": 65.37, "k4": 918.0, "omega01": 101.1,
           "omega02": 49.18, "tau": 677.2, "tau3": 60.4, "spool_model_scale": 0.5046,
           "delta11": 1.014, "horizon_lag": 0.1616, "lookahead_lag": 0.19},
}
#: step 4 models the nominal spool f_n at spool_model_scale x f_n with f_n taken within this
#: range [Hz] (the designs were searched at 150 Hz): the designs hold from 105 Hz to 5 kHz
#: of true spool on the 150 Hz model, while a model scaled with a faster nominal does not
#: (a 250 Hz nominal modelled at 0.54 x 250 Hz limit-cycles on a true 175 Hz spool), nor one
#: scaled down with a 105 Hz nominal (limit cycle on a true 105 Hz spool); issue 22's rig
#: (125 Hz, zeta 0.55) needs its own 125 Hz model (the 150 Hz one limit-cycles at 0.9 x
#: its spool and 1.2 x its latency). Measured, not derived: identify and tune a valve
#: slower than 105 Hz
SPOOL_MODEL_HZ = (125.0, 150.0)
#: bus latency the valve-aware design assumes when ``[controller] latency`` is not given [s]
SPOOL_LATENCY = 0.4e-3
#: the pressure noise's weight in the command noise, in metres of position noise per Pa
#: (measured: 10 kPa on each pressure raises the command noise as 0.2 um of position noise)
PRESSURE_NOISE_WEIGHT = 2e-11
#: keys of a design interpolated linearly (the others geometrically)
_LINEAR_KEYS = ("delta11", "spool_model_scale")


def sensor_noise_m(sensors: SensorParams) -> float:
    """The sensor's noise as the command feels it [m]: the white position noise, the
    position LSB's quantisation (LSB / sqrt(12)) and the pressures' (their white noise and
    LSB / sqrt(12), weighted by :data:`PRESSURE_NOISE_WEIGHT`), added in quadrature."""
    w = PRESSURE_NOISE_WEIGHT
    return math.sqrt(sensors.position_noise_m ** 2 + sensors.position_lsb_m ** 2 / 12.0
                     + (w * sensors.pressure_noise_pa) ** 2
                     + (w * sensors.pressure_lsb_pa) ** 2 / 12.0)


def _design_table() -> list[tuple[float, dict[str, float]]]:
    """:data:`SPOOL_DESIGNS` by the noise each was searched at (:func:`sensor_noise_m`)."""
    return sorted((sensor_noise_m(SensorParams(position_noise_m=k)), v)
                  for k, v in SPOOL_DESIGNS.items())


def spool_design(noise: float) -> dict[str, float]:
    """The design for a sensor of ``noise`` [m] (:func:`sensor_noise_m`): the searched
    design of that noise, between two of them interpolated in log(noise) (geometrically,
    the damping-like keys linearly), outside the table the nearest one."""
    table = _design_table()
    if noise <= table[0][0]:
        return dict(table[0][1])
    if noise >= table[-1][0]:
        return dict(table[-1][1])
    for (n0, d0), (n1, d1) in zip(table, table[1:]):
        if n0 <= noise < n1:  # a searched noise gets its design exactly
            w = math.log(noise / n0) / math.log(n1 / n0)
            return {k: (d0[k] + w * (d1[k] - d0[k]) if k in _LINEAR_KEYS
                        else d0[k] * (d1[k] / d0[k]) ** w) for k in d0}
    raise AssertionError("unreachable")


def design_gains(valve: ValveParams | None = None, latency: float | None = None,
                 sensors: SensorParams | None = None) -> ControllerGains:
    """The shipped gains of the 1 kHz loop for a nominal valve, a bus latency [s] and a
    sensor (``[sensors]``; None: the default sensor).

    The paper's static valve (``spool_model = "ideal"``) gets ``ControllerGains()``: the
    paper's structure, latency predictor, early schedule, step 4 off. A second-order spool
    gets step 4 on, with the design of the sensor's noise (:func:`spool_design` of
    :func:`sensor_noise_m`: a noisier sensor, a slower command filter tau3 and loop, the
    command noise kept at the design's 0.05 V; docs/control.md, "Sensor noise"): the
    spool modelled at f_m = spool_model_scale f_n, f_n taken within :data:`SPOOL_MODEL_HZ`
    (its natural frequency f_n, damping zeta: Tv = 2 zeta / (2 pi f_m)), the predictor's
    ``latency`` the
    bus latency D (default :data:`SPOOL_LATENCY`), its ``horizon`` beyond it
    horizon_lag / tau3, the reference look-ahead D + lookahead_lag / tau3.
    """
    valve = valve if valve is not None else ValveParams()
    if valve.ideal:
        base = ControllerGains()
        return base if latency is None else replace(base, latency=latency)
    d = spool_design(sensor_noise_m(sensors if sensors is not None else SensorParams()))
    return spool_gains(d, valve, latency)


def spool_gains(d: dict[str, float], valve: ValveParams,
                latency: float | None = None) -> ControllerGains:
    """The gains of one design ``d`` (a row of :data:`SPOOL_DESIGNS`) for a second-order
    nominal ``valve`` and a bus latency [s] (None: :data:`SPOOL_LATENCY`), as
    :func:`design_gains` documents them (``tools/design_search.py`` searches ``d``)."""
    D = SPOOL_LATENCY if latency is None else latency
    lo, hi = SPOOL_MODEL_HZ
    f_model = d["spool_model_scale"] * min(max(valve.natural_frequency_hz, lo), hi)
    tau3 = d["tau3"]
    return ControllerGains(k1=d["k1"], k2=d["k2"], k3=d["k3"], omega01=d["omega01"],
                           omega02=d["omega02"], tau1=d["tau"], tau2=d["tau"],
                           delta11=d["delta11"], delta31=d["delta11"] + 1.0, k4=d["k4"],
                           tau3=tau3, spool_model_scale=f_model / valve.natural_frequency_hz,
                           latency=D, horizon=d["horizon_lag"] / tau3,
                           lookahead=D + d["lookahead_lag"] / tau3)


def paper_gains() -> ControllerGains:
    """The paper's gains (section 4): k1 = 200, k2 = k3 = 500, omega0 = 50/20, tau = 2000,
    sigma1 = sigma2 = tanh(10 (t - 2)) + 2, no latency predictor."""
    return ControllerGains(k1=200.0, k2=500.0, k3=500.0, omega01=50.0, omega02=20.0,
                           tau1=2000.0, tau2=2000.0, delta11=1.0, delta21=10.0, delta31=2.0,
                           delta12=1.0, delta22=10.0, delta32=2.0, Tc=2.0, latency=0.0)


def pack_gains(g: ControllerGains, T: float, velocity_free: bool, adaptive: bool,
               disturbance_compensation: bool, model: np.ndarray,
               valve: ValveParams | list[ValveParams] | None = None) -> np.ndarray:
    """Pack gains into the (n_axes, NG) float64 array the kernels read.

    ``adaptive`` False uses the constant LESO bandwidths (sigma = 1); ``model`` is the packed
    nominal plant (n_axes, NP) whose constants are precomputed here; ``valve`` the nominal
    valve (one, or one per axis; None: the paper's static valve).
    """
    row = np.zeros(NG)
    row[G_K1], row[G_K2], row[G_K3] = g.k1, g.k2, g.k3
    row[G_TAU1], row[G_TAU2] = g.tau1, g.tau2
    if adaptive:
        row[G_OMEGA01], row[G_OMEGA02] = g.omega01, g.omega02
        row[G_D11], row[G_D21], row[G_D31] = g.delta11, g.delta21, g.delta31
        row[G_D12], row[G_D22], row[G_D32] = g.delta12, g.delta22, g.delta32
        row[G_TC] = g.Tc
    else:
        row[G_OMEGA01], row[G_OMEGA02] = g.leso_omega1, g.leso_omega2
        row[G_D31] = row[G_D32] = 1.0
    row[G_VELFREE] = 1.0 if velocity_free else 0.0
    row[G_DISTCOMP] = 1.0 if disturbance_compensation else 0.0
    row[G_KP], row[G_KI], row[G_KD], row[G_KFF], row[G_WD] = g.kp, g.ki, g.kd, g.kff, g.omega_d
    row[G_KX3] = g.kx3
    row[G_LAT] = g.latency + g.horizon  # the predictor's whole horizon
    row[G_T] = T
    row[G_EF1], row[G_EF2] = np.exp(-g.tau1 * T), np.exp(-g.tau2 * T)  # (21)
    row[G_EK1], row[G_EK2], row[G_EK3] = np.exp(-g.k1 * T), np.exp(-g.k2 * T), np.exp(-g.k3 * T)
    row[G_EWD] = np.exp(-g.omega_d * T)
    row[G_K4], row[G_EF3] = g.k4, np.exp(-g.tau3 * T)  # (21) for alpha3
    row[G_CROSS], row[G_LOOK], row[G_RAMP] = g.spool_coupling, g.lookahead, g.spool_ramp
    row[G_AUTH] = g.spool_authority
    out = np.tile(row, (model.shape[0], 1))
    m, A, beta, Vt = model[:, P_M], model[:, P_A], model[:, P_BETA], model[:, P_VT]
    out[:, G_BM] = model[:, P_B] / m  # f1 = -(B/m) x2 (6)
    out[:, G_THETA1] = 4.0 * beta * A * A / (m * Vt)  # f3 = -theta1 x2 (6)
    out[:, G_F2C] = 4.0 * beta * model[:, P_KT] * A / (m * Vt)  # f2 = F2C sqrt(dP) (6)
    out[:, G_PLX] = m / A  # P_L = (m/A) x3
    out[:, G_DP0] = model[:, P_PS] - model[:, P_PR]
    out[:, G_UFF] = A / (model[:, P_KT] * np.sqrt(out[:, G_DP0]))  # valve volts per m/s
    out[:, G_UMIN] = -model[:, P_UMAX]
    valves = valve if isinstance(valve, list) else [valve] * model.shape[0]
    if len(valves) != model.shape[0]:
        raise ConfigError(f"{len(valves)} nominal valves for n_axes = {model.shape[0]}")
    h1 = min(g.latency + g.horizon, T)
    for i, v in enumerate(valves):
        out[i, G_H1], out[i, G_H2] = h1, T - h1
        if v is None or v.ideal:
            continue
        wn = v.wn * g.spool_model_scale  # the spool step 4 designs for
        out[i, G_SPOOL], out[i, G_TV] = 1.0, 2.0 * v.damping / wn
        out[i, G_S1A11:G_S1M2 + 1] = spool_segment(h1, wn, v.damping)
        out[i, G_S2A11:G_S2M2 + 1] = spool_segment(T - h1, wn, v.damping)
    return np.ascontiguousarray(out)


def spool_segment(h: float, wn: float, zeta: float) -> tuple[float, ...]:
    """(a11, a12, a21, a22, m1, m2) of the nominal spool lag xv'' = wn^2 (u - xv) - 2 zeta
    wn xv' over ``h`` [s] with u held, in e = xv - u: (e, e')(h) = A (e, e')(0) exactly, and
    the mean of e over the segment (1/h) int_0^h e = m1 e(0) + m2 e'(0) (from wn^2 e =
    -e'' - 2 zeta wn e'); h = 0 gives the identity and the value at the start."""
    if h <= 0.0:
        return 1.0, 0.0, 0.0, 1.0, 1.0, 0.0
    a11, a12, a21, a22 = lag_coefficients.py_func(h, wn, zeta)
    k = 1.0 / (wn * wn * h)
    m1 = -(a21 + 2.0 * zeta * wn * (a11 - 1.0)) * k
    m2 = -((a22 - 1.0) + 2.0 * zeta * wn * a12) * k
    return a11, a12, a21, a22, m1, m2
