"""The batched simulation: each (gain set, plant) axis is exactly ``simulate()``'s run, in
any batch shape and thread split; early stops; the benchmark's figures."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.cli import main
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.valve import ValveParams
from ehs_rt.physics.sensor import PAPER_SENSOR
from ehs_rt.sim import SensorParams, Tracking, simulate
from ehs_rt.sim.batch import BatchSim, Corner

# a 170 Hz valve and gains that are smooth on it (0.5 ms latency)
AXIS = axis_config({"valve": {"natural_frequency_hz": 170.0, "damping": 0.65}})
SMOOTH = ControllerGains(k1=100.0, k2=200.0, k3=200.0, latency=0.5e-3)


def _corner(name, latency, m=40.0, hz=170.0):
    return Corner(name, dataclasses.replace(AXIS.plant, m=m),
                  ValveParams(natural_frequency_hz=hz, damping=0.65), latency, AXIS.disturbance)


def _simulate(corner, gains, case, duration):
    cfg = dataclasses.replace(AXIS, plant=corner.plant, valve=corner.valve)
    return simulate("cfvftc-adc", case=case, duration=duration, latency=corner.latency,
                    config=cfg, gains=gains)


@pytest.mark.parametrize("latency", [0.0, 0.5e-3, 1.3e-3])
def test_a_batch_of_one_is_simulate(latency):
    corner = _corner("c", latency)
    res = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, [corner]).run([SMOOTH])
    ref = _simulate(corner, SMOOTH, 1, 20.0)
    assert res.rms[0, 0] == pytest.approx(ref.metrics["rms"], rel=1e-12)
    assert res.du_rms_after_1s[0, 0] == pytest.approx(ref.metrics["du_rms_after_1s"], rel=1e-12)
    assert res.max_abs[0, 0] == pytest.approx(ref.metrics["max_abs"], rel=1e-12)
    assert res.completed[0, 0] and res.finite[0, 0]


def test_every_axis_of_a_mixed_batch_is_its_own_run_in_any_thread_split():
    """Two gain sets x three plants with two latencies (two latency groups, interleaved in
    the corner order): each figure lands in its (gain set, corner) cell."""
    corners = [_corner("a", 0.5e-3), _corner("b", 1.0e-3, m=48.0), _corner("c", 0.5e-3, hz=120.0)]
    gains = [SMOOTH, dataclasses.replace(SMOOTH, k1=150.0)]
    batch = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, corners,
                     Tracking(case=2, duration=3.0))
    one = batch.run(gains, threads=1)
    two = batch.run(gains, threads=2)
    np.testing.assert_array_equal(one.rms, two.rms)
    np.testing.assert_array_equal(one.du_rms_after_1s, two.du_rms_after_1s)
    for b, g in enumerate(gains):
        for c, corner in enumerate(corners):
            ref = _simulate(corner, g, 2, 3.0)
            assert one.rms[b, c] == pytest.approx(ref.metrics["rms"], rel=1e-12), (b, c)
    assert one.sims == 6 and len({float(v) for v in one.rms.ravel()}) == 6


def test_stop_dead_ends_a_limit_cycle_early_and_keeps_a_smooth_run_whole():
    corner = _corner("c", 0.5e-3)
    # the paper's sensor: SMOOTH is smooth on it (not on the default sensor's white noise)
    batch = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, [corner],
                     Tracking(sensors=SensorParams(**PAPER_SENSOR)))
    shipped = ControllerGains()  # limit-cycles on a 170 Hz valve
    res = batch.run([shipped, SMOOTH], stop_dead=True, du_max=0.02)
    assert not res.completed[0, 0] and res.progress[0, 0] < 0.2
    assert res.completed[1, 0] and res.smooth(0.02)[1, 0]
    full = batch.run([shipped])
    assert full.completed[0, 0] and not full.smooth(0.02)[0, 0]
    assert full.saturated_after[0, 0] > 0.0 or full.du_rms_after_1s[0, 0] > 1.0


def test_du_limit_alone_stops_a_candidate_once_its_rms_must_end_above_it():
    corner = _corner("c", 0.5e-3)
    batch = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, [corner],
                     Tracking(duration=4.0))
    full = batch.run([SMOOTH])
    du = float(full.du_rms_after_1s[0, 0])
    above = batch.run([SMOOTH], stop_dead=True, du_max=0.5 * du)
    below = batch.run([SMOOTH], stop_dead=True, du_max=2.0 * du)
    assert not above.completed[0, 0] and below.completed[0, 0]


def test_gains_the_controller_refuses_are_infeasible_with_the_reason():
    corner = _corner("c", 0.5e-3)
    batch = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, [corner],
                     Tracking(case=2, duration=1.0))
    bad = dataclasses.replace(SMOOTH, omega01=5000.0)  # w1 T > 1 at 1 kHz
    res = batch.run([bad, SMOOTH])
    assert list(res.feasible) == [False, True]
    assert "observer" in res.errors[0] and np.isnan(res.rms[0, 0]) and res.rms[1, 0] > 0
    assert res.sims == 1


def test_bench_sim_prints_and_writes_sims_per_second(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["bench", "sim", "--candidates", "2", "--corners", "1", "--threads", "2",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["sims"] == 2 and data["sims_per_s"] > 0 and data["single_sims_per_s"] > 0
    assert "sims/s" in capsys.readouterr().out


def test_bench_sim_refuses_a_bad_count(capsys):
    assert main(["bench", "sim", "--candidates", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--candidates 0" in err[0] and "1 to 4096" in err[0]


def test_a_batch_with_white_noise_is_simulate_with_it():
    """The sensor noise of the search ([tune] white_noise_m) is the same seeded noise as
    ehs-rt sim --white-noise-um, so their figures agree run for run."""
    corner = _corner("c", 0.5e-3)
    noise = SensorParams(position_noise_m=5e-8)
    res = BatchSim("cfvftc-adc", AXIS.model, AXIS.model_valve, [corner],
                   Tracking(duration=3.0, sensors=noise)).run([SMOOTH])
    cfg = dataclasses.replace(AXIS, plant=corner.plant, valve=corner.valve)
    ref = simulate("cfvftc-adc", case=1, duration=3.0, latency=corner.latency, config=cfg,
                   gains=SMOOTH, sensors=noise)
    assert res.du_rms_after_1s[0, 0] == pytest.approx(ref.metrics["du_rms_after_1s"], rel=1e-12)
    assert res.du_rms_after_1s[0, 0] > 0.02  # the noise reached the command (quiet: 3e-4 V)
