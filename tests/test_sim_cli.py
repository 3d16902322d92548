"""``ehs-rt sim`` / ``reproduce`` / ``bench step``: outputs and bad input (exit 2, one line)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_rt.axis.config import AXIS_TABLES, axis_config, load_axis_config
from ehs_rt.cli import main
from ehs_rt.config import ConfigError
from ehs_rt.control import design_gains, make_controller
from ehs_rt.physics import ValveParams

ROOT = Path(__file__).resolve().parents[1]


def test_sim_json_and_plots(tmp_path, capsys):
    out = tmp_path / "out.json"
    cfg = tmp_path / "ideal.toml"  # the paper's valve and sensor: smooth with today's gains
    cfg.write_text('[valve]\nspool_model = "ideal"\n[sensors]\nposition_noise_m = 0.0\n'
                   'pressure_noise_pa = 0.0\nposition_lsb_m = 0.0\npressure_lsb_pa = 0.0\n')
    rc = main(["sim", "--case", "2", "--controller", "cfvftc-adc", "--duration", "4",
               "--latency-us", "400", "--json", str(out), "--plot", str(tmp_path / "p"),
               "--config", str(cfg)])
    assert rc == 0
    data = json.loads(out.read_text())
    for key in ("case", "controller", "rate_hz", "duration_s", "mean", "median", "rms",
                "max_abs", "rms_after_3s", "du_rms", "du_rms_after_1s", "valve", "sensors",
                "u_noise_rms"):
        assert key in data
    assert data["case"] == 2 and data["duration_s"] == 4.0 and data["rate_hz"] == 1000.0
    assert 0 < data["rms"] < 1e-4
    assert 0 < data["du_rms_after_1s"] < 0.05  # smooth: no limit cycle
    assert data["valve"]["spool_model"] == "ideal"
    pngs = sorted(p.name for p in (tmp_path / "p").glob("*.png"))
    assert len(pngs) == 4 and all(p.startswith("case2_cfvftc-adc_") for p in pngs)
    assert "real time" in capsys.readouterr().out


def test_example_config_loads_and_equals_the_defaults():
    cfg = load_axis_config(ROOT / "examples" / "axis.toml")
    assert cfg.gains == design_gains(ValveParams())  # derived from the default valve
    assert cfg.model == cfg.plant
    assert cfg.valve == cfg.model_valve == ValveParams()
    from ehs_rt.config import load_toml
    from firmware_sim.config import ValveConfig, load_emulator_config
    # every [valve] key is written out, the node's too, at its default
    valve_t = load_toml(ROOT / "examples" / "axis.toml")["valve"]
    assert set(valve_t) == set(ValveConfig.__dataclass_fields__)
    assert load_emulator_config({"valve": valve_t}).valve == ValveConfig()
    assert cfg.trajectory is not None and cfg.trajectory.kind == "case1"


def test_model_table_defaults_to_plant_and_other_tables_pass():
    cfg = axis_config({"plant": {"m": 44.0}, "loop": {"rate": 500}})
    assert cfg.model.m == 44.0 and cfg.plant.m == 44.0
    cfg = axis_config({"plant": {"m": 44.0}, "model": {"m": 40.0}}, gains="paper")
    assert cfg.model.m == 40.0 and cfg.gains.k2 == 500.0 and cfg.gains.latency == 0.0
    assert set(AXIS_TABLES) == {"plant", "valve", "model", "disturbance", "trajectory", "sensors",
                                "controller"}


def _run(argv, tmp_path, capsys):
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("toml, words", [
    ("[controller]\nk2 = -5.0\n", ["[controller] k2", "-5", "> 0"]),
    ("[plant]\nm = -40\n", ["[plant] m", "> 0"]),
    ("[controller]\nkk = 1\n", ["unknown key", "kk", "k1"]),
    ("[plant\nm = 40\n", ["not valid TOML", "line 1"]),
    ("[trajectory]\nkind = 'zigzag'\n", ["[trajectory] kind", "case1"]),
    ("[controller]\ndelta11 = 3.0\n", ["delta11", "delta31"]),
    ("[model]\nm = -40\n", ["[model] m", "> 0"]),
    ("[valve]\nnatural_frequency_hz = 0\n", ["[valve] natural_frequency_hz", "> 0", "Hz"]),
    ("[valve]\nnatural_frequency_hz = -150.0\n", ["[valve] natural_frequency_hz", "> 0"]),
    ("[valve]\ndamping = 0.0\n", ["[valve] damping", "> 0"]),
    ("[valve]\ndamping = -0.7\n", ["[valve] damping", "> 0"]),
    ("[valve]\nspool_model = 'linear'\n", ["[valve] spool_model", "'second_order', 'ideal'"]),
    ("[model]\nspool_model = 'linear'\n", ["[model] spool_model", "'second_order', 'ideal'"]),
    ("[model]\ndamping = 0\n", ["[model] damping", "> 0"]),
    ("[valve]\nnatural_frequncy_hz = 100.0\n", ["[valve] unknown key 'natural_frequncy_hz'",
                                                "natural_frequency_hz", "watchdog_s"]),
    ("[model]\nwatchdog_s = 0.02\n", ["[model] unknown key 'watchdog_s'", "damping", "Ct"]),
])
def test_bad_config_exits_2_naming_the_key(tmp_path, capsys, toml, words):
    cfg = tmp_path / "axis.toml"
    cfg.write_text(toml)
    rc, err = _run(["sim", "--config", str(cfg), "--duration", "0.1"], tmp_path, capsys)
    assert rc == 2
    assert err.startswith("ehs-rt sim: error: ") and err.count("\n") == 1
    for w in words:
        assert w in err


@pytest.mark.parametrize("argv, words", [
    (["--rate", "100"], ["w1", "312", "rate > 312.153 Hz"]),
    (["--rate", "-3"], ["--rate", "valid"]),
    (["--duration", "-1"], ["--duration", "valid"]),
    (["--latency-us", "-5"], ["--latency-us", "valid"]),
    (["--white-noise-um", "-0.1"], ["--white-noise-um", "-0.1", "0 to 1000 um"]),
    (["--white-noise-um", "nan"], ["--white-noise-um", "nan", "0 to 1000 um"]),
    (["--config", "/nonexistent/axis.toml"], ["not found"]),
])
def test_bad_options_exit_2(tmp_path, capsys, argv, words):
    rc, err = _run(["sim", *argv], tmp_path, capsys)
    assert rc == 2
    for w in words:
        assert w in err


def test_unknown_controller_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--controller", "lqr"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "lqr" in err and "cfvftc-adc" in err and "Traceback" not in err
    with pytest.raises(ConfigError, match="unknown controller 'lqr'; valid: cfvftc-adc"):
        make_controller("lqr")


def test_observer_rate_check_in_make_controller():
    make_controller("cfvftc-adc", T=1.0 / 400)  # w1 = 312 rad/s: w1 T = 0.78, stable
    with pytest.raises(ConfigError, match="w1\\*T = 2"):
        make_controller("cfvftc-adc", T=1.0 / 150)
    with pytest.raises(ConfigError, match="leso_omega1"):
        make_controller("cfvftc-dc", T=1.0 / 40)
    make_controller("cftc", T=1.0 / 40)  # no observer, nothing to check


def test_bench_step_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "step", "--steps", "300", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for path in ("numba", "numpy"):
        for n in ("1", "8", "64"):
            assert data[path][n]["median_us"] > 0 and data[path][n]["p99_us"] >= data[path][n]["median_us"]


def test_reproduce_tables_only(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--no-latency", "--no-figures"]) == 0
    text = (tmp_path / "results.md").read_text()
    assert "Table 2" in text and "Table 3" in text and "4.315e-06" in text
    out = capsys.readouterr().out
    assert "[6/6]" in out  # progress


@pytest.mark.slow
def test_reproduce_figures_are_numbered_as_the_papers(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--no-latency"]) == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == [
        "fig04_case1_tracking.png", "fig05_case1_x1.png", "fig06_case1_x2.png",
        "fig07_case1_xe1.png", "fig08_case1_x3.png", "fig09_case1_xe2.png",
        "fig10_case1_u.png", "fig11_case1_e1_comparison.png", "fig12_case2_tracking.png",
        "fig13_case2_x2.png", "fig14_case2_xe1.png", "fig15_case2_xe2.png",
        "fig16_case2_u.png", "fig17_case2_e1_comparison.png", "fig18_aeso_gains.png"]
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)  # drawn, not empty


def test_numpy_path_without_numba_says_so_once():
    code = ("import logging; logging.basicConfig(); "
            "from ehs_rt.control import make_controller; from ehs_rt.sim import simulate; "
            "make_controller('cfvftc-adc'); make_controller('cftc'); "
            "r = simulate('cfvftc-adc', case=2, duration=0.3); "
            "print(r.metrics['rms'] > 0, r.metrics['finite'])")
    env = dict(os.environ, EHS_RT_DISABLE_NUMBA="1")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True True"
    assert proc.stderr.count("numba") >= 1
    assert proc.stderr.count("pure-numpy step") == 1


def test_white_noise_is_a_sensors_and_is_reported(tmp_path, capsys):
    """--white-noise-um replaces [sensors] position_noise_m (seeded: the same run twice gives
    the same figures), the JSON says how much and what the sensor is, and the command feels
    it (u_noise_rms: u minus the same run's without the white noise; docs/control.md,
    "Sensor noise")."""
    figures = []
    for sigma in ("0", "0.5", "0.5"):
        out = tmp_path / f"w{len(figures)}.json"
        rc, _ = _run(["sim", "--case", "1", "--duration", "3", "--latency-us", "400",
                      "--white-noise-um", sigma, "--pressure-noise-kpa", "0", "--json",
                      str(out)], tmp_path, capsys)
        assert rc == 0
        figures.append(json.loads(out.read_text()))
    quiet, noisy, again = figures
    assert quiet["white_noise_m"] == 0.0 and noisy["white_noise_m"] == pytest.approx(5e-7)
    assert noisy["sensors"]["position_noise_m"] == pytest.approx(5e-7)
    assert noisy["sensors"]["pressure_noise_pa"] == 0.0
    assert noisy == again
    assert quiet["du_rms_after_1s"] < 0.01 and quiet["u_noise_rms"] == 0.0
    assert noisy["du_rms_after_1s"] > 10 * quiet["du_rms_after_1s"]
    assert 0.005 < noisy["u_noise_rms"] < 0.5  # volts of u that are the sensor's noise
    assert noisy["rms"] < 1.3 * quiet["rms"]  # the tracking barely notices
