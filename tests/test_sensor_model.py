"""The sensor model (ehs_rt.physics.sensor): one model for the offline loop and the
emulator's nodes. For the same seed the emulator's LVDT and Pressure frames decode to
exactly the samples the offline loop computes of the same true state; noise, ranges and
quantisation do what ``[sensors]`` says; bad values are refused naming the key."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.can import load_codecs
from ehs_rt.cli import main
from ehs_rt.config import ConfigError
from ehs_rt.physics import PlantParams, pack_params
from ehs_rt.physics.sensor import (DBC_POSITION_LSB_M, DBC_PRESSURE_LSB_PA, N_PA, N_Y,
                                   SensorParams, WhiteNoise, measure, measure_position,
                                   measure_pressures, pack_sensor, quantise, x3_per_pa)
from firmware_sim import Emulator, EmulatorConfig, SensorConfig
from firmware_sim.scripted import ScriptedController

T = 1e-3
#: the sensor of issue 19: 0.5 um, 10 kPa, the DBC's LSBs, the paper's signal on
REAL = dict(paper_noise=True, position_noise_m=5e-7, pressure_noise_pa=1e4,
            position_lsb_m=DBC_POSITION_LSB_M, pressure_lsb_pa=DBC_PRESSURE_LSB_PA, seed=7)


def _emulated_samples(sensors: SensorConfig, n: int, plant: PlantParams):
    """(decoded y, P_A, P_B per SYNC, the emulator's trace) over ``n`` lockstep SYNCs with
    a moving spool, decoded by the codecs the daemon's loop decodes with."""
    buses = [can.Bus(interface="virtual", channel="sensor-model") for _ in range(2)]
    try:
        emu = Emulator(buses[0], config=EmulatorConfig(mode="lockstep", sensors=sensors),
                       plant_params=plant)
        ctl = ScriptedController(buses[1], load_codecs())
        for k in range(n):
            emu.handle(ctl.sync_message(k), k * T)
            emu.handle(ctl.command_message(7, 20.0 * math.sin(7.0 * k * T), counter=k), k * T)
        ctl.drain()
        y = np.array([f["Position"] for f in ctl.received["LVDT_Position"]])
        p = np.array([(f["P_A"], f["P_B"]) for f in ctl.received["Pressure"]])
        return y, p, emu.trace_array()
    finally:
        for b in buses:
            b.shutdown()


@pytest.mark.parametrize("spec", [REAL, dict(REAL, paper_noise=False, seed=3),
                                  dict(REAL, position_noise_m=2e-6, pressure_noise_pa=5e4)],
                         ids=["default sensor", "white only", "noisier"])
def test_emulator_and_offline_loop_give_the_controller_bit_identical_samples(spec):
    """The same seed, the same true state: the LVDT and pressure nodes' frames decode to
    exactly the offline loop's y and x3 (:func:`measure`, what the sim's loop gives the
    controller), sample for sample."""
    plant = PlantParams(m=45.0)
    model = PlantParams()  # the controller's nominal A / m
    n = 800
    y_bus, p_bus, trace = _emulated_samples(SensorConfig(**spec), n, plant)
    assert y_bus.shape == (n,) and p_bus.shape == (n, 2)
    sensors = SensorParams(**spec)
    noise = sensors.noise(np.arange(n) * T, case=1)
    packed, sensor, per_pa = pack_params(plant)[0], pack_sensor(sensors), x3_per_pa(model)
    x3_bus = (p_bus[:, 0] - p_bus[:, 1]) * (model.A / model.m)  # the daemon's loop (5)
    y_sim = np.empty(n)
    x3_sim = np.empty(n)
    for k in range(n):
        x = np.array([trace[k, 1], trace[k, 2], trace[k, 3]])
        y_sim[k], x3_sim[k] = measure(x, noise[k], packed, sensor, per_pa)
    assert np.max(np.abs(trace[:, 3])) > 1.0  # the load pressure moved
    np.testing.assert_array_equal(y_bus, y_sim)
    np.testing.assert_array_equal(x3_bus, x3_sim)
    # and the white noise is there, of the size asked for
    paper = sensors.replace(position_noise_m=0.0).noise(np.arange(n) * T, case=1)[:, N_Y]
    assert np.std(y_bus - trace[:n, 1] - paper) == pytest.approx(sensors.position_noise_m,
                                                                  rel=0.1)


def test_the_noise_is_seeded_and_has_its_rms():
    s = SensorParams(**REAL)
    t = np.arange(20000) * T
    a, b = s.noise(t, 1), s.noise(t, 1)
    np.testing.assert_array_equal(a, b)
    other = s.replace(seed=8).noise(t, 1)
    assert not np.array_equal(a, other)
    white = a[:, N_Y] - s.replace(position_noise_m=0.0).noise(t, 1)[:, N_Y]
    assert np.std(white) == pytest.approx(5e-7, rel=0.03)
    assert np.std(a[:, N_PA:], axis=0) == pytest.approx([1e4] * 3, rel=0.03)
    # position and pressure streams are independent of each other's setting
    np.testing.assert_array_equal(s.replace(pressure_noise_pa=0.0).noise(t, 1)[:, N_Y],
                                  a[:, N_Y])


def test_white_noise_drawn_one_by_one_is_the_block_draw():
    s = SensorParams(seed=5)
    w = WhiteNoise(s.pressure_rng(), 1000)
    one_by_one = np.array([w.next() for _ in range(3 * 2500)])
    np.testing.assert_array_equal(one_by_one, s.pressure_rng().standard_normal((2500, 3)).ravel())


def test_quantisation_rounds_half_to_even_to_the_lsb_and_clamps_the_range():
    assert quantise(1.234567891e-3, 1e-8) == 123457 * 1e-8
    assert quantise(2.5e-8, 1e-8) == 2e-8 and quantise(3.5e-8, 1e-8) == 4e-8
    assert quantise(1.23456789e-3, 0.0) == 1.23456789e-3
    sensor = pack_sensor(SensorParams(lvdt_range_m=0.01, position_lsb_m=1e-6))
    assert measure_position(0.02, 0.0, sensor) == (0.01, True)
    assert measure_position(-0.02, 0.0, sensor) == (-0.01, True)
    assert measure_position(math.nan, 0.0, sensor) == (0.01, True)
    assert measure_position(1.2341e-3, 5e-7, sensor) == (1235 * 1e-6, False)
    p = pack_params(PlantParams())[0]
    sensor = pack_sensor(SensorParams(pressure_lsb_pa=1e5, pressure_range_pa=6e6))
    pa, pb, ps = measure_pressures(0.0, 1e4, -2e6, 3e6, p, sensor)
    assert (pa, pb, ps) == (3.5e6, 1.5e6, 6e6)  # quantised to 100 kPa; supply clamped
    assert measure_pressures(0.0, -5e6, 0.0, 0.0, p, sensor)[0] == 0.0  # never below 0


def test_the_controller_computes_x3_from_the_measured_pressures_with_its_nominal_model():
    """+20 % of true mass reads as +20 % of x3 to a controller whose model has the default
    mass (the bus's view: x3 = A (P_A - P_B) / m_nominal)."""
    true = pack_params(PlantParams(m=48.0))[0]
    sensor = pack_sensor(SensorParams(paper_noise=False, position_noise_m=0.0,
                                      pressure_noise_pa=0.0, position_lsb_m=0.0,
                                      pressure_lsb_pa=0.0))
    _, x3 = measure(np.array([0.0, 0.0, 10.0]), np.zeros(4), true, sensor,
                    x3_per_pa(PlantParams()))
    assert x3 == pytest.approx(12.0, rel=1e-9)


@pytest.mark.parametrize("table, message", [
    ({"position_noise_m": -1e-7}, "[sensors] position_noise_m = -1e-07 is out of range"),
    ({"pressure_noise_pa": -1.0}, "[sensors] pressure_noise_pa = -1.0 is out of range"),
    ({"position_lsb_m": -1e-8}, "[sensors] position_lsb_m = -1e-08 is out of range"),
    ({"pressure_lsb_pa": -500.0}, "[sensors] pressure_lsb_pa = -500.0 is out of range"),
    ({"position_lsb_m": 0.01, "lvdt_range_m": 0.005},
     "[sensors] position_lsb_m = 0.01 is larger than the range lvdt_range_m = 0.005"),
    ({"pressure_lsb_pa": 4e7}, "[sensors] pressure_lsb_pa = 40000000.0 is larger than the range"),
    ({"paper_noise": "yes"}, "[sensors] paper_noise = 'yes' must be true or false"),
    ({"pressure_sigma_pa": 1e4}, "[sensors] 'pressure_sigma_pa' is no longer a key; write "
                                 "pressure_noise_pa"),
    ({"colour": "pink"}, "[sensors] unknown key 'colour'"),
])
def test_bad_sensor_values_are_refused_naming_the_key(table, message):
    with pytest.raises(ConfigError) as exc:
        axis_config({"sensors": table})
    assert message in str(exc.value)


@pytest.mark.parametrize("table", ['position_noise_m = -1e-6', 'pressure_lsb_pa = -1.0',
                                   'position_lsb_m = 3.0'])
def test_ehs_rt_sim_exits_2_on_a_bad_sensor_naming_the_key(tmp_path, capsys, table):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[sensors]\n{table}\n")
    assert main(["sim", "--duration", "0.1", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and table.split(" =")[0] in err[0], err


@pytest.mark.parametrize("argv, words", [
    (["--white-noise-um", "-1"], "--white-noise-um -1 is invalid; valid: 0 to 1000 um"),
    (["--pressure-noise-kpa", "-5"], "--pressure-noise-kpa -5 is invalid; valid: 0 to 10000 kpa"),
    (["--pressure-noise-kpa", "nan"], "--pressure-noise-kpa nan is invalid"),
])
def test_ehs_rt_sim_exits_2_on_a_bad_noise_option(capsys, argv, words):
    assert main(["sim", "--duration", "0.1", *argv]) == 2
    assert words in capsys.readouterr().err


def test_paper_setup_keeps_the_papers_noise_alone():
    """--gains paper (and examples/paper.toml, reproduce) use the paper's sensor: its noise
    signal, no white noise, no quantisation; a key the file sets still counts."""
    s = axis_config({}, gains="paper").sensors
    assert (s.paper_noise, s.position_noise_m, s.pressure_noise_pa, s.position_lsb_m,
            s.pressure_lsb_pa) == (True, 0.0, 0.0, 0.0, 0.0)
    assert axis_config({"sensors": {"position_noise_m": 1e-7}},
                       gains="paper").sensors.position_noise_m == 1e-7
