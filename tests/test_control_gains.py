"""``pack_gains`` against the paper's equations worked out by hand, and the seam between
the packed row and the step: the command filters of eq. (21) advance with the pole the
gains name.

The numbers below are computed by hand from Table 1 (m = 40 kg, A = 2e-4 m^2, B = 80 N s/m,
Vt = 2e-3 m^3, beta_e = 200 MPa, Ps = 7 MPa, Pr = 0, kt = 9.25e-8, u_max = 10 V) and the
gains of section 4, not from the code's own formulas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_rt.control import make_controller, paper_gains
from ehs_rt.control import gains as G
from ehs_rt.control.gains import ControllerGains, pack_gains
from ehs_rt.physics.params import PlantParams, pack_params

T = 1e-3  #: 1 kHz


def _row(gains: ControllerGains, *, adaptive: bool = True, velocity_free: bool = True,
         compensation: bool = True) -> np.ndarray:
    model = pack_params(PlantParams(), 1)
    out = pack_gains(gains, T, velocity_free, adaptive, compensation, model)
    assert out.shape == (1, G.NG) and out.flags.c_contiguous
    return out[0]


def test_command_filter_pole_is_eq_21_exactly():
    """alpha_f' = -tau (alpha_f - alpha), held alpha over T: decay exp(-tau T);
    tau1 = tau2 = 2000 1/s at T = 1 ms gives exp(-2) = 0.1353352832366127."""
    row = _row(paper_gains())
    assert row[G.G_EF1] == pytest.approx(0.1353352832366127, rel=1e-12)
    assert row[G.G_EF2] == pytest.approx(0.1353352832366127, rel=1e-12)
    # a different pole per filter lands in its own column
    row = _row(ControllerGains(tau1=1000.0, tau2=500.0))
    assert row[G.G_EF1] == pytest.approx(0.36787944117144233, rel=1e-12)  # exp(-1)
    assert row[G.G_EF2] == pytest.approx(0.6065306597126334, rel=1e-12)   # exp(-0.5)


def test_compensation_and_pid_decays_by_hand():
    """xi decays of eq. (24, 28, 32): exp(-k T) for k1 = 200, k2 = k3 = 500; the PID's
    derivative filter exp(-omega_d T), omega_d = 300 rad/s."""
    row = _row(paper_gains())
    assert row[G.G_EK1] == pytest.approx(0.8187307530779818, rel=1e-12)  # exp(-0.2)
    assert row[G.G_EK2] == pytest.approx(0.6065306597126334, rel=1e-12)  # exp(-0.5)
    assert row[G.G_EK3] == pytest.approx(0.6065306597126334, rel=1e-12)
    assert row[G.G_EWD] == pytest.approx(0.7408182206817179, rel=1e-12)  # exp(-0.3)


def test_nominal_model_constants_by_hand():
    """Eq. (6) with Table 1: B/m = 2 1/s, theta1 = 4 beta A^2/(m Vt) = 400 1/s^2,
    4 beta kt A/(m Vt) = 0.185, m/A = 2e5 kg/m^2, Ps - Pr = 7e6 Pa,
    A/(kt sqrt(Ps - Pr)) = 0.8172 V s/m, -u_max = -10 V."""
    row = _row(ControllerGains())
    assert row[G.G_BM] == pytest.approx(2.0, rel=1e-12)
    assert row[G.G_THETA1] == pytest.approx(400.0, rel=1e-12)
    assert row[G.G_F2C] == pytest.approx(0.185, rel=1e-12)
    assert row[G.G_PLX] == pytest.approx(2e5, rel=1e-12)
    assert row[G.G_DP0] == pytest.approx(7e6, rel=1e-12)
    assert row[G.G_UFF] == pytest.approx(2e-4 / (9.25e-8 * 2645.7513110645906), rel=1e-12)
    assert row[G.G_UMIN] == -10.0
    assert row[G.G_T] == T


def test_gains_land_in_their_columns():
    """The paper's gains (section 4) column by column; the shipped latency D = 0.6 ms."""
    row = _row(paper_gains())
    expect = {G.G_K1: 200.0, G.G_K2: 500.0, G.G_K3: 500.0, G.G_OMEGA01: 50.0,
              G.G_OMEGA02: 20.0, G.G_TAU1: 2000.0, G.G_TAU2: 2000.0, G.G_D11: 1.0,
              G.G_D21: 10.0, G.G_D31: 2.0, G.G_D12: 1.0, G.G_D22: 10.0, G.G_D32: 2.0,
              G.G_TC: 2.0, G.G_LAT: 0.0, G.G_VELFREE: 1.0, G.G_DISTCOMP: 1.0,
              G.G_KP: 8.0, G.G_KI: 500.0, G.G_KD: 1.5, G.G_KFF: 1.0, G.G_WD: 300.0,
              G.G_KX3: 0.01}
    for col, value in expect.items():
        assert row[col] == value, col
    assert _row(ControllerGains())[G.G_LAT] == 0.6e-3


def test_constant_bandwidth_observer_packs_sigma_1():
    """CFVFTC-DC: the LESO bandwidths, sigma = delta1 tanh(.) + delta3 = 0 + 1 = 1."""
    g = ControllerGains(leso_omega1=70.0, leso_omega2=30.0)
    row = _row(g, adaptive=False)
    assert (row[G.G_OMEGA01], row[G.G_OMEGA02]) == (70.0, 30.0)
    assert (row[G.G_D11], row[G.G_D12], row[G.G_D31], row[G.G_D32]) == (0.0, 0.0, 1.0, 1.0)
    row = _row(g, velocity_free=False, compensation=False, adaptive=False)
    assert (row[G.G_VELFREE], row[G.G_DISTCOMP]) == (0.0, 0.0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_the_step_filters_with_the_packed_pole(backend):
    """Seam: after a step, alpha1_f = alpha1 + (alpha1_f before - alpha1) exp(-tau1 T) and
    the same for alpha2 (eq. 21 discretised exactly), with tau1 = 2000 1/s written here."""
    ctrl = make_controller("cfvftc-adc", T=T, gains=paper_gains(), backend=backend)
    ctrl.reset(np.zeros(1), np.zeros(1))
    decay = math.exp(-2000.0 * T)
    seen = 0
    for k in range(40):
        a1f, a2f = float(ctrl.alpha1_f[0]), float(ctrl.alpha2_f[0])
        ctrl.step(np.array([1e-4 * k]), np.array([0.0]), np.array([2e-4 * k]),
                  np.array([0.2]), np.ones(1, bool), np.ones(1, bool))
        if k == 0:
            continue  # the first step starts each filter at its input
        a1, a2 = float(ctrl.alpha1[0]), float(ctrl.alpha2[0])
        assert ctrl.alpha1_f[0] == pytest.approx(a1 + (a1f - a1) * decay, rel=1e-9, abs=1e-15)
        assert ctrl.alpha2_f[0] == pytest.approx(a2 + (a2f - a2) * decay, rel=1e-9, abs=1e-12)
        seen += abs(a1f - a1) > 1e-6 * abs(a1) and abs(a2f - a2) > 1e-6 * abs(a2)
    assert seen > 30  # the filters had something to filter in most steps


def test_return_pressure_enters_as_ps_minus_pr():
    """With Pr = 1 MPa: Ps - Pr = 6e6 Pa, A/(kt sqrt(6e6)) = 0.8827 V s/m (by hand)."""
    model = pack_params(PlantParams(Pr=1e6), 1)
    row = pack_gains(ControllerGains(), T, True, True, True, model)[0]
    assert row[G.G_DP0] == pytest.approx(6e6, rel=1e-12)
    assert row[G.G_UFF] == pytest.approx(2e-4 / (9.25e-8 * 2449.489742783178), rel=1e-12)


@pytest.mark.parametrize("k", ["1", "2"])
def test_a_schedule_that_could_reach_zero_is_refused_by_name(k):
    """sigma = delta1 tanh(.) + delta3 must stay > 0: delta1 = delta3 is refused too."""
    from ehs_rt.config import ConfigError

    with pytest.raises(ConfigError, match=rf"\[controller\] delta1{k} = 2\.5 must be below "
                                          rf"delta3{k} = 2\.5"):
        ControllerGains(**{f"delta1{k}": 2.5, f"delta3{k}": 2.5})
    with pytest.raises(ConfigError, match=r"^\[controller\] k1 = -1\.0 is out of range"):
        ControllerGains(k1=-1.0)
