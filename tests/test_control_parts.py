"""Schedule (eq. 12), command filter (eq. 21) and compensation (eq. 24, 28, 32)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_rt.control.command_filter import filter_advance, filter_decay
from ehs_rt.control.compensation import xi_advance
from ehs_rt.control.schedule import sigma


def test_sigma_paper_schedule():
    # sigma = tanh(10 (t - 2)) + 2: 1 at start, 2 at Tc, 3 after; omega1 50 -> 150 rad/s
    assert sigma(0.0, 1.0, 10.0, 2.0, 2.0) == pytest.approx(1.0, abs=1e-12)
    assert sigma(2.0, 1.0, 10.0, 2.0, 2.0) == pytest.approx(2.0)
    assert sigma(3.0, 1.0, 10.0, 2.0, 2.0) == pytest.approx(3.0, abs=1e-8)
    ts = np.linspace(0, 5, 501)
    vals = sigma.py_func(ts, 1.0, 10.0, 2.0, 2.0)  # the array form the numpy step uses
    assert np.all(np.diff(vals) >= 0)


def test_exact_filter_matches_the_continuous_solution_and_never_alternates():
    tau, T = 2000.0, 1e-3  # tau T = 2: explicit Euler's pole would sit at -1
    E = filter_decay(tau, T)
    af, alpha = 0.0, 1.0
    prev = []
    for k in range(5):
        af_next, af_dot = filter_advance(alpha, af, E, T)
        exact = 1.0 - math.exp(-tau * T * (k + 1))
        assert af_next == pytest.approx(exact, rel=1e-12)
        assert af_dot == pytest.approx((af_next - af) / T)  # the consistent derivative
        prev.append(af_next)
        af = af_next
    assert all(b >= a for a, b in zip(prev, prev[1:]))  # monotone, no 500 Hz flip
    # the continuous formula tau (alpha - af) would claim 2000 at k = 0; consistent is lower
    assert filter_advance(1.0, 0.0, E, T)[1] < 0.5 * tau


def test_filter_derivative_integrates_back_to_the_output():
    T, E = 1e-3, filter_decay(2000.0, 1e-3)
    af, total = 0.2, 0.0
    for k in range(200):
        alpha = math.sin(0.05 * k)
        af_next, af_dot = filter_advance(alpha, af, E, T)
        total += af_dot * T
        af = af_next
    assert total == pytest.approx(af - 0.2, abs=1e-12)


def test_xi_decays_to_zero_when_the_filters_track():
    k1, k2, k3, T = 200.0, 500.0, 500.0, 1e-3
    E = [math.exp(-k * T) for k in (k1, k2, k3)]
    xi = (1e-3, -2e-3, 5e-3)
    for _ in range(200):
        xi = xi_advance(*xi, 0.1, 0.1, 0.2, 0.2, k1, k2, k3, *E)
    assert max(abs(v) for v in xi) < 1e-9


def test_xi_is_driven_by_the_filtering_error():
    k, T = 200.0, 1e-3
    E = math.exp(-k * T)
    xi = (0.0, 0.0, 0.0)
    for _ in range(100):  # alpha1_f - alpha1 = 0.01 held: xi1 -> 0.01 / k1 (eq. 24)
        xi = xi_advance(*xi, 0.0, 0.01, 0.0, 0.0, k, 1e6, 1e6, E, 0.0, 0.0)
    assert xi[0] == pytest.approx(0.01 / k, rel=1e-3)


def test_x3_from_pressures_inverts_chamber_pressures():
    from ehs_rt.physics import PlantParams, chamber_pressures, pack_params, x3_from_pressures

    p = pack_params(PlantParams())[0]
    for x3 in (-20.0, -1.5, 0.0, 3.0, 30.0):  # |P_L| < Ps: no clamping
        pa, pb = chamber_pressures(x3, p)
        assert x3_from_pressures(pa, pb, p) == pytest.approx(x3, abs=1e-9)
    assert x3_from_pressures(4e6, 3e6, p) == pytest.approx(2e-4 * 1e6 / 40.0)
