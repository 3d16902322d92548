"""Bus latency: the shipped gains stay stable and smooth for 0-0.6 ms at 1 kHz; the
paper's gains fall into a +-10 V limit cycle from 0.2-0.3 ms (docs/control.md, "Latency
robustness"), on the paper's static valve; the valve-aware design on the default 150 Hz
spool from 0 to 0.8 ms; the delayed command acts on the plant exactly when the delay
model says."""

from __future__ import annotations

import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.control import paper_gains
from ehs_rt.physics.sensor import PAPER_SENSOR
from ehs_rt.sim import simulate
from ehs_rt.sim.reproduce import paper_axis

LATENCIES_MS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)


@pytest.mark.parametrize("case", [1, 2])
def test_shipped_gains_survive_0_to_0_6_ms(case):
    """The static-valve design (predictor D = 0.6 ms) on the paper's static valve and sensor."""
    cfg = axis_config({"valve": {"spool_model": "ideal"}, "sensors": dict(PAPER_SENSOR)})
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
    """The valve-aware design (for 0.4 ms) on the default 150 Hz spool and sensor: smooth
    (du_rms_after_1s <= 0.07 V) from 0 to 0.8 ms of true latency, within 1.3x of its 0.4 ms
    figure to 0.6 ms and 1.6x at 0.7-0.8 ms (its horizon takes up the command filter's lag
    for 0.4 ms: a longer true delay costs; docs/control.md, "Sensor noise")."""
    base = simulate("cfvftc-adc", case=case, latency=0.4e-3).metrics["rms"]
    for d in LATENCIES_MS + (0.7, 0.8):
        m = simulate("cfvftc-adc", case=case, latency=d * 1e-3).metrics
        assert m["finite"] and m["saturated_fraction"] == 0.0, d
        assert m["du_rms_after_1s"] <= 0.07, d
        assert m["rms"] < (1.3 if d <= 0.6 else 1.6) * base, (d, m["rms"], base)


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


@pytest.mark.parametrize("latency", [0.25e-3, 1.25e-3])
def test_the_command_of_t_k_acts_from_t_k_plus_d(latency):
    """D = n T + r: the plant runs [t_k, t_k + r) on u_{k-n-1} and [t_k + r, t_{k+1}) on
    u_{k-n}. Replaying the recorded commands that way on a fresh plant from each recorded
    state reproduces the next recorded state; the command of t_k applied at once does not."""
    import numpy as np

    from ehs_rt.physics import Plant
    from ehs_rt.sim.loop import R_U, R_X1, R_X3

    T = 1e-3
    res = simulate("cfvftc-adc", case=1, duration=0.5, latency=latency, gains=paper_gains(),
                   config=paper_axis())  # the static valve: the plant state is x alone
    x, u = res.rec[:, 0, R_X1:R_X3 + 1], res.rec[:, 0, R_U]
    n = int(latency // T + 1e-9)
    r = latency - n * T
    plant = Plant(valve=paper_axis().valve)
    worst = wrong = 0.0
    for k in range(n + 1, len(u) - 1, 7):
        plant.reset(x[k][None, :].copy(), t0=k * T)
        plant.advance(r, u[k - n - 1:k - n])
        plant.advance(T - r, u[k - n:k - n + 1])
        scale = np.abs(x[k + 1] - x[k]) + 1e-12
        worst = max(worst, float(np.max(np.abs(plant.x[0] - x[k + 1]) / scale)))
        plant.reset(x[k][None, :].copy(), t0=k * T)
        plant.advance(T, u[k:k + 1])  # no latency
        wrong = max(wrong, float(np.max(np.abs(plant.x[0] - x[k + 1]) / scale)))
    assert worst < 1e-6, worst
    assert wrong > 1e-2, wrong
