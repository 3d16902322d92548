"""Accuracy over the bus: the daemon's loop against the emulator in lockstep on the virtual
bus tracks within 1.2x of the offline simulation with the same rate and latency (so the
DBC's quantisation, the spool lag and the start-up are the only differences), and 10 %
random loss of LVDT frames is bridged by the observer's prediction: no fault, RMS within
2x of the lossless run.

The emulator is driven in the loop's thread (``synchronous``): every SYNC is answered
before the loop receives, so the machine's load cannot turn into missing samples; the
reference time counts cycles run (one period of plant time per SYNC)."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.runtime.loopback import run_loopback
from ehs_rt.sim.run import simulate

D = 4.0            # s of control time
LATENCY = 0.4e-3   # the emulator's lockstep default, and the sim's --latency-us 400
# timing budgets out of the way: these tests are about the control over the bus
CFG = {"safety": {"overrun_budget": 100000, "valve_status_timeout_s": 100.0}}


@pytest.fixture(scope="module")
def lossless():
    return run_loopback(D, mode="lockstep", latency_s=LATENCY, synchronous=True, config=CFG)


@pytest.fixture(scope="module")
def offline():
    return simulate("cfvftc-adc", case=1, rate=1000.0, duration=D, latency=LATENCY)


def test_lockstep_tracks_like_the_offline_sim(lossless, offline):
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


def test_ten_percent_lvdt_loss_is_bridged(lossless):
    lossy = run_loopback(D, mode="lockstep", latency_s=LATENCY, synchronous=True, config=CFG,
                         faults=["lvdt:drop=0.1"], seed=7)
    s = lossy.summary
    assert s["faults"] == 0, s["last_fault"]
    lost = 1.0 - lossy.data["have_y"][lossy.data["state"] == 2].mean()
    assert 0.07 < lost < 0.13                      # the injection worked
    assert s["predicted_cycles"] >= 0.07 * s["active_cycles"]
    assert s["rms"] <= 2.0 * lossless.summary["rms"]
