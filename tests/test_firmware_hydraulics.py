"""The valve node's axis: setpoint in %, spool reported in %, stuck spool, over the
physics valve (tests/test_physics_valve.py tests the model itself)."""

import math

import numpy as np
import pytest

from ehs_rt.physics import Plant, PlantParams, ValveParams
from firmware_sim.hydraulics import Hydraulics

IDEAL = ValveParams(spool_model="ideal")


def test_spool_step_response_reaches_setpoint_with_second_order_overshoot():
    plant = Plant(valve=ValveParams(natural_frequency_hz=200.0, damping=0.5))
    hyd = Hydraulics(plant)
    hyd.set_setpoint(50.0)
    peak = 0.0
    for _ in range(200):
        hyd.advance(1e-4)
        peak = max(peak, hyd.spool_pct)
    overshoot = math.exp(-math.pi * 0.5 / math.sqrt(1 - 0.25))  # 16.3 %
    assert peak == pytest.approx(50.0 * (1 + overshoot), rel=2e-3)
    assert hyd.spool_pct == pytest.approx(50.0, abs=0.05)
    assert plant.t == pytest.approx(0.02)


def test_fast_spool_plant_matches_ideal_valve_within_its_small_equivalent_delay():
    """A 5 kHz spool (zeta 0.7) vs the paper's static valve: the plant trajectories differ
    by about the lag's equivalent delay 2 zeta / wn = 45 us of motion."""
    fast, ideal = Plant(valve=ValveParams(natural_frequency_hz=5000.0)), Plant(valve=IDEAL)
    hf, hi = Hydraulics(fast), Hydraulics(ideal)
    for k in range(2000):
        u_pct = 20.0 * math.sin(2 * math.pi * 2.0 * k * 1e-3)
        hf.set_setpoint(u_pct)
        hi.set_setpoint(u_pct)
        hf.advance(1e-3)
        hi.advance(1e-3)
    v = np.abs(ideal.x[0, 1])
    assert abs(fast.x[0, 0] - ideal.x[0, 0]) < 1e-3 * np.max(np.abs(ideal.x[0, 0])) + 2 * 45e-6 * v + 1e-6
    assert abs(fast.x[0, 0] - ideal.x[0, 0]) > 0.0  # the lag is really there


def test_ideal_spool_is_plant_advance_with_u_held():
    a, b = Plant(valve=IDEAL), Plant(valve=IDEAL)
    h = Hydraulics(a)
    for k in range(300):
        pct = 37.0 * math.cos(0.01 * k)
        h.set_setpoint(pct)
        h.advance(1e-3)
        b.advance(1e-3, np.array([pct * 10.0 / 100.0]))  # 100 % = u_max = 10 V
    np.testing.assert_array_equal(a.x, b.x)


def test_stuck_spool_ignores_setpoint_and_frees_again():
    plant = Plant(valve=ValveParams(natural_frequency_hz=1000.0))
    h = Hydraulics(plant)
    h.set_setpoint(30.0)
    h.advance(0.01)
    h.set_stuck(True)
    h.set_setpoint(-80.0)
    h.advance(0.01)
    assert h.spool_pct == pytest.approx(30.0, abs=1e-6)
    assert h.u[0] == pytest.approx(3.0, abs=1e-6)
    h.set_stuck(False)
    h.advance(0.02)
    assert h.spool_pct == pytest.approx(-80.0, abs=1e-3)


def test_a_5khz_spool_costs_nothing_in_the_closed_loop():
    """A 5 kHz spool keeps the paper's static-valve assumption: with the paper's controller
    structure and the lockstep latency split (0.4 ms) the tracking error equals the ideal
    valve's to 1 % (a G761-class 150 Hz spool is what issue 10's controller is for)."""
    from ehs_rt.control import make_controller
    from ehs_rt.physics.noise import paper_noise
    from ehs_rt.reference import paper_reference

    def rms(model, fn, dur=2.5, T=1e-3, L=4e-4):
        ref = paper_reference(1)
        plant = Plant(valve=ValveParams(spool_model=model, natural_frequency_hz=fn))
        hyd = Hydraulics(plant)
        ctrl = make_controller("cfvftc-adc", T=T, valve=IDEAL)  # the static-valve design
        n = int(round(dur / T))
        t = np.arange(n) * T
        x1d, x1d_dot = ref.sample(t)
        ctrl.reset(np.array([paper_noise(1, 0.0)]), np.array([0.0]))
        y, x3, a, b = (np.zeros(1) for _ in range(4))
        e = np.zeros(n)
        for k in range(n):
            y[0], x3[0] = plant.x[0, 0] + paper_noise(1, t[k]), plant.x[0, 2]
            e[k] = plant.x[0, 0] - x1d[k]
            a[0], b[0] = x1d[k], x1d_dot[k]
            u = ctrl.step(y, x3, a, b)
            hyd.advance(L)
            hyd.set_setpoint(u[0] / PlantParams().u_max * 100.0)
            hyd.advance(T - L)
        return float(np.sqrt(np.mean(e * e)))

    ideal = rms("ideal", 5000.0)
    assert ideal < 3e-5
    fast = rms("second_order", 5000.0)
    assert fast == pytest.approx(ideal, rel=0.01)
    assert fast != ideal  # a different valve really ran


def test_advancing_the_valve_allocates_nothing():
    """The emulator's per-SYNC path through the valve (setpoint, two advances) and
    Plant.advance: no growth over 2000 calls beyond Python's small-object noise."""
    import tracemalloc

    plant = Plant()
    hyd = Hydraulics(plant)
    offline = Plant(valve=ValveParams(slew_limit_pct_per_ms=5.0))
    u = np.zeros(1)
    for _ in range(50):  # load the kernels
        hyd.set_setpoint(10.0)
        hyd.advance(4e-4)
        offline.advance(1e-3, u)
    tracemalloc.start()
    start = tracemalloc.take_snapshot()
    for k in range(2000):
        hyd.set_setpoint(20.0 * math.sin(0.01 * k))
        hyd.advance(4e-4)
        hyd.advance(6e-4)
        u[0] = 2.0 * math.cos(0.01 * k)
        offline.advance(1e-3, u)
    end = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in end.compare_to(start, "filename")
                if "hydraulics.py" in str(s.traceback) or "physics" in str(s.traceback))
    assert grown < 2000, grown  # one 1-element array per call would be ~200 kB
