"""The servo valve model: the spool lag against independent solutions, stroke and slew
limits, the ideal valve bit for bit as the plant's RK4 with u held, per-axis packing."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_rt.config import ConfigError
from ehs_rt.physics import DisturbanceParams, Plant, PlantParams, ValveParams, pack_params, pack_valve
from ehs_rt.physics.integrator import n_substeps, rk4_advance
from ehs_rt.physics.model import f1, f2, f3, s
from ehs_rt.physics.valve import NV, V_IDEAL, V_SLEW, V_STROKE, V_WN, V_ZETA, lag_step

IDEAL = ValveParams(spool_model="ideal")
G761 = ValveParams()  # 150 Hz, zeta 0.7


def _rk4_lag(e0, v0, h, wn, zeta, n=20000):
    """Reference: the lag and its integral by fine RK4."""
    def f(st):
        e, v, _ = st
        return np.array([v, -wn * wn * e - 2 * zeta * wn * v, e])
    st = np.array([e0, v0, 0.0])
    dt = h / n
    for _ in range(n):
        k1 = f(st)
        k2 = f(st + dt / 2 * k1)
        k3 = f(st + dt / 2 * k2)
        k4 = f(st + dt * k3)
        st = st + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return st


@pytest.mark.parametrize("zeta", [0.3, 0.7, 1.0, 1.6])
def test_lag_step_is_the_exact_solution(zeta):
    wn = 2 * math.pi * 800
    got = lag_step(1.5, -200.0, 7e-4, wn, zeta)
    ref = _rk4_lag(1.5, -200.0, 7e-4, wn, zeta)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def _step_response(t, wn, zeta):
    """Analytic unit-step response of the underdamped second-order lag."""
    wd = wn * math.sqrt(1 - zeta * zeta)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta * zeta) * np.sin(wd * t))


def test_spool_step_is_the_analytic_second_order_response_with_4_6_percent_overshoot():
    """A 0 -> 5 V step on the default G761 valve: xv(t) is the analytic step response at
    every sample; overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 4.6 %, 95 % band reached
    before 3 / (zeta wn) = 4.5 ms and not left after it."""
    plant = Plant(valve=G761, disturbance=DisturbanceParams(d1_amplitude=0.0))
    u = np.array([5.0])
    h = 2e-5
    t = np.arange(1, 1001) * h
    xv = np.empty(t.size)
    for k in range(t.size):
        plant.advance(h, u)
        xv[k] = plant.spool[0, 0]
    np.testing.assert_allclose(xv, 5.0 * _step_response(t, G761.wn, 0.7), rtol=0, atol=1e-12)
    assert (xv.max() / 5.0 - 1.0) == pytest.approx(math.exp(-math.pi * 0.7 / math.sqrt(1 - 0.49)), rel=1e-3)
    assert xv.max() / 5.0 - 1.0 == pytest.approx(0.046, abs=5e-4)
    settle = 3.0 / (0.7 * G761.wn)
    assert settle == pytest.approx(4.5e-3, rel=0.02)
    outside = np.abs(xv / 5.0 - 1.0) > 0.05
    assert t[outside].max() < settle  # inside the 5 % band from before 4.5 ms on


def _ivp_reference(p: PlantParams, v: ValveParams, dist: DisturbanceParams, u_seq, T):
    """The 5-state plant + spool by scipy (DOP853, tight tolerances), one solve per held
    command (the input jumps at each sample)."""
    row = pack_params(p)[0]
    wn, zeta = v.wn, v.damping

    def rhs(t, z, u):
        x1, x2, x3, xv, xvd = z
        d1 = dist.d1_amplitude / p.m * math.sin(dist.d1_frequency * t)
        d2 = -p.leakage_gain * x3
        return [x2, x3 + f1(x2, row) + d1, f2(x3, s(xv), row) * xv + f3(x2, row) + d2,
                xvd, wn * wn * (u - xv) - 2 * zeta * wn * xvd]

    z = np.zeros(5)
    out = []
    for k, u in enumerate(u_seq):
        sol = solve_ivp(rhs, (k * T, (k + 1) * T), z, args=(u,), method="DOP853",
                        rtol=1e-12, atol=1e-14)
        z = sol.y[:, -1]
        out.append(z.copy())
    return np.array(out)


@pytest.mark.parametrize("offset, tol", [(1.0, 2e-9), (0.0, 1e-6)], ids=["one-sided", "reversing"])
def test_plant_behind_the_spool_matches_an_independent_ode_solution(offset, tol):
    """Plant.advance (exact lag, the RK4 stages fed the spool at their times) against
    solve_ivp on the coupled 5-state system, 0.3 s of a varying command at the default
    0.1 ms sub-step: RK4's accuracy (~1e-10) while the spool stays on one side; a spool that
    crosses zero (s(xv) switches inside a sub-step) costs RK4 its order there (~2e-7)."""
    p, v, dist = PlantParams(), ValveParams(natural_frequency_hz=120.0, damping=0.6), DisturbanceParams()
    T, n = 1e-3, 300
    u_seq = [offset + 0.5 * math.sin(2 * math.pi * 7.0 * k * T)
             + 0.3 * math.copysign(1.0, math.sin(40.0 * k * T)) for k in range(n)]
    ref = _ivp_reference(p, v, dist, u_seq, T)
    assert (np.min(ref[:, 3]) > 0) == (offset > 0)
    plant = Plant(p, dist, valve=v)
    got = np.zeros((n, 5))
    for k, u in enumerate(u_seq):
        plant.advance(T, np.array([u]))
        got[k, :3], got[k, 3:] = plant.x[0], plant.spool[0]
    scale = np.max(np.abs(ref), axis=0)
    assert scale[0] > 1e-2  # the rod really moved
    for j, rel in enumerate((tol, tol, tol, 1e-11, 1e-11)):  # plant; spool (exact lag)
        np.testing.assert_allclose(got[:, j], ref[:, j], rtol=0, atol=rel * scale[j])


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["positive stop", "negative stop"])
def test_stroke_limit_holds_the_spool_at_its_stop(sign):
    """Both stops of the second-order spool (a model that kept only the positive one ran
    the spool to -9 V here), and of the ideal valve."""
    v = ValveParams(stroke_limit_pct=60.0)  # 6 V of 10
    plant = Plant(valve=v)
    for _ in range(20):
        plant.advance(1e-3, np.array([sign * 9.0]))
        assert abs(plant.spool[0, 0]) <= 6.0
    assert plant.spool[0, 0] == sign * 6.0 and plant.spool[0, 1] == 0.0
    plant.advance(1e-2, np.array([-sign * 2.0]))  # leaves the stop when the command turns
    assert plant.spool[0, 0] == pytest.approx(-sign * 2.0, abs=0.05)
    ideal = Plant(valve=ValveParams(spool_model="ideal", stroke_limit_pct=60.0))
    ideal.advance(1e-3, np.array([sign * 9.0]))
    assert ideal.spool[0, 0] == sign * 6.0


def test_slew_limit_ramps_the_spool_at_its_speed():
    """2 %/ms of a 10 V stroke = 200 V/s: a 0 -> 8 V step ramps at exactly that speed
    (the free lag would be faster), then settles on the command."""
    plant = Plant(valve=ValveParams(slew_limit_pct_per_ms=2.0))
    u = np.array([8.0])
    for k in range(1, 21):
        plant.advance(1e-3, u)
        assert plant.spool[0, 0] == pytest.approx(0.2 * k, abs=1e-12)
        assert abs(plant.spool[0, 1]) <= 200.0
    plant.advance(0.05, u)
    assert plant.spool[0, 0] == pytest.approx(8.0, abs=1e-3)
    free = Plant()
    free.advance(5e-3, u)
    assert free.spool[0, 0] > 5.0  # without the limit it is far past 1 V after 5 ms


def test_ideal_valve_is_todays_rk4_with_u_held_bit_for_bit():
    rng = np.random.default_rng(7)
    plant = Plant(PlantParams(m=33.0), DisturbanceParams(d1_amplitude=120.0), valve=IDEAL)
    x = np.zeros((1, 3))
    params, dist = pack_params(PlantParams(m=33.0)), np.array([[120.0, 2.0]])
    t = 0.0
    for dt in rng.uniform(1e-5, 1.3e-3, 400):
        u = rng.uniform(-10.0, 10.0, 1)
        plant.advance(dt, u)
        rk4_advance(x, u, t, dt, n_substeps(dt, 1e-4), params, dist)
        t += dt
        assert plant.spool[0, 0] == u[0] and plant.spool[0, 1] == 0.0
    np.testing.assert_array_equal(plant.x, x)
    assert abs(x[0, 0]) > 0


def test_axes_take_their_own_valves():
    """Batched simulation over different valves: each axis of a 3-axis plant equals a
    one-axis plant with that valve, bit for bit."""
    valves = [IDEAL, G761, ValveParams(natural_frequency_hz=250.0, damping=0.5,
                                       slew_limit_pct_per_ms=5.0)]
    multi = Plant(valve=valves)
    singles = [Plant(valve=v) for v in valves]
    assert multi.n_axes == 3 and multi.valve.shape == (3, NV)
    for k in range(300):
        u = np.array([4.0 * math.sin(0.05 * k), -2.0, 6.0 * math.cos(0.03 * k)])
        multi.advance(1e-3, u)
        for i, single in enumerate(singles):
            single.advance(1e-3, u[i:i + 1])
    for i, single in enumerate(singles):
        np.testing.assert_array_equal(multi.x[i], single.x[0])
        np.testing.assert_array_equal(multi.spool[i], single.spool[0])
    assert not np.array_equal(multi.x[1], multi.x[2])


def test_pack_valve_columns_and_lengths():
    packed = pack_valve([IDEAL, ValveParams(natural_frequency_hz=200.0, damping=0.4,
                                            stroke_limit_pct=80.0, slew_limit_pct_per_ms=3.0)], 2)
    assert packed.shape == (2, NV) and packed.flags.c_contiguous and packed.dtype == np.float64
    assert packed[0, V_IDEAL] == 1.0 and packed[1, V_IDEAL] == 0.0
    assert packed[1, V_WN] == pytest.approx(2 * math.pi * 200.0)
    assert packed[1, V_ZETA] == 0.4 and packed[1, V_STROKE] == 0.8
    assert packed[1, V_SLEW] == pytest.approx(30.0)  # 3 %/ms = 30 rated strokes per s
    assert pack_valve(G761, 4).shape == (4, NV)
    with pytest.raises(ConfigError, match="2 valve parameter sets for n_axes = 3"):
        pack_valve([G761, IDEAL], 3)


def test_valve_parameters_and_their_derived_figures():
    assert G761.wn == pytest.approx(2 * math.pi * 150.0)
    assert G761.equivalent_delay_s == pytest.approx(2 * 0.7 / (2 * math.pi * 150.0))
    assert G761.equivalent_delay_s == pytest.approx(1.485e-3, rel=1e-3)
    assert IDEAL.equivalent_delay_s == 0.0


@pytest.mark.parametrize("key, value, words", [
    ("natural_frequency_hz", 0.0, "> 0"), ("natural_frequency_hz", -150.0, "> 0"),
    ("damping", 0.0, "> 0"), ("damping", -0.7, "> 0"),
    ("spool_model", "third_order", "'second_order', 'ideal'"),
    ("stroke_limit_pct", 0.0, "> 0"), ("slew_limit_pct_per_ms", -1.0, ">= 0"),
])
def test_bad_valve_parameter_names_key_and_range(key, value, words):
    with pytest.raises(ConfigError, match=rf"\[valve\] {key} = .* valid: .*") as exc:
        ValveParams(**{key: value})
    assert words in str(exc.value)
