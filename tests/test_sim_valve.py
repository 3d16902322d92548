"""The shipped controller on the real valve (a 150 Hz, zeta 0.7 G761-class spool) at 1 kHz
with 0.4 ms of bus latency: accurate, smooth, and robust over the uncertainty set of
docs/control.md ("The valve and the horizon", "Sensor noise"), on the default sensor (0.5 um
+ 10 kPa RMS, the DBC's LSBs: smooth is du_rms_after_1s <= 0.07 V there); the paper's static
valve with the paper's sensor keeps today's design."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.control import ControllerGains, design_gains
from ehs_rt.control.gains import SPOOL_DESIGNS
from ehs_rt.physics.sensor import PAPER_SENSOR
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim import simulate
from ehs_rt.sim.robustness import GRID

LATENCY = 0.4e-3
PAPER_RMS = {1: 4.315e-6, 2: 8.065e-6}  # the paper's Table 2 / 3, ideal valve


def run(case: int, cfg: dict | None = None, latency: float = LATENCY):
    """One 1 kHz sim of the shipped controller on the axis ``cfg`` (TOML tables as dicts)."""
    return simulate("cfvftc-adc", case=case, latency=latency, config=axis_config(cfg or {}))


def late_saturation(res, after: float = 0.5) -> float:
    """Share of samples at the +-u_max limit after ``after`` seconds."""
    u = res.channel("u")[res.t >= after]
    return float(np.mean(np.abs(u) >= res.u_max * (1.0 - 1e-9)))


@pytest.fixture(scope="module")
def nominal():
    return {case: run(case) for case in (1, 2)}


@pytest.mark.parametrize("case, limit", [(1, 4.3e-6), (2, 5.5e-6)])
def test_default_axis_beats_the_paper_on_the_real_valve(nominal, case, limit):
    m = nominal[case].metrics
    assert nominal[case].valve == ValveParams()  # the default is the 150 Hz spool
    assert m["finite"]
    assert m["rms"] <= limit, m["rms"]
    assert m["du_rms_after_1s"] <= 0.06, m["du_rms_after_1s"]
    assert m["saturated_fraction"] == 0.0


#: each alone, then all at once (slow and fast); the nominal model stays the default
CORNERS = GRID


@pytest.mark.parametrize("name", list(CORNERS))
@pytest.mark.parametrize("case", [1, 2])
def test_robust_over_the_uncertainty_set(nominal, name, case):
    """No limit cycle and RMS <= 2.5x nominal in every corner (the true plant changes, the
    controller's [model] stays at the defaults)."""
    spec = dict(CORNERS[name])
    latency = spec.pop("latency", LATENCY)
    cfg = {table: dict(keys) for table, keys in spec.items()}
    cfg["model"] = {"natural_frequency_hz": 150.0, "damping": 0.7, "m": 40.0, "Ct": 7e-12}
    res = run(case, cfg, latency)
    m = res.metrics
    assert m["finite"], name
    assert m["du_rms_after_1s"] <= 0.07, (name, m["du_rms_after_1s"])
    assert late_saturation(res) == 0.0, name
    assert m["rms"] <= 2.5 * nominal[case].metrics["rms"], (name, m["rms"])


@pytest.mark.parametrize("case", [1, 2])
def test_ideal_valve_gets_the_design_that_beats_the_paper(case):
    """With the paper's sensor (its noise alone): the static-valve design."""
    m = run(case, {"valve": {"spool_model": "ideal"}, "sensors": dict(PAPER_SENSOR)}).metrics
    assert m["rms"] <= PAPER_RMS[case], m["rms"]
    assert m["du_rms_after_1s"] <= 0.01


def test_paper_setup_is_one_switch_away():
    cfg = axis_config({}, gains="paper")
    assert cfg.valve.ideal and cfg.model_valve.ideal
    assert cfg.gains.latency == 0.0 and cfg.gains.k2 == 500.0


@pytest.mark.parametrize("hz", [250.0, 1000.0, 5000.0])
def test_faster_valves_get_a_design_that_holds(hz):
    """250 Hz to 5 kHz, the true spool 0.7x and 1.3x the nominal: accurate and smooth."""
    for true_hz in (0.7 * hz, 1.3 * hz):
        cfg = {"valve": {"natural_frequency_hz": true_hz}, "model": {"natural_frequency_hz": hz}}
        for case, limit in ((1, 4.3e-6), (2, 5.5e-6)):
            m = run(case, cfg).metrics
            assert m["rms"] <= limit and m["du_rms_after_1s"] <= 0.07, (hz, true_hz, case, m)


def test_shipped_gains_follow_the_nominal_valve():
    assert design_gains(ValveParams(spool_model="ideal")) == ControllerGains()
    shipped = design_gains(ValveParams())
    scale = SPOOL_DESIGNS[5e-7]["spool_model_scale"]
    assert shipped != ControllerGains() and shipped.spool_model_scale == scale
    # a spool faster than the design's 150 Hz is modelled as that one (gains.SPOOL_MODEL_HZ)
    fast = design_gains(ValveParams(natural_frequency_hz=2000.0))
    assert fast.spool_model_scale * 2000.0 == pytest.approx(scale * 150.0)
    # the predictor's latency and the look-ahead follow the assumed bus latency (the
    # horizon beyond it and the look-ahead's lag are the command filter's)
    slow_bus = design_gains(ValveParams(), latency=0.7e-3)
    assert slow_bus.latency == 0.7e-3 and slow_bus.horizon == shipped.horizon
    assert slow_bus.lookahead - 0.7e-3 == pytest.approx(shipped.lookahead - 0.4e-3)
    assert axis_config({}).gains == shipped
    assert axis_config({"controller": {"latency": 0.7e-3}}).gains == slow_bus
    assert axis_config({"model": {"natural_frequency_hz": 2000.0}}).gains == fast
    # a [controller] key still overrides the derived value
    assert axis_config({"controller": {"k1": 123.0}}).gains.k1 == 123.0


def test_the_controller_models_the_nominal_spool():
    """Step 4's spool model (Tv, exact segments) comes from the nominal valve's wn and
    zeta: a 130 Hz nominal valve packs a longer Tv than the 150 Hz one (one faster than
    the design's 150 Hz is modelled as that one; gains.SPOOL_MODEL_HZ)."""
    from ehs_rt.control import make_controller
    from ehs_rt.control.gains import G_S1A11, G_SPOOL, G_TV
    from ehs_rt.control.state import NS

    def packed(hz):
        return make_controller("cfvftc-adc", valve=ValveParams(natural_frequency_hz=hz)).block[0, NS:]

    a, b = packed(150.0), packed(130.0)
    assert a[G_SPOOL] == b[G_SPOOL] == 1.0
    scale = SPOOL_DESIGNS[5e-7]["spool_model_scale"]
    assert a[G_TV] == pytest.approx(2 * 0.7 / (2 * np.pi * 150.0 * scale))
    assert b[G_TV] == pytest.approx(a[G_TV] * 150.0 / 130.0)
    assert packed(250.0)[G_TV] == pytest.approx(a[G_TV])
    assert a[G_S1A11] != b[G_S1A11]  # (the horizon covers the whole period: S2 is h = 0)
    assert make_controller("cfvftc-adc", valve=ValveParams(spool_model="ideal")).block[0, NS + G_SPOOL] == 0.0


def test_step_4_fades_in_after_every_reset_whatever_the_schedule_time():
    """A return to ACTIVE keeps the gain-schedule time (t0 > 0): the fade-in counts from
    the reset, so the first command after it is alpha3 itself, not step 4's full gain."""
    from ehs_rt.control import make_controller

    ctrl = make_controller("cfvftc-adc")
    for t0 in (0.0, 5.0):
        ctrl.reset(np.array([0.01]), np.array([0.0]), t0=t0)
        ctrl.step(np.array([0.0101]), np.array([0.3]), np.array([0.01]), np.array([0.05]))
        assert ctrl.u[0] == ctrl.alpha3[0] and ctrl.t == pytest.approx(t0 + 1e-3)
        for _ in range(100):  # 0.1 s > spool_ramp: step 4 at full gain
            ctrl.step(np.array([0.0101]), np.array([0.3]), np.array([0.01]), np.array([0.05]))
        assert ctrl.u[0] != ctrl.alpha3[0]
