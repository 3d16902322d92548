"""The identification model and fit, offline: the fit's valve/pressure model is the plant's
physics, the fit recovers the parameters of rigs away from the paper from a recording as
the bus carries it, and a recording it cannot use is refused with one line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_rt.cli import main
from ehs_rt.commission.excitation import ExcitationController, IdentifySettings
from ehs_rt.commission.fit import fit_recording
from ehs_rt.commission.fitmodel import mechanics_responses, simulate_valve, spool_means
from ehs_rt.commission.recording import samples_from_recording
from ehs_rt.config import ConfigError
from ehs_rt.physics.params import DisturbanceParams, PlantParams, pack_params
from ehs_rt.physics.plant import Plant
from ehs_rt.physics.valve import ValveParams, lag_step
from ehs_rt.sim.loop import delay_split

T = 1e-3


def _drive(plant: Plant, u: np.ndarray, latency: float, step=None) -> dict[str, np.ndarray]:
    """The plant under commands (``u`` given, or ``step(k, y, x3) -> u_k``) applied at
    t_k + latency; the true samples at each t_k."""
    n = u.size
    nn, r = delay_split(latency, T)
    rec = {k: np.zeros(n + 1) for k in ("y", "pl", "xv")}
    p = plant.params_obj
    for k in range(n + 1):
        rec["y"][k] = plant.x[0, 0]
        rec["pl"][k] = p.m * plant.x[0, 2] / p.A
        rec["xv"][k] = plant.spool[0, 0]
        if k == n:
            break
        if step is not None:
            u[k] = step(k, plant.x[0, 0], plant.x[0, 2])
        held = lambda j: np.array([u[j] if j >= 0 else 0.0])  # noqa: E731
        if r > 0:
            plant.advance(r, held(k - nn - 1))
        plant.advance(T - r, held(k - nn))
    return rec


def test_the_fit_s_valve_model_is_the_plant_s_physics():
    """Fed the plant's own commands and mean piston velocity, the fit's pressure model
    reproduces the plant's load pressure (the disturbance acts on the mechanics only)."""
    n, latency = 3000, 0.7e-3
    rng = np.random.default_rng(1)
    u = np.repeat(rng.choice([-0.5, 0.5], n // 2), 2) + 0.2 * np.sin(2 * np.pi * 3 * T * np.arange(n))
    p = PlantParams(m=46.0, Ct=2e-11)
    v = ValveParams(natural_frequency_hz=170.0, damping=0.65)
    rec = _drive(Plant(p, DisturbanceParams(d1_amplitude=150.0), valve=v), u, latency)
    out_pl, out_xv = np.zeros(n), np.zeros(n)
    simulate_valve(u, np.diff(rec["y"]) / T, T, latency, v.wn, v.damping, 10.0,
                   pack_params(p)[0], 0.0, 0.0, out_pl, out_xv)
    assert np.max(np.abs(out_xv - rec["xv"][:n])) < 1e-12
    assert np.max(np.abs(out_pl - rec["pl"][:n])) < 1e-4 * np.max(np.abs(rec["pl"]))
    # a 0.1 ms latency error is far outside that
    simulate_valve(u, np.diff(rec["y"]) / T, T, latency + 1e-4, v.wn, v.damping, 10.0,
                   pack_params(p)[0], 0.0, 0.0, out_pl, out_xv)
    assert np.max(np.abs(out_pl - rec["pl"][:n])) > 1e-3 * np.max(np.abs(rec["pl"]))


def test_spool_means_are_the_exact_means_of_the_delayed_spool():
    rng = np.random.default_rng(2)
    u = rng.uniform(-1, 1, 50)
    wn, zeta, latency = 2 * math.pi * 150.0, 0.7, 1.3e-3
    out = np.zeros(u.size)
    spool_means(u, T, latency, wn, zeta, 0.0, out)
    # the same spool on a fine grid of exact steps, then the trapezoid mean
    fine = 2000
    h = T / fine
    e_pos, vel = 0.0, 0.0
    nn, r = delay_split(latency, T)
    means = []
    for k in range(u.size):
        samples = [e_pos]
        for j in range(fine):
            t = j * h
            idx = k - nn - 1 if t < r - 1e-15 else k - nn
            uc = u[idx] if idx >= 0 else 0.0
            e1, vel, _ = lag_step.py_func(e_pos - uc, vel, h, wn, zeta)
            e_pos = uc + e1
            samples.append(e_pos)
        s = np.array(samples)
        means.append(np.mean(0.5 * (s[1:] + s[:-1])))
    np.testing.assert_allclose(out, means, atol=2e-6)


def test_mechanics_responses_solve_the_ode_from_rest():
    from scipy.integrate import solve_ivp

    m, B, n = 46.0, 80.0, 400
    t = np.arange(n) * T
    w = 300.0 * np.sin(2 * np.pi * 4 * t) + 50.0 * t
    resp = mechanics_responses(T, m, B, w[:, None])[:, 0]
    sol = solve_ivp(lambda tt, s: [s[1], (np.interp(tt, t, w) - B * s[1]) / m], (0, t[-1]),
                    [0.0, 0.0], t_eval=t, rtol=1e-11, atol=1e-14, max_step=T / 4)
    assert np.max(np.abs(resp - sol.y[0])) < 1e-6 * np.max(np.abs(sol.y[0]))


def _quantise(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step


def _offline_experiment(plant_p: PlantParams, valve: ValveParams, latency: float,
                        settings: IdentifySettings, nominal: PlantParams) -> dict[str, np.ndarray]:
    """The excitation experiment without the bus: the controller on the true plant, the
    recording as the bus carries it (10 nm LVDT counts, 500 Pa pressure counts, the
    reported spool every 10 periods, one period late)."""
    ctrl = ExcitationController(settings, T, nominal)
    plant = Plant(plant_p, DisturbanceParams(), valve=valve)
    plant.reset()
    n = int(round(settings.duration_s / T))
    u = np.zeros(n)
    ctrl.reset(np.zeros(1), np.zeros(1))

    def step(k, y, x3):
        ctrl.y_in[0] = _quantise(np.array([y]), 1e-8)[0]
        pl = _quantise(np.array([plant_p.m * x3 / plant_p.A]), 500.0)[0]
        ctrl.x3_in[0] = pl * nominal.A / nominal.m
        ctrl.x1d_in[0] = ctrl.x1d_dot_in[0] = 0.0
        return float(ctrl.step_in_place()[0])

    rec = _drive(plant, u, latency, step)
    mid = 0.5 * plant_p.Ps
    spool = np.full(n, np.nan)
    spool[1::10] = rec["xv"][:n][0::10][: spool[1::10].size] * 10.0  # % of 10 V, one period late
    return {"t": np.arange(n) * T, "y": _quantise(rec["y"][:n], 1e-8),
            "p_a": _quantise(mid + 0.5 * rec["pl"][:n], 500.0),
            "p_b": _quantise(mid - 0.5 * rec["pl"][:n], 500.0), "u": u,
            "state": np.full(n, 2.0), "spool_pct": np.where(np.isfinite(spool), spool, np.nan)}


RIGS = {
    "acceptance": (PlantParams(m=46.0, Ct=7e-12 * 2.9, kt=9.25e-8 * 0.95),
                   ValveParams(natural_frequency_hz=170.0, damping=0.65), 0.5e-3),
    "heavy, slow spool, late bus": (PlantParams(m=75.0, B=150.0, Ct=3e-12, beta_e=3e8),
                                    ValveParams(natural_frequency_hz=90.0, damping=0.9), 1.4e-3),
}


@pytest.mark.parametrize("rig", list(RIGS))
def test_the_fit_recovers_rigs_away_from_the_paper(rig):
    true_p, true_v, latency = RIGS[rig]
    nominal = PlantParams()
    data = _offline_experiment(true_p, true_v, latency, IdentifySettings(duration_s=6.0), nominal)
    smp = samples_from_recording(data, nominal.u_max)
    res = fit_recording(smp, nominal, ValveParams())
    p = res.params
    for key, truth, tol in (("m", true_p.m, 0.02), ("kt", true_p.kt, 0.01),
                            ("beta_e", true_p.beta_e, 0.01), ("Ct", true_p.Ct, 0.05),
                            ("natural_frequency_hz", true_v.natural_frequency_hz, 0.01),
                            ("damping", true_v.damping, 0.02)):
        assert p[key] == pytest.approx(truth, rel=tol), key
    assert p["latency_s"] == pytest.approx(latency, abs=2e-5)
    assert all(res.ci95[k] > 0 and math.isfinite(res.ci95[k]) for k in res.ci95)
    assert res.fit["pressure_nrmse"] < 0.01 and res.fit["spool_offset_periods"] == 1


def test_a_recording_without_the_needed_columns_exits_2_naming_them(tmp_path, capsys):
    path = tmp_path / "run.npz"
    np.savez(path, t=np.arange(3000) * T, y=np.zeros(3000), p_a=np.zeros(3000), u=np.zeros(3000))
    assert main(["identify", "--from", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: p_b" in err[0] and "t, y, p_a, p_b, u" in err[0]


@pytest.mark.parametrize("state, words", [
    (np.zeros(3000), "no ACTIVE run"),
    (np.where(np.arange(3000) < 500, 2.0, 3.0), "0.500 s"),
])
def test_a_recording_without_a_long_enough_active_run_is_refused(state, words):
    data = {"t": np.arange(3000) * T, "y": np.zeros(3000), "p_a": np.zeros(3000),
            "p_b": np.zeros(3000), "u": np.zeros(3000), "state": state}
    with pytest.raises(ConfigError, match=words):
        samples_from_recording(data, 10.0)


def test_pressures_that_do_not_follow_the_valve_are_refused():
    n = 3000
    rng = np.random.default_rng(0)
    data = {"t": np.arange(n) * T, "y": np.zeros(n), "p_a": 3.5e6 + rng.normal(0, 1e3, n),
            "p_b": np.full(n, 3.5e6), "u": rng.normal(0, 1, n)}
    with pytest.raises(ConfigError, match="do not follow the valve command"):
        fit_recording(samples_from_recording(data, 10.0), PlantParams(), ValveParams())


@pytest.mark.parametrize("plant, valve, latency", [
    (PlantParams(m=20.0, Ct=7e-12 * 0.3), ValveParams(natural_frequency_hz=300.0, damping=0.5), 0.0),
    (PlantParams(m=100.0, Ct=7e-12 * 5.0), ValveParams(natural_frequency_hz=50.0, damping=0.9), 2e-3),
    (PlantParams(m=100.0, B=0.0, Ct=7e-12 * 0.3), ValveParams(natural_frequency_hz=300.0), 2e-3),
    (PlantParams(m=20.0, Ct=7e-12 * 5.0, beta_e=8e8), ValveParams(natural_frequency_hz=50.0), 0.0),
], ids=["light-tight-fast", "heavy-leaky-slow-late", "heavy-tight-no-friction-late",
        "light-leaky-stiff-slow"])
def test_the_experiment_s_position_loop_holds_plausible_rigs(plant, valve, latency):
    """The conservative PID with the excitation on top, on rigs far from the nominal model
    it was set for: stable (the position stays about inside the stroke guard's band, the
    load pressure well inside the supply) and still holding at the end (a leaky rig with
    an offset: the integral is slow on purpose; ki = 40 V/(m s) diverges on the heavy,
    late rigs)."""
    s = IdentifySettings()
    data = _offline_experiment(plant, valve, latency, s, PlantParams())
    y, pl = data["y"], data["p_a"] - data["p_b"]
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 1.1 * s.band_m
    assert np.max(np.abs(pl)) < 0.8 * plant.Ps
    assert np.max(np.abs(y[-500:])) < s.band_m
