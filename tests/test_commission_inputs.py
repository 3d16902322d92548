"""Commissioning's inputs, refused before any work: a recording with gaps, a NaN or a time
that goes back (``identify --from``), an output that cannot be written (``identify
--out``, checked before the experiment); and what a score means (``objective``)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.cli import main
from ehs_rt.commission.recording import samples_from_recording
from ehs_rt.commission.objective import Evaluation, Objective
from ehs_rt.commission.uncertainty import tune_settings
from ehs_rt.config import ConfigError

T = 1e-3


def _recording(n: int = 4000) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    return {"t": np.arange(n) * T, "y": rng.normal(0, 1e-6, n), "p_a": np.full(n, 4e6),
            "p_b": np.full(n, 3e6), "u": rng.normal(0, 1, n), "state": np.full(n, 2.0)}


def test_a_nan_or_an_inf_in_a_needed_column_is_refused_naming_the_row():
    data = _recording()
    data["y"][1234] = np.nan
    data["y"][2000] = np.nan
    with pytest.raises(ConfigError, match=r"column y is nan at row 1234 \(2 such row"):
        samples_from_recording(data, 10.0)
    data = _recording()
    data["u"][17] = np.inf
    with pytest.raises(ConfigError, match="column u is inf at row 17"):
        samples_from_recording(data, 10.0)
    data = _recording()
    data["state"][:100] = 0.0
    data["p_a"][50] = np.nan  # outside the ACTIVE run: not fitted, not refused
    assert samples_from_recording(data, 10.0).rows == (100, 3999)


def test_rows_removed_from_a_recording_are_refused_not_fitted_as_if_there_were_none():
    data = _recording()
    keep = np.random.default_rng(2).random(4000) > 0.05  # 5 % of the rows removed
    cut = {k: v[keep] for k, v in data.items()}
    with pytest.raises(ConfigError) as exc:
        samples_from_recording(cut, 10.0)
    msg = str(exc.value)
    assert f"has {int(np.sum(np.diff(np.flatnonzero(keep)) > 1))} gap(s) in column t" in msg
    assert "the fit needs at least 1 s" in msg


def test_a_gap_splits_the_run_and_the_longest_stretch_is_fitted():
    data = _recording()
    keep = np.ones(4000, bool)
    keep[1000:1010] = False  # one gap of 11 periods
    cut = {k: v[keep] for k, v in data.items()}
    smp = samples_from_recording(cut, 10.0)
    assert smp.gaps == 1 and smp.rows == (1000, 3989) and smp.n == 2990
    assert smp.t[0] == 0.0 and np.allclose(np.diff(smp.t), T)


def test_a_time_column_that_goes_back_is_refused_naming_the_row():
    data = _recording()
    data["t"][500] = data["t"][498]
    with pytest.raises(ConfigError, match="column t does not increase at row 500"):
        samples_from_recording(data, 10.0)


def test_identify_from_a_recording_with_a_nan_exits_2_with_one_line(tmp_path, capsys):
    data = _recording()
    data["p_b"][321] = np.nan
    path = tmp_path / "run.npz"
    np.savez(path, **data)
    assert main(["identify", "--from", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "column p_b is nan at row 321" in err[0], err


@pytest.mark.parametrize("flag", ["--out", "--json", "--record", "--plot"])
def test_identify_checks_its_outputs_before_the_experiment(tmp_path, capsys, monkeypatch, flag):
    import ehs_rt.commission.identify as ident

    def no_experiment(*a, **k):
        raise AssertionError("the experiment ran before the output was checked")

    monkeypatch.setattr(ident, "emulated_experiment", no_experiment)
    (tmp_path / "a-file").write_text("")
    missing = tmp_path / ("a-file" if flag == "--plot" else "nowhere") / "x"
    assert main(["identify", "--emulate", flag, str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"ehs-rt identify: error: {flag} "), err
    if os.geteuid() != 0 and flag != "--plot":  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert main(["identify", "--emulate", flag, str(ro / "x.toml")]) == 2
        assert "is not writable" in capsys.readouterr().err
    if flag != "--plot":  # a folder where a file must go
        assert main(["identify", "--emulate", flag, str(tmp_path)]) == 2
        assert "is a folder" in capsys.readouterr().err


# ---- what a score means -------------------------------------------------------------
@pytest.fixture(scope="module")
def small_objective():
    raw = {"valve": {"spool_model": "ideal"}, "model": {"spool_model": "ideal"},
           # the paper's sensor: the static-valve design is smooth on it (the default
           # sensor's white noise shakes its command by 0.8 V)
           "sensors": {"position_noise_m": 0.0, "pressure_noise_pa": 0.0,
                       "position_lsb_m": 0.0, "pressure_lsb_pa": 0.0},
           "tune": {"latency": [1.0, 1.0], "mass": [0.8, 1.2], "leakage": [1.0, 1.0],
                    "beta_e": [1.0, 1.0], "search": ["k1"]}}
    axis = axis_config(raw)

    def make(objective: str) -> Objective:
        s, r = tune_settings({"tune": {**raw["tune"], "objective": objective}})
        return Objective(axis, s, r)

    return make


def _evaluation(rms: list[list[float]]) -> Evaluation:
    a = np.array(rms)
    return Evaluation(a, np.zeros_like(a), np.ones(a.shape, bool), np.ones_like(a), a.size)


def test_the_worst_objective_scores_the_worst_corner_and_the_nominal_one_the_nominal():
    nominal_best = _evaluation([[2e-6, 8e-6], [1e-6, 1e-6], [9e-6, 4e-6]])
    geo = [np.sqrt(2e-6 * 8e-6), 1e-6, 6e-6]
    assert nominal_best.scores() == pytest.approx(geo)
    raw = {"valve": {"spool_model": "ideal"}, "model": {"spool_model": "ideal"}}
    obj = Objective.__new__(Objective)  # score() needs the settings alone
    for objective, want in (("worst", 6e-6), ("nominal", geo[0])):
        obj.settings = tune_settings({"tune": {"objective": objective}})[0]
        assert obj.score(nominal_best) == pytest.approx(want), objective
    # not smooth in one corner: infeasible whatever the figures
    rough = _evaluation([[1e-6, 1e-6], [1e-6, 1e-6]])
    rough.smooth[1, 0] = False
    assert obj.score(rough) == 1.0
    assert raw  # the axis does not matter to the score


def test_the_worst_objective_prunes_and_scores_by_the_worst_plant(small_objective):
    """On a real axis: the score of "worst" is the largest corner's, at least the nominal
    one's; the batch's bound (nominal + hardest corner) never exceeds the final score."""
    worst, nominal = small_objective("worst"), small_objective("nominal")
    g = worst.start
    ev = worst.everywhere(g)
    assert ev.smooth.all() and len(worst.corners) == 3
    s = ev.scores()
    assert worst.score(ev) == pytest.approx(float(np.max(s)))
    assert worst.score(ev) > s[0] * (1 + 1e-6)  # a corner is worse than the nominal model
    assert nominal.score(nominal.everywhere(g)) == pytest.approx(float(s[0]))
    (v,) = worst.evaluate([g], best=1.0)
    assert v.state == "complete" and v.value == pytest.approx(worst.score(ev))
    (p,) = worst.evaluate([g], best=float(s[0]) * 0.999)  # the nominal model beats it
    assert p.state == "pruned" and s[0] <= p.bound <= v.value


# ---- the sensors' noise ----------------------------------------------------------------
@pytest.mark.parametrize("sigma_y, sigma_p", [(5e-7, 1e4), (1e-7, 2e3), (2e-6, 5e4)])
def test_the_noise_estimate_finds_white_noise_under_slow_motion_within_its_interval(
        sigma_y, sigma_p):
    from ehs_rt.commission.noise import estimate_noise
    from ehs_rt.commission.recording import Samples

    rng = np.random.default_rng(3)
    n = 500
    t = np.arange(n) * T
    lsb_y, lsb_p = 1e-8, 500.0
    q = lambda x, lsb: np.round(x / lsb) * lsb  # noqa: E731
    # a drift of 2 cm in 0.5 s under the noise (examples/rig.toml's settle phase)
    drift = 0.02 * (t / 0.5) ** 2 + 0.01 * np.sin(2.0 * t) + 1e-6 * np.sin(np.pi * t)
    y = q(drift + rng.normal(0, sigma_y, n), lsb_y)
    pa = q(4e6 + 2e4 * np.sin(3.0 * t) + rng.normal(0, sigma_p, n), lsb_p)
    pb = q(3e6 + rng.normal(0, sigma_p, n), lsb_p)
    smp = Samples(T, t, y, pa - pb, np.zeros(n), np.full(n, np.nan), np.ones(n), "test")
    est = estimate_noise(smp, 0.5, lsb_y, lsb_p)
    assert est is not None and est.samples == 500
    assert abs(est.position_m - sigma_y) <= est.position_ci95 * 1.5
    assert abs(est.pressure_pa - sigma_p) <= est.pressure_ci95 * 1.5
    assert est.position_ci95 == pytest.approx(0.094 * est.position_m, rel=0.05)  # +-9.4 %
    assert est.position_m == pytest.approx(sigma_y, rel=0.2)
    assert est.pressure_pa == pytest.approx(sigma_p, rel=0.2)


def test_the_smoothness_limit_follows_the_sensor_s_white_noise():
    from ehs_rt.commission.objective import DU_NOISY, DU_QUIET, smooth_limits
    from ehs_rt.physics.sensor import SensorParams

    s = tune_settings({})[0]
    assert smooth_limits(SensorParams(), s)[1] == DU_NOISY == 0.07  # 0.5 um + 10 kPa
    quiet = SensorParams(position_noise_m=0.0, pressure_noise_pa=0.0)
    assert smooth_limits(quiet, s)[1] == DU_QUIET == 0.02
    # what identify estimates on a sensor without white noise: below one LSB
    assert smooth_limits(quiet.replace(position_noise_m=1.3e-9, pressure_noise_pa=135.0), s)[1] == 0.02
    assert smooth_limits(quiet.replace(pressure_noise_pa=2e3), s)[1] == 0.07
    assert smooth_limits(SensorParams(), tune_settings({"tune": {"du_rms_max": 0.05}})[0])[1] == 0.05
    # the nominal model is held to the shipped design's lines on the nominal axis (issue 19:
    # 0.06 V on the default sensor, 0.01 V without white noise); du_rms_max sets both
    from ehs_rt.commission.objective import DU_NOISY_NOMINAL, DU_QUIET_NOMINAL, smooth_limits

    assert smooth_limits(SensorParams(), s) == (DU_NOISY_NOMINAL, DU_NOISY) == (0.06, 0.07)
    assert smooth_limits(quiet, s) == (DU_QUIET_NOMINAL, DU_QUIET) == (0.01, 0.02)
    assert smooth_limits(quiet.replace(pressure_noise_pa=2e3), s) == (0.06, 0.07)
    assert smooth_limits(SensorParams(),
                         tune_settings({"tune": {"du_rms_max": 0.05}})[0]) == (0.05, 0.05)
