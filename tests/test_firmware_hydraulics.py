"""Spool dynamics and their coupling to the paper's plant."""

import math

import numpy as np
import pytest

from ehs_rt.physics import Plant, PlantParams
from firmware_sim.hydraulics import Hydraulics, lag_step


def _rk4_lag(e0, v0, h, wn, zeta, n=20000):
    """Reference: the lag and its integral by fine RK4."""
    def f(s):
        e, v, _ = s
        return np.array([v, -wn * wn * e - 2 * zeta * wn * v, e])
    s = np.array([e0, v0, 0.0])
    dt = h / n
    for _ in range(n):
        k1 = f(s); k2 = f(s + dt / 2 * k1); k3 = f(s + dt / 2 * k2); k4 = f(s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@pytest.mark.parametrize("zeta", [0.3, 0.7, 1.0, 1.6])
def test_lag_step_is_the_exact_solution(zeta):
    wn = 2 * math.pi * 800
    got = lag_step(1.5, -200.0, 7e-4, wn, zeta)
    ref = _rk4_lag(1.5, -200.0, 7e-4, wn, zeta)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_spool_step_response_reaches_setpoint_with_second_order_overshoot():
    plant = Plant()
    hyd = Hydraulics(plant, "second_order", natural_frequency_hz=200.0, damping=0.5)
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
    """Default spool (5 kHz, zeta 0.7) vs the paper's static valve: the plant trajectories
    differ by about the lag's equivalent delay 2 zeta / wn = 45 us of motion."""
    fast, ideal = Plant(), Plant()
    hf, hi = Hydraulics(fast), Hydraulics(ideal, "ideal")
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
    a, b = Plant(), Plant()
    h = Hydraulics(a, "ideal")
    for k in range(300):
        pct = 37.0 * math.cos(0.01 * k)
        h.set_setpoint(pct)
        h.advance(1e-3)
        b.advance(1e-3, np.array([pct * 10.0 / 100.0]))  # 100 % = u_max = 10 V
    np.testing.assert_array_equal(a.x, b.x)


def test_stuck_spool_ignores_setpoint_and_frees_again():
    plant = Plant()
    h = Hydraulics(plant, "second_order", natural_frequency_hz=1000.0)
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


def test_default_spool_costs_nothing_in_the_closed_loop():
    """The default 5 kHz spool keeps the paper's static-valve assumption: with the shipped
    gains and the lockstep latency split (0.4 ms) the tracking error equals the ideal
    valve's to 1 % (docs/firmware_sim.md: a 300 Hz spool, nearer a real G761, drives the
    same loop into a saturated limit cycle once the observer gain has risen, t > 2 s)."""
    from ehs_rt.control import make_controller
    from ehs_rt.physics.noise import paper_noise
    from ehs_rt.reference import paper_reference

    def rms(model, fn, dur=2.5, T=1e-3, L=4e-4):
        ref, plant = paper_reference(1), Plant()
        hyd = Hydraulics(plant, model, fn, 0.7)
        ctrl = make_controller("cfvftc-adc", T=T)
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
