"""The paper's section 4 at 1 kHz (the paper's static valve): ranking, RMS against the
independent check, rate."""

from __future__ import annotations

import pytest

from ehs_rt.control import paper_gains
from ehs_rt.physics.sensor import PAPER_SENSOR
from ehs_rt.sim import SensorParams, simulate
from ehs_rt.sim.reproduce import paper_axis

NAMES = ("cfvftc-adc", "cfvftc-dc", "cftc")


@pytest.fixture(scope="module")
def runs():
    out = {}
    for gains in ("default", "paper"):
        g = paper_gains() if gains == "paper" else None
        for case in (1, 2):
            for name in NAMES:
                out[gains, case, name] = simulate(name, case=case, gains=g,
                                                  config=paper_axis()).metrics
    return out


@pytest.mark.parametrize("gains", ["default", "paper"])
@pytest.mark.parametrize("case", [1, 2])
def test_ranking_adc_dc_cftc(runs, gains, case):
    rms = [runs[gains, case, n]["rms"] for n in NAMES]
    assert rms[0] < rms[1] < rms[2], rms


def test_paper_gains_match_the_independent_check(runs):
    # independent implementation of the same setup: ~1.0e-5 (case 1), ~1.5e-5 m (case 2)
    assert 0.85e-5 < runs["paper", 1, "cfvftc-adc"]["rms"] < 1.15e-5
    assert 1.3e-5 < runs["paper", 2, "cfvftc-adc"]["rms"] < 1.9e-5
    # CFTC: e1 ~ d1 / (k1 k2) and the paper's 3.6e-5
    assert 3.0e-5 < runs["paper", 1, "cftc"]["rms"] < 4.2e-5


def test_runs_are_smooth_and_unsaturated(runs):
    for key, m in runs.items():
        assert m["finite"] and m["saturated_fraction"] == 0.0, key
        assert m["du_rms"] < 0.1, key  # volts per sample: no chattering


@pytest.mark.parametrize("case", [1, 2])
def test_1khz_tracks_within_10_percent_of_20khz(case):
    quiet = SensorParams(**{**PAPER_SENSOR, "paper_noise": False})
    slow = simulate("cfvftc-adc", case=case, rate=1000.0, gains=paper_gains(), sensors=quiet,
                    config=paper_axis())
    fast = simulate("cfvftc-adc", case=case, rate=20000.0, gains=paper_gains(), sensors=quiet,
                    config=paper_axis())
    assert slow.metrics["rms"] == pytest.approx(fast.metrics["rms"], rel=0.10)
    assert fast.metrics["rms"] < 2e-5
