"""Accuracy over the bus: the daemon's loop against the emulator in lockstep on the virtual
bus tracks within 1.2x of the offline simulation with the same rate and latency (so the
DBC's quantisation and the start-up are the only differences: both run the same valve
model and the same sensor model with the same seed), and 10 % random loss of LVDT frames is
bridged by the observer's prediction: no fault, RMS within 2x of the lossless run. On the
paper's static valve and on the default 150 Hz spool and sensor (0.5 um + 10 kPa) with the
shipped, valve-aware controller.

The emulator is driven in the loop's thread (``synchronous``): every SYNC is answered
before the loop receives, so the machine's load cannot turn into missing samples; the
reference time counts cycles run (one period of plant time per SYNC)."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.sim.run import simulate

#: end to end (subprocesses, whole runs, the commissioning acceptance): the e2e suite
pytestmark = pytest.mark.slow

D = 4.0            # s of control time
LATENCY = 0.4e-3   # the emulator's lockstep default, and the sim's --latency-us 400
# timing budgets out of the way: these tests are about the control over the bus
SAFETY = {"overrun_budget": 100000, "valve_status_timeout_s": 100.0}
#: the paper's static valve with the paper's sensor (its noise signal alone: the static-valve
#: design is not made for white noise); the default valve with the default sensor
CFG = {"safety": SAFETY, "valve": {"spool_model": "ideal"},
       "sensors": {"position_noise_m": 0.0, "pressure_noise_pa": 0.0}}
DEFAULT_VALVE = {"safety": SAFETY}


def _runs(cfg):
    """(lockstep run over the bus, offline sim) with the same axis tables."""
    return (run_loopback(D, LoopbackOptions(mode="lockstep", latency_s=LATENCY,
                                            synchronous=True, config=cfg)),
            simulate("cfvftc-adc", case=1, rate=1000.0, duration=D, latency=LATENCY,
                     config=axis_config(cfg)))


@pytest.fixture(scope="module")
def ideal_runs():
    return _runs(CFG)


@pytest.fixture(scope="module")
def lossless(ideal_runs):
    return ideal_runs[0]


def test_lockstep_tracks_like_the_offline_sim(ideal_runs):
    _tracks_like_the_offline_sim(*ideal_runs)


def test_lockstep_tracks_like_the_offline_sim_on_the_default_valve():
    _tracks_like_the_offline_sim(*_runs(DEFAULT_VALVE))


def _tracks_like_the_offline_sim(lossless, offline):
    s = lossless.summary
    assert s["faults"] == 0 and s["state"] == "ACTIVE"
    assert s["emulator_latency_us"] == pytest.approx(LATENCY * 1e6)
    assert s["cycles"] == D * 1000  # lockstep: the duration is in cycles run (plant time)
    assert s["active_cycles"] >= D * 1000 - 50
    ratio = s["rms"] / offline.metrics["rms"]
    assert ratio <= 1.2, (s["rms"], offline.metrics["rms"])
    # and not suspiciously better (the same loop, not a different problem)
    assert ratio >= 0.8
    # the command is smooth: no +-10 V limit cycle
    u = lossless.data["u"][lossless.data["state"] == 2]
    assert np.max(np.abs(u)) < 9.9
    assert np.mean(np.abs(np.diff(u))) < 0.05


def test_the_recording_has_the_spool_position_the_valve_reports(lossless):
    """``spool_pct``: Valve_Status's SpoolActual (every 10th SYNC); the ideal valve's spool
    is the command the valve applied, 100 % = 10 V, a cycle or two before the report
    reaches the loop."""
    d = lossless.data
    spool, u = d["spool_pct"], d["u"]
    new = np.flatnonzero(np.diff(spool) != 0) + 1  # rows with a fresh report
    new = new[new > 5]
    assert len(new) >= 0.09 * D * 1000  # 100 Hz
    for i in new:
        lag = np.min(np.abs(spool[i] - 10.0 * u[i - 3:i + 1]))
        assert lag < 0.01, (i, spool[i], u[i - 3:i + 1])


def test_ten_percent_lvdt_loss_is_bridged(lossless):
    lossy = run_loopback(D, LoopbackOptions(mode="lockstep", latency_s=LATENCY, synchronous=True,
                                            config=CFG, faults=["lvdt:drop=0.1"], seed=7))
    s = lossy.summary
    assert s["faults"] == 0, s["last_fault"]
    lost = 1.0 - lossy.data["have_y"][lossy.data["state"] == 2].mean()
    assert 0.07 < lost < 0.13                      # the injection worked
    assert s["predicted_cycles"] >= 0.07 * s["active_cycles"]
    assert s["rms"] <= 2.0 * lossless.summary["rms"]
