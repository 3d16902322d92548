"""The plant of eq. (1)-(6): Table 1 constants, integrator accuracy, steady state."""

import math

import numpy as np
import pytest

from ehs_rt.config import ConfigError
from ehs_rt.physics import (DisturbanceParams, Plant, PlantParams, ValveParams, chamber_pressures,
                            f2, pack_params)
from ehs_rt.physics.plant import rk4_advance

IDEAL = ValveParams(spool_model="ideal")  # the paper's static valve: RK4 of eq. (5) alone


def test_table1_derived_constants_match_the_paper():
    p = PlantParams()
    row = pack_params(p)[0]
    assert p.theta1 == pytest.approx(400.0)
    assert p.leakage_gain == pytest.approx(2.8)
    assert f2(0.0, 1.0, row) == pytest.approx(489.5, rel=1e-3)
    # f2 falls with the load pressure on the side the valve opens to
    assert f2(10.0, 1.0, row) < f2(0.0, 1.0, row) < f2(10.0, -1.0, row)


def test_f2_stays_finite_beyond_supply_pressure():
    row = pack_params(PlantParams())[0]
    x3_over = 2.0 * 7e6 * 2e-4 / 40.0  # P_L = 2 Ps
    assert f2(x3_over, 1.0, row) == 0.0


def test_rk4_substep_convergence():
    """RK4 at 1e-4 s agrees with 1e-5 s to well below the LVDT resolution (10 nm).

    (Inputs that drive |P_L| to the supply pressure make sqrt(Ps - s P_L) non-smooth and
    cost RK4 its order; the closed loop stays far from that.)"""
    coarse, fine = Plant(max_substep=1e-4, valve=IDEAL), Plant(max_substep=1e-5, valve=IDEAL)
    for k in range(2000):
        u = np.array([0.8 * math.sin(2 * math.pi * 1.3 * k * 1e-3)])
        coarse.advance(1e-3, u)
        fine.advance(1e-3, u)
    assert abs(coarse.x[0, 0] - fine.x[0, 0]) < 1e-10
    assert abs(coarse.x[0, 2] - fine.x[0, 2]) < 1e-6 * max(1.0, abs(fine.x[0, 2]))


def test_rest_stays_at_rest_without_input_or_disturbance():
    plant = Plant(disturbance=DisturbanceParams(d1_amplitude=0.0))
    for _ in range(1000):
        plant.advance(1e-3, np.zeros(1))
    assert np.all(plant.x == 0.0)


def test_constant_input_reaches_the_flow_balance_velocity():
    """Steady state of eq. (5) with u held: x3 = (B/m) x2 and f2 u = theta1 x2 + 2.8 x3."""
    p = PlantParams()
    plant = Plant(p, DisturbanceParams(d1_amplitude=0.0))
    u = np.array([0.5])
    for _ in range(12000):  # slowest pole -2.4 1/s: settled to e^-29
        plant.advance(1e-3, u)
    x2, x3 = plant.x[0, 1], plant.x[0, 2]
    assert x3 == pytest.approx(p.B / p.m * x2, rel=1e-6)
    balance = f2(x3, 1.0, pack_params(p)[0]) * u[0]
    assert balance == pytest.approx(p.theta1 * x2 + p.leakage_gain * x3, rel=1e-6)
    assert x2 > 0


def test_numba_kernel_agrees_with_plain_python():
    params, dist = pack_params(PlantParams(), 3), np.tile([200.0, 2.0], (3, 1))
    x_a = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 3.0], [-0.5, 0.3, -8.0]])
    x_b = x_a.copy()
    u = np.array([1.0, -4.0, 9.5])
    rk4_advance(x_a, u, 0.3, 1e-3, 10, params, dist)
    getattr(rk4_advance, "py_func", rk4_advance)(x_b, u, 0.3, 1e-3, 10, params, dist)
    np.testing.assert_allclose(x_a, x_b, rtol=1e-12, atol=1e-15)


def test_axes_are_independent():
    plant = Plant(n_axes=2)
    single = Plant()
    for _ in range(200):
        plant.advance(1e-3, np.array([2.0, -1.0]))
        single.advance(1e-3, np.array([2.0]))
    np.testing.assert_allclose(plant.x[0], single.x[0], rtol=1e-14)
    assert plant.x[1, 0] < 0 < plant.x[0, 0]


def test_chamber_pressures_are_symmetric_and_bounded():
    row = pack_params(PlantParams())[0]
    pa, pb = chamber_pressures(0.0, row)
    assert pa == pb == pytest.approx(3.5e6)
    pa, pb = chamber_pressures(5.0, row)  # P_L = 1 MPa
    assert pa - pb == pytest.approx(1e6)
    pa, pb = chamber_pressures(1e3, row)
    assert (pa, pb) == (7e6, 0.0)


@pytest.mark.parametrize("key,value", [("m", -40.0), ("A", 0.0), ("beta_e", float("nan")), ("B", -1.0)])
def test_bad_plant_parameter_names_key_and_range(key, value):
    with pytest.raises(ConfigError, match=rf"\[plant\] {key} = .* valid: "):
        PlantParams(**{key: value})


def test_return_pressure_must_be_below_supply():
    with pytest.raises(ConfigError, match="Pr"):
        PlantParams(Pr=8e6)
