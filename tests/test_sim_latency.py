"""Bus latency: the shipped gains stay stable and smooth for 0-0.6 ms at 1 kHz; the
paper's gains fall into a +-10 V limit cycle from 0.2-0.3 ms. On the paper's static valve
(the README's latency table); the valve-aware design on the default 150 Hz spool from 0 to
0.8 ms."""

from __future__ import annotations

import pytest

from ehs_rt.control import paper_gains
from ehs_rt.sim import axis_config, simulate
from ehs_rt.sim.reproduce import paper_axis

LATENCIES_MS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)


@pytest.mark.parametrize("case", [1, 2])
def test_shipped_gains_survive_0_to_0_6_ms(case):
    """The static-valve design (predictor D = 0.6 ms) on the paper's static valve."""
    cfg = axis_config({"valve": {"spool_model": "ideal"}})
    base = simulate("cfvftc-adc", case=case, config=cfg).metrics["rms"]
    for d in LATENCIES_MS:
        m = simulate("cfvftc-adc", case=case, latency=d * 1e-3, config=cfg).metrics
        assert m["finite"]
        assert m["saturated_fraction"] == 0.0, d  # u never rides the limit
        assert m["du_rms"] < 0.1, d  # no limit cycle in u (one is several volts)
        assert m["rms"] < 1.05 * base, d
        assert m["rms"] < (4.315e-6 if case == 1 else 8.065e-6), d  # the paper's Table 2/3


@pytest.mark.parametrize("case", [1, 2])
def test_valve_design_survives_0_to_0_8_ms(case):
    """The valve-aware design (predictor and look-ahead at 0.4 ms) on the default 150 Hz
    spool: smooth and within 5 % of its 0.4 ms figure from 0 to 0.8 ms."""
    base = simulate("cfvftc-adc", case=case, latency=0.4e-3).metrics["rms"]
    for d in LATENCIES_MS + (0.7, 0.8):
        m = simulate("cfvftc-adc", case=case, latency=d * 1e-3).metrics
        assert m["finite"] and m["saturated_fraction"] == 0.0, d
        assert m["du_rms"] < 0.1, d
        assert m["du_rms_after_1s"] < 0.01, d
        assert m["rms"] < 1.05 * base, d


def test_shipped_gains_beat_the_paper_gains_without_latency_too():
    for case in (1, 2):
        ours = simulate("cfvftc-adc", case=case, config=paper_axis()).metrics["rms"]
        paper = simulate("cfvftc-adc", case=case, gains=paper_gains(),
                         config=paper_axis()).metrics["rms"]
        assert ours < 0.5 * paper


def test_paper_gains_limit_cycle_at_0_4_ms():
    m = simulate("cfvftc-adc", case=1, latency=0.4e-3, gains=paper_gains(),
                 config=paper_axis()).metrics
    assert m["du_rms"] > 1.0  # bang-bang between the limits
    assert m["rms"] > 1e-4


def test_latency_changes_the_plant_input_timing():
    a = simulate("cfvftc-adc", case=1, duration=2.0, latency=0.0, gains=paper_gains(),
                 config=paper_axis())
    b = simulate("cfvftc-adc", case=1, duration=2.0, latency=0.25e-3, gains=paper_gains(),
                 config=paper_axis())
    assert a.metrics["rms"] != b.metrics["rms"]
