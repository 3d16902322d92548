"""``[valve]`` and ``[model]``'s valve keys, the same for every program: the true and the
nominal valve reach the sim, the emulator and the controller; the paper's setup is the
ideal valve; bad input exits 2 with one line naming the key and what is valid."""

from __future__ import annotations

import json

import numpy as np
import pytest
from golden import FIGURES, Smooth
from golden import close as golden_close

from ehs_rt.axis.config import axis_config
from ehs_rt.axis.plant import VALVE_NODE_KEYS
from ehs_rt.cli import main
from ehs_rt.config import ConfigError
from ehs_rt.physics import ValveParams
from ehs_rt.physics.valve import V_WN
from ehs_rt.sim import simulate
from firmware_sim import cli as plant_cli
from firmware_sim.config import NODE_KEYS, ValveConfig, load_emulator_config

IDEAL = {"valve": {"spool_model": "ideal"}}


def test_the_default_axis_has_a_g761_class_valve_true_and_nominal():
    cfg = axis_config({})
    assert cfg.valve == cfg.model_valve == ValveParams()
    v = cfg.valve
    assert (v.spool_model, v.natural_frequency_hz, v.damping) == ("second_order", 150.0, 0.7)
    assert ValveConfig().natural_frequency_hz == 150.0  # the emulator's default too


def test_model_takes_the_valve_keys_and_defaults_to_valve_key_by_key():
    cfg = axis_config({"valve": {"natural_frequency_hz": 200.0, "damping": 0.5,
                                 "watchdog_s": 0.02}})
    assert cfg.model_valve == cfg.valve == ValveParams(natural_frequency_hz=200.0, damping=0.5)
    cfg = axis_config({"valve": {"natural_frequency_hz": 200.0, "damping": 0.5},
                       "model": {"natural_frequency_hz": 120.0, "m": 44.0}})
    assert cfg.valve.natural_frequency_hz == 200.0
    assert cfg.model_valve == ValveParams(natural_frequency_hz=120.0, damping=0.5)
    assert cfg.model.m == 44.0 and cfg.plant.m == 40.0
    cfg = axis_config({"model": {"spool_model": "ideal"}})
    assert cfg.model_valve.ideal and not cfg.valve.ideal


def test_the_papers_setup_is_the_ideal_valve_unless_the_file_says_otherwise():
    paper = axis_config({}, gains="paper")
    assert paper.valve.ideal and paper.model_valve.ideal
    chosen = axis_config({"valve": {"spool_model": "second_order"}}, gains="paper")
    assert not chosen.valve.ideal and not chosen.model_valve.ideal


def test_the_node_keys_are_declared_where_the_axis_loader_sees_them():
    """The axis loader accepts the emulator node's [valve] keys without importing
    firmware_sim: its list must be the node's own."""
    assert set(VALVE_NODE_KEYS) == set(NODE_KEYS)
    cfg = load_emulator_config({"valve": {"watchdog_s": 0.02, "natural_frequency_hz": 90.0}})
    assert cfg.valve.watchdog_s == 0.02 and cfg.valve.natural_frequency_hz == 90.0


@pytest.mark.parametrize("case", [1, 2])
def test_ideal_valve_keeps_todays_figures(tmp_path, case):
    """`ehs-rt sim --case C --json` with `[valve] spool_model = "ideal"` and today's gains:
    the golden figure of the shipped design on the static valve (tests/golden.py: the RMS
    before the valve model existed, to the rounding that differs between CPUs)."""
    cfg, out = tmp_path / "ideal.toml", tmp_path / "out.json"
    cfg.write_text('[valve]\nspool_model = "ideal"\n[sensors]\nposition_noise_m = 0.0\n'
                   'pressure_noise_pa = 0.0\nposition_lsb_m = 0.0\npressure_lsb_pa = 0.0\n')
    assert main(["sim", "--case", str(case), "--config", str(cfg), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    pinned = FIGURES[f"ideal case{case} cfvftc-adc shipped"]
    assert isinstance(pinned, Smooth) and golden_close(data["rms"], pinned.rms), data["rms"]
    assert data["valve"] == ValveParams(spool_model="ideal").as_dict()


def test_sim_json_reports_the_true_valve_and_the_late_command_change(tmp_path):
    cfg, out = tmp_path / "v.toml", tmp_path / "out.json"
    cfg.write_text("[valve]\nnatural_frequency_hz = 250.0\ndamping = 0.6\n"
                   "[model]\nnatural_frequency_hz = 220.0\n")
    assert main(["sim", "--case", "1", "--duration", "2", "--config", str(cfg),
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["valve"] == {"spool_model": "second_order", "natural_frequency_hz": 250.0,
                             "damping": 0.6, "stroke_limit_pct": 100.0,
                             "slew_limit_pct_per_ms": 0.0}
    res = simulate("cfvftc-adc", case=1, duration=2.0, config=axis_config(
        {"valve": {"natural_frequency_hz": 250.0, "damping": 0.6},
         "model": {"natural_frequency_hz": 220.0}}))  # the same axis as the file
    u = res.channel("u")
    du = np.diff(u)[res.t[1:] >= 1.0]
    assert data["du_rms_after_1s"] == pytest.approx(float(np.sqrt(np.mean(du * du))), rel=1e-12)
    assert res.metrics["du_rms_after_1s"] != res.metrics["du_rms"]


def test_sim_records_the_spool_and_the_controller_gets_the_nominal_valve(monkeypatch):
    import ehs_rt.sim.run as run

    seen = {}
    real = run.make_controller

    def spy(*args, **kwargs):
        ctrl = real(*args, **kwargs)
        seen["valve"] = ctrl.valve
        return ctrl

    monkeypatch.setattr(run, "make_controller", spy)
    cfg = axis_config({"valve": {"natural_frequency_hz": 250.0}, "model": {"damping": 0.9}})
    res = simulate("cfvftc-adc", case=2, duration=0.5, config=cfg)
    assert seen["valve"] == ValveParams(natural_frequency_hz=250.0, damping=0.9)
    xv, u = res.channel("xv"), res.channel("u")
    assert np.max(np.abs(xv)) > 0.01 and not np.array_equal(xv, u)
    ideal = simulate("cfvftc-adc", case=2, duration=0.5, config=axis_config(IDEAL), latency=0.0)
    # the ideal spool is the command held from the step before (sampled at t_k)
    np.testing.assert_array_equal(ideal.channel("xv")[1:], ideal.channel("u")[:-1])


def test_the_loopback_emulator_runs_the_axis_true_valve():
    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback

    cfg = {"valve": {"natural_frequency_hz": 220.0, "spool_model": "second_order"},
           "model": {"spool_model": "ideal"}}
    res = run_loopback(0.05, LoopbackOptions(mode="lockstep", synchronous=True, config=cfg))
    assert res.emulator.plant.valve[0, V_WN] == pytest.approx(2 * np.pi * 220.0)
    assert res.loop.ctrl.valve.ideal
    paper = run_loopback(0.05, LoopbackOptions(mode="lockstep", synchronous=True, gains="paper"))
    assert paper.emulator.hydraulics.ideal and paper.loop.ctrl.valve.ideal


# ---- every program: the same keys, the same answers ----------------------------------

def _ehs_rt(capsys, *args: str) -> tuple[int, str]:
    try:
        rc = main(list(args))
    except SystemExit as exc:
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


def _ehs_plant(capsys, *args: str) -> tuple[int, str]:
    rc = plant_cli.main(list(args))
    return rc, capsys.readouterr().err


def _programs(cfg: str, channel: str):
    """(name, runner args) of every program given ``--config cfg``; ``ehs-rt run`` on an
    interface that does not exist, so only a configuration checked before the bus is
    opened can be the error."""
    return [
        ("ehs-rt sim", ("sim", "--config", cfg, "--duration", "0.05")),
        ("ehs-rt run", ("run", "-i", "socketcan", "-c", "vcan9", "--config", cfg,
                        "--duration", "0.05")),
        ("ehs-rt demo", ("demo", "--config", cfg, "--duration", "0.05", "--lockstep")),
        ("ehs-plant", ("-i", "virtual", "-c", channel, "--config", cfg, "--duration", "0.05",
                       "--quiet")),
    ]


def _run(capsys, name, args):
    return _ehs_plant(capsys, *args) if name == "ehs-plant" else _ehs_rt(capsys, *args)


@pytest.mark.parametrize("toml, words", [
    ("[valve]\nnatural_frequency_hz = 0.0\n", ["[valve] natural_frequency_hz = 0.0", "> 0"]),
    ("[valve]\nnatural_frequency_hz = -150.0\n", ["[valve] natural_frequency_hz", "> 0"]),
    ("[valve]\ndamping = 0.0\n", ["[valve] damping = 0.0", "> 0 and <= 2"]),
    ("[valve]\nspool_model = 'cubic'\n", ["[valve] spool_model = 'cubic'",
                                          "one of 'second_order', 'ideal'"]),
    ("[model]\nspool_model = 'cubic'\n", ["[model] spool_model = 'cubic'",
                                          "one of 'second_order', 'ideal'"]),
    ("[model]\nnatural_frequency_hz = 0\n", ["[model] natural_frequency_hz", "> 0"]),
    ("[valve]\nwatchdog_sec = 0.02\n", ["[valve] unknown key 'watchdog_sec'", "watchdog_reaction, watchdog_s",
                                        "natural_frequency_hz"]),
])
def test_bad_valve_input_exits_2_with_one_line_in_every_program(toml, words, tmp_path, capsys,
                                                                  virtual_channel):
    cfg = tmp_path / "axis.toml"
    cfg.write_text(toml)
    for name, args in _programs(str(cfg), virtual_channel):
        rc, err = _run(capsys, name, args)
        assert rc == 2, (name, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"{name}: error: "), (name, err)
        for w in words:
            assert w in lines[0], (name, w, err)


def test_a_valid_node_key_in_valve_is_accepted_by_every_program(tmp_path, capsys,
                                                                virtual_channel):
    cfg = tmp_path / "axis.toml"
    cfg.write_text("[valve]\nwatchdog_s = 0.02\nstatus_period_s = 0.02\nspool_model = 'ideal'\n")
    for name, args in _programs(str(cfg), virtual_channel):
        if name == "ehs-rt run":  # a bus that exists (nothing answers: a fault is fine)
            args = ("run", "-i", "virtual", "-c", virtual_channel, "--config", str(cfg),
                    "--duration", "0.05")
        rc, err = _run(capsys, name, args)
        assert rc in (0, 1) and "error" not in err, (name, rc, err)


def test_valve_params_refuse_what_the_kernels_cannot_run():
    with pytest.raises(ConfigError, match=r"\[valve\] natural_frequency_hz = 0.0 is out of range"):
        ValveParams(natural_frequency_hz=0.0)
