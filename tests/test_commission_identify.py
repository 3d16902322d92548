"""``ehs-rt identify``: the excitation and its controller, the experiment through the real
loop (emulated rig in lockstep, and a bus served by an emulator), the acceptance rig, a
tripped limit, bad input."""

from __future__ import annotations

import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ehs_rt.cli import main
from ehs_rt.commission.excitation import (ExcitationController, IdentifySettings, chirp,
                                          excitation_signal, prbs)
from ehs_rt.config import ConfigError
from ehs_rt.physics.params import PlantParams
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.runtime.recorder import Recorder
from ehs_rt.runtime.supervisor import ControlWord, State

#: end to end (subprocesses, whole runs, the commissioning acceptance): the e2e suite
pytestmark = pytest.mark.slow

#: the acceptance rig (examples/rig.toml): away from the paper in every identified
#: parameter; its nominal [model] is the paper's (the fit must not find it in [plant])
RIG = (Path(__file__).resolve().parents[1] / "examples" / "rig.toml").read_text()
TRUE = {"m": 46.0, "kt": 8.7875e-8, "beta_e": 200e6, "Ct": 2.03e-11,
        "natural_frequency_hz": 170.0, "damping": 0.65, "latency_s": 5e-4}
T = 1e-3


def _write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---- the excitation -------------------------------------------------------------------
def test_the_chirp_sweeps_with_one_pressure_swing_below_its_corner():
    n = 4000
    x = chirp(n, T, 1.0, 200.0, 2.0, 20.0)
    assert np.max(np.abs(x)) <= 2.0 + 1e-12
    # the first second (1 .. 3.8 Hz) stays near amplitude f / corner, the last near 2 V
    assert np.max(np.abs(x[:1000])) < 2.0 * 3.8 / 20.0 + 1e-3
    assert np.max(np.abs(x[-200:])) > 1.9
    # zero crossings get denser: the end sweeps faster than the start
    crossings = np.flatnonzero(np.diff(np.sign(x)) != 0)
    assert np.sum(crossings > 3000) > 20 * np.sum(crossings < 1000)


def test_the_prbs_holds_each_bit_for_its_length():
    x = prbs(1000, T, 2e-3, 0.5)
    assert set(np.unique(x)) == {-0.5, 0.5}
    assert np.all(x[0::2] == x[1::2])
    assert abs(np.mean(x)) < 0.05


def test_the_signal_settles_first_and_has_the_experiment_s_length():
    s = IdentifySettings(duration_s=3.0, settle_s=0.5, signal="chirp+prbs")
    x = excitation_signal(s, T)
    assert x.size == 3000 and np.all(x[:500] == 0.0) and np.any(x[500:] != 0.0)
    assert set(np.unique(x[-300:])) <= {-0.5, 0.5}  # the PRBS comes last
    assert excitation_signal(IdentifySettings(duration_s=3.0, signal="prbs"), T).size == 3000


@pytest.mark.parametrize("kw, words", [
    ({"settle_s": 9.0}, "settle_s = 9.0 must be below duration_s"),
    ({"chirp_f0_hz": 300.0}, "chirp_f0_hz = 300.0 must be below chirp_f1_hz"),
    ({"kp": -1.0}, "[identify] kp = -1.0 is out of range"),
    ({"signal": "noise"}, "[identify] signal = 'noise' is invalid"),
])
def test_bad_identify_settings_name_the_key(kw, words):
    with pytest.raises(ConfigError) as exc:
        IdentifySettings(**kw)
    assert words in str(exc.value)


def test_the_rate_limits_the_chirp_and_the_prbs_bit():
    with pytest.raises(ConfigError, match="below 250 Hz"):
        excitation_signal(IdentifySettings(chirp_f1_hz=300.0), 2e-3)
    with pytest.raises(ConfigError, match="one period"):
        excitation_signal(IdentifySettings(prbs_bit_s=5e-4), T)


def test_the_controller_adds_the_signal_to_the_pid_pauses_it_off_band_and_limits_u():
    s = IdentifySettings(duration_s=1.0, settle_s=0.0, band_m=0.01, u_limit_v=1.5,
                         chirp_amplitude_v=5.0, chirp_corner_hz=1.0)
    ctrl = ExcitationController(s, T, PlantParams())
    ctrl.reset(np.zeros(1), np.zeros(1))
    ctrl.x1d_in[0] = 0.0
    u_on = [float(ctrl.step_in_place()[0]) for _ in range(200)]  # y = hold: PID output 0
    np.testing.assert_allclose(u_on, np.clip(ctrl.signal[:200], -1.5, 1.5), atol=1e-9)
    assert max(abs(v) for v in u_on) == pytest.approx(1.5)
    ctrl.y_in[0] = 0.02  # beyond the band: the PID alone
    u_off = float(ctrl.step_in_place()[0])
    assert ctrl.paused == 1 and u_off == pytest.approx(-s.kp * 0.02 - s.ki * 0.02 * T, rel=0.05)
    ctrl.y_in[0] = 0.007  # inside the band, not yet within half of it: still off
    ctrl.step_in_place()
    ctrl.y_in[0] = 0.004  # within half the band: the excitation again
    ctrl.step_in_place()
    assert ctrl.paused == 2 and not ctrl.finished
    for _ in range(2000):
        ctrl.step_in_place()
    assert ctrl.finished and ctrl.t == pytest.approx(2.203, abs=1e-9)


# ---- the experiment through the loop --------------------------------------------------
@pytest.fixture(scope="module")
def acceptance(tmp_path_factory):
    """identify --emulate on the acceptance rig, once for the module: (rc, stdout, files)."""
    d = tmp_path_factory.mktemp("identify")
    rig = _write(d, RIG)
    files = {k: d / n for k, n in (("out", "identified.toml"), ("json", "fit.json"),
                                   ("plot", "plots"), ("record", "exp.npz"))}
    from io import StringIO
    from contextlib import redirect_stdout

    buf = StringIO()
    t0 = time.perf_counter()
    with redirect_stdout(buf):
        rc = main(["identify", "--emulate", "--config", str(rig), "--out", str(files["out"]),
                   "--json", str(files["json"]), "--plot", str(files["plot"]),
                   "--record", str(files["record"])])
    files["seconds"] = time.perf_counter() - t0
    files["rig"] = rig
    return rc, buf.getvalue(), files


@pytest.mark.slow
def test_identify_emulate_recovers_the_acceptance_rig_within_30_s(acceptance):
    rc, out, f = acceptance
    assert rc == 0, out
    doc = json.loads(f["json"].read_text())
    assert set(doc) == {"params", "ci95", "fit", "sensors"}
    assert set(doc["params"]) == {"m", "B", "beta_e", "kt", "Ct", "natural_frequency_hz",
                                  "damping", "latency_s"} == set(doc["ci95"])
    p = doc["params"]
    for key in ("natural_frequency_hz", "m", "kt", "beta_e"):
        assert p[key] == pytest.approx(TRUE[key], rel=0.05), key
    assert p["Ct"] == pytest.approx(TRUE["Ct"], rel=0.20)
    assert abs(p["latency_s"] - TRUE["latency_s"]) <= 1e-4
    # the load pressure's residual is the sensors' white noise (P_A - P_B: sqrt(2) x the
    # [sensors] default per transducer) and what the fit leaves: that part under 1 % of the
    # signal's spread, and the noise itself there (the residual is not below its floor)
    fit = doc["fit"]
    floor = math.sqrt(2.0) * SensorParams().pressure_noise_pa
    spread = fit["pressure_rms_pa"] / fit["pressure_nrmse"]
    assert fit["pressure_rms_pa"] >= 0.9 * floor, fit
    assert math.sqrt(max(fit["pressure_rms_pa"] ** 2 - floor ** 2, 0.0)) < 0.01 * spread, fit
    assert fit["spool_samples"] > 500
    assert "95 % interval" in out and "residual: load pressure" in out
    assert sorted(x.name for x in f["plot"].glob("*.png")) == ["identify_fit.png",
                                                              "identify_zoom.png"]
    assert f["seconds"] <= 30.0


@pytest.mark.slow
def test_identify_emulate_estimates_the_sensors_noise_and_writes_it(tmp_path):
    """The acceptance rig with 0.5 um of position noise and 10 kPa on each pressure: both
    figures within 20 % (and their intervals), the plant within the bounds it has
    without noise, [sensors] and [model_ranges] written for tune."""
    rig = _write(tmp_path, RIG + "\n[sensors]\nposition_noise_m = 5e-7\npressure_noise_pa = 1e4\n")
    out, js = tmp_path / "identified.toml", tmp_path / "fit.json"
    assert main(["identify", "--emulate", "--config", str(rig), "--out", str(out),
                 "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    sens = doc["sensors"]
    assert sens["position_noise_m"] == pytest.approx(5e-7, rel=0.2)
    assert sens["pressure_noise_pa"] == pytest.approx(1e4, rel=0.2)
    assert 0 < sens["position_noise_m_ci95"] < 0.2 * sens["position_noise_m"]
    p = doc["params"]
    for key in ("natural_frequency_hz", "m", "kt", "beta_e"):
        assert p[key] == pytest.approx(TRUE[key], rel=0.05), key
    assert p["Ct"] == pytest.approx(TRUE["Ct"], rel=0.20)
    assert abs(p["latency_s"] - TRUE["latency_s"]) <= 1e-4
    tables = tomllib.loads(out.read_text())
    assert tables["sensors"]["position_noise_m"] == sens["position_noise_m"]
    assert tables["sensors"]["pressure_noise_pa"] == sens["pressure_noise_pa"]
    lo, hi = tables["model_ranges"]["m"]
    assert lo < p["m"] < hi and hi - lo == pytest.approx(2 * 3.0 * doc["ci95"]["m"])
    assert tables["model_ranges"]["safety_factor"] == 3.0


@pytest.mark.slow
def test_the_excitation_stays_inside_its_band_and_the_pressure_limits(acceptance):
    rc, _, f = acceptance
    data = Recorder.load(f["record"])
    active = data["state"] == State.ACTIVE
    y = data["y"][active]
    assert rc == 0 and active.sum() >= 7900
    assert np.max(np.abs(y - y[0])) < IdentifySettings().band_m
    assert max(np.max(data["p_a"][active]), np.max(data["p_b"][active])) < 10e6
    assert np.max(np.abs(data["u"][active])) <= IdentifySettings().u_limit_v
    assert data["fault"].max() == 0


@pytest.mark.slow
def test_the_identified_file_is_a_complete_axis_file_every_program_takes(acceptance, capsys):
    rc, _, f = acceptance
    tables = tomllib.loads(f["out"].read_text())
    model = tables["model"]
    assert model["m"] == pytest.approx(46.0, rel=0.05) and model["A"] == 2e-4
    assert model["spool_model"] == "second_order"
    assert model["natural_frequency_hz"] == pytest.approx(170.0, rel=0.05)
    assert tables["controller"]["latency"] == pytest.approx(5e-4, abs=1e-4)
    assert tables["plant"]["m"] == 46.0 and tables["emulator"]["latency_s"] == 5e-4
    assert main(["sim", "--case", "2", "--duration", "1", "--config", str(f["out"])]) in (0, 1)
    capsys.readouterr()


@pytest.mark.slow
def test_identify_from_the_recording_fits_the_same(acceptance, tmp_path, capsys):
    _, _, f = acceptance
    out = tmp_path / "again.json"
    assert main(["identify", "--from", str(f["record"]), "--config", str(f["rig"]),
                 "--json", str(out)]) == 0
    again = json.loads(out.read_text())["params"]
    first = json.loads(f["json"].read_text())["params"]
    for key, value in first.items():
        assert again[key] == pytest.approx(value, rel=1e-9), key
    capsys.readouterr()


@pytest.mark.slow
@pytest.mark.parametrize("limits, fault", [
    ("[limits]\nstroke_min = -0.004\nstroke_max = 0.004\n", "STROKE_LIMIT"),
    ("[limits]\npressure_max = 4.0e6\n", "PRESSURE_LIMIT"),
])
def test_a_tripped_limit_stops_the_experiment_with_the_safe_command(tmp_path, capsys,
                                                                   limits, fault):
    rig = _write(tmp_path, RIG + limits)
    rec = tmp_path / "trip.npz"
    rc = main(["identify", "--emulate", "--config", str(rig), "--record", str(rec),
               "--out", str(tmp_path / "no.toml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and fault in err[0] and "HOLD" in err[0] and "[limits]" in err[0]
    assert not (tmp_path / "no.toml").exists()
    data = Recorder.load(rec)
    tripped = np.flatnonzero(data["state"] == State.FAULT)
    assert tripped.size > 0
    k = tripped[0]
    # the safe command from the cycle the fault was detected in, and the run ended soon
    assert np.all(data["control_word"][k:] == int(ControlWord.HOLD))
    assert np.all(data["u"][k:] == 0.0)
    assert data["t"].size - k < 50 and data["t"][-1] < IdentifySettings().duration_s


def test_bad_identify_input_exits_2_with_one_line(tmp_path, capsys):
    for text, words in (("[identify]\nfrequency = 3\n", "[identify] unknown key 'frequency'"),
                        ("[identify]\nchirp_f1_hz = 600.0\n", "chirp_f1_hz = 600"),
                        ("[identfy]\n", "unknown table [identfy]")):
        rig = _write(tmp_path, RIG + text)
        assert main(["identify", "--emulate", "--config", str(rig)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err


@pytest.mark.slow
@pytest.mark.timing
def test_identify_on_a_bus_served_by_an_emulator(tmp_path, capsys, virtual_channel):
    """The bus path (-i/-c): the loop in real time on a virtual channel, an emulator node on
    it in its own thread (lockstep, one period per SYNC; the loop's cycle stretched 5x).
    On the real clock: an attempt that a stalled machine tripped into a timeout fault (a
    5.6 ms stall did SENSOR_TIMEOUT at load 5) is run again, with its line as a warning."""
    import can

    from ehs_rt.config import load_toml
    from firmware_sim.config import load_emulator_config, load_plant_config
    from firmware_sim.emulator import Emulator
    from realclock import retry_when_spoiled

    rig = _write(tmp_path, RIG + '[loop]\ntime_scale = 5.0\n[identify]\nduration_s = 1.6\n'
                 'settle_s = 0.3\n')
    raw = load_toml(rig)
    raw["emulator"]["mode"] = "lockstep"
    plant, dist = load_plant_config(raw)
    out = tmp_path / "fit.json"

    def attempt():
        bus = can.Bus(interface="virtual", channel=virtual_channel)
        emu = Emulator(bus, config=load_emulator_config(raw), plant_params=plant,
                       disturbance=dist, mode="lockstep")
        emu.start()
        try:
            rc = main(["identify", "-i", "virtual", "-c", virtual_channel, "--config", str(rig),
                       "--json", str(out)])
        finally:
            emu.stop()
            bus.shutdown()
        return rc, capsys.readouterr()

    def spoiled(outcome):
        rc, captured = outcome
        timeouts = ("tripped SENSOR_TIMEOUT", "tripped VALVE_FAULT", "tripped OVERRUN_BUDGET")
        return captured.err.strip() if rc == 1 and any(t in captured.err for t in timeouts) else None

    rc, captured = retry_when_spoiled(attempt, spoiled)
    assert rc == 0, captured.err
    p = json.loads(out.read_text())["params"]
    assert p["m"] == pytest.approx(46.0, rel=0.2) and p["kt"] == pytest.approx(8.79e-8, rel=0.1)
    assert "experiment on the bus virtual" in captured.out
