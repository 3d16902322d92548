"""The numba kernels against the pure-numpy twin; the in-place input API; allocation-free
step; bumpless reset."""

from __future__ import annotations

import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from ehs_rt.control import CONTROLLERS, design_gains, make_controller, paper_gains
from ehs_rt.control.state import S_U
from ehs_rt.control.step_numpy import NumpyStep
from ehs_rt.physics import Plant, PlantParams, ValveParams
from ehs_rt.physics.noise import paper_noise
from ehs_rt.reference import paper_reference

N_STEPS = 10_000
#: the paper's static valve: these tests compare step paths, not tracking on a slow spool
IDEAL = ValveParams(spool_model="ideal")


#: agreement bound of the two paths per controller (test_agreement_bound_still_pins_k3
#: shows a 1e-7 relative change of k3 breaks it). The proposed controller on the spool
#: differentiates its inputs three times: rounding in the last bit of the 0.3 m position
#: grows to ~2e-9 of the command over 1e4 steps (a k3 1e-7 off: 1.4e-8)
TOL = {"cfvftc-adc": 4e-9, "cfvftc-dc": 1e-9, "cftc": 1e-9, "pid": 1e-9}


@pytest.mark.parametrize("name, gains, n_steps",
                         [("cfvftc-adc", "default", N_STEPS), ("cfvftc-adc", "paper", N_STEPS)]
                         + [(n, "default", 3000) for n in CONTROLLERS if n != "cfvftc-adc"])
def test_numba_matches_numpy_over_1e4_steps(name, gains, n_steps):
    """Each path closes the loop on its own plant (3 axes, different references, 3 %
    dropped samples); commands and plant states must agree to TOL relative (1e4 steps
    for the proposed controller, 3000 for the others to keep the file fast)."""
    _agreement(name, gains, n_steps)


@pytest.mark.parametrize("name", ["cfvftc-adc", "cftc"])
def test_agreement_bound_still_pins_k3(name):  # the spool step, and a static-valve one
    """The same comparison with k3 changed by 1e-7 relative in the numpy path fails."""
    with pytest.raises(AssertionError):
        _agreement(name, "default", 3000, k3_scale=1.0 + 1e-7)


def _agreement(name, gains, n_steps, k3_scale=1.0):
    N_STEPS = n_steps
    g = paper_gains() if gains == "paper" else None
    # the paper's gains and its baselines on its static valve; the proposed controller's
    # shipped gains run the spool step on the default valve (the baselines, designed for
    # the static valve, run into the limits there: a chaotic run says nothing of the twin)
    spool = gains == "default" and name == "cfvftc-adc"
    valve = ValveParams() if spool else ValveParams(spool_model="ideal")
    n = 3
    a = make_controller(name, n_axes=n, gains=g, backend="numba", valve=valve)
    gb = None if k3_scale == 1.0 else replace(a.gains, k3=a.gains.k3 * k3_scale)
    b = make_controller(name, n_axes=n, gains=gb or g, backend="numpy", valve=valve)
    tol = TOL[name]
    assert a.backend == "numba" and b.backend == "numpy"
    pa, pb = Plant(n_axes=n, valve=valve), Plant(n_axes=n, valve=valve)
    t = np.arange(N_STEPS) * 1e-3
    x1d, x1dd = paper_reference(1).sample(t)
    rng = np.random.default_rng(7)
    have_y = rng.random((N_STEPS, n)) > 0.03  # dropped samples: prediction only
    have_x3 = rng.random((N_STEPS, n)) > 0.03
    scale = np.array([1.0, 0.5, -0.2])
    ua = np.empty((N_STEPS, n))
    ub = np.empty((N_STEPS, n))
    size = np.zeros_like(b.state)  # largest |value| of each state entry over the run
    for k in range(N_STEPS):
        nz = paper_noise(1, t[k])
        ua[k] = a.step(pa.x[:, 0] + nz, pa.x[:, 2].copy(), x1d[k] * scale, x1dd[k] * scale,
                       have_y[k], have_x3[k])
        ub[k] = b.step(pb.x[:, 0] + nz, pb.x[:, 2].copy(), x1d[k] * scale, x1dd[k] * scale,
                       have_y[k], have_x3[k])
        pa.advance(1e-3, ua[k])
        pb.advance(1e-3, ub[k])
        np.maximum(size, np.abs(b.state), out=size)
    assert np.max(np.abs(ub)) > 0.1  # the run actually commands the valve
    assert np.max(np.abs(ua - ub)) <= tol * np.max(np.abs(ub))
    assert np.max(np.abs(pa.x - pb.x)) <= tol * np.max(np.abs(pb.x))
    for attr in ("x2_hat", "xe1_hat", "x3_hat", "xe2_hat", "alpha1", "alpha2", "e1", "xi1",
                 "xv_hat", "alpha3", "e4"):
        va, vb = getattr(a, attr), getattr(b, attr)
        # e4 = xv^ - alpha3f: a difference of two values of alpha3's size, rounded as those
        size_of = b.alpha3 if attr == "e4" else vb
        assert np.allclose(va, vb, rtol=tol, atol=tol * (np.max(np.abs(size_of)) + 1e-30)), attr
    # every column of the state, diagnostics included (the numpy step writes them as it goes),
    # relative to the column's size over the run
    scale = np.max(size, axis=0) + 1e-30
    assert np.max(np.abs(a.state - b.state) / scale) <= tol
    assert a.t == pytest.approx(N_STEPS * 1e-3) and b.t == pytest.approx(N_STEPS * 1e-3)


@pytest.mark.parametrize("name", ["cfvftc-adc", "cftc", "pid"])
def test_numba_matches_numpy_with_a_nominal_model_per_axis(name):
    """The nominal model may differ per axis (the gains may not on the numpy path)."""
    models = [PlantParams(), PlantParams(m=60.0, B=120.0), PlantParams(Vt=3e-3, Ps=8e6)]
    a = make_controller(name, n_axes=3, model=models, backend="numba", valve=IDEAL)
    b = make_controller(name, n_axes=3, model=models, backend="numpy", valve=IDEAL)
    pa, pb = Plant(models, valve=IDEAL), Plant(models, valve=IDEAL)
    x1d, x1dd = paper_reference(2).sample(np.arange(2000) * 1e-3)
    du = 0.0
    size = np.zeros_like(b.state)
    for k in range(2000):
        ua = a.step(pa.x[:, 0].copy(), pa.x[:, 2].copy(), np.full(3, x1d[k]), np.full(3, x1dd[k]))
        ub = b.step(pb.x[:, 0].copy(), pb.x[:, 2].copy(), np.full(3, x1d[k]), np.full(3, x1dd[k]))
        du = max(du, float(np.max(np.abs(ua - ub))))
        pa.advance(1e-3, ua)
        pb.advance(1e-3, ub)
        np.maximum(size, np.abs(b.state), out=size)
    assert np.max(np.abs(pb.x)) > 0.05
    assert du <= 1e-9 * np.max(size[:, S_U])
    assert np.max(np.abs(a.state - b.state) / (np.max(size, axis=0) + 1e-30)) <= 1e-9
    assert not np.allclose(a.x3_hat[0], a.x3_hat[1:])  # the axes really differ


def test_numpy_step_refuses_gains_that_differ_per_axis():
    ctrl = make_controller("cfvftc-adc", n_axes=2, backend="numba")
    ctrl.packed_gains[1, 0] *= 2.0
    with pytest.raises(ValueError, match="one controller gain set"):
        NumpyStep(0, ctrl.block)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_in_place_inputs_step_like_the_array_call(name, backend):
    """Writing ``y_in`` ... ``have_x3_in`` and ``step_in_place()`` is ``step(...)`` exactly,
    dropped samples (have = 0.0) included."""
    a = make_controller(name, n_axes=2, backend=backend)
    b = make_controller(name, n_axes=2, backend=backend)
    rng = np.random.default_rng(3)
    for k in range(300):
        y, x3 = 0.01 * np.sin(k * 1e-2 + np.arange(2)), rng.normal(size=2)
        x1d, x1dd = 0.01 * np.sin(k * 1e-2) * np.ones(2), 0.01 * np.cos(k * 1e-2) * np.ones(2)
        hy, hx = rng.random(2) > 0.1, rng.random(2) > 0.1
        ua = a.step(y, x3, x1d, x1dd, hy, hx).copy()
        b.y_in[:], b.x3_in[:], b.x1d_in[:], b.x1d_dot_in[:] = y, x3, x1d, x1dd
        b.have_y_in[:], b.have_x3_in[:] = hy, hx
        assert b.step_in_place() is b.u
        assert np.array_equal(ua, b.u)
    assert np.array_equal(a.state, b.state)
    assert np.any(a.u != 0.0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_step_allocates_nothing(name, backend):
    ctrl = make_controller(name, n_axes=4, backend=backend)
    y, x3, x1d, x1dd = (np.full(4, 0.01) for _ in range(4))
    have = np.ones(4, dtype=np.bool_)
    for _ in range(10):
        ctrl.step(y, x3, x1d, x1dd, have, have)  # compile and warm up
    u = ctrl.u
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(1000):
        out = ctrl.step(y, x3, x1d, x1dd, have, have)
        ctrl.y_in[0] = 0.011
        out2 = ctrl.step_in_place()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert out is u and out2 is u  # the same preallocated array every call
    assert grown < 2000  # bytes, over 2000 steps: no per-step allocation


def test_reset_is_bumpless_and_restarts_the_schedule():
    ctrl = make_controller("cfvftc-adc")
    y0 = np.array([0.123])
    x3_0 = np.array([-0.4])
    ctrl.step(np.array([0.3]), np.array([5.0]), np.array([0.0]), np.array([0.0]))
    ctrl.reset(y0, x3_0)
    assert ctrl.t == 0.0
    assert ctrl.x1_hat[0] == 0.123 and ctrl.x3_hat[0] == -0.4 and ctrl.x2_hat[0] == 0.0
    ctrl.reset(y0, np.zeros(1))
    # at rest on the reference far from 0: no kick from stale estimates or filters
    u = ctrl.step(y0, np.zeros(1), y0.copy(), np.zeros(1))
    assert abs(u[0]) < 1e-9
    assert ctrl.alpha1_f_dot[0] == 0.0  # filters start at their inputs
    assert ctrl.t == pytest.approx(1e-3)


def test_missing_samples_predict_without_innovation():
    ctrl = make_controller("cfvftc-adc", n_axes=2)
    ctrl.reset(np.zeros(2), np.zeros(2))
    y = np.array([0.01, 0.01])
    no = np.array([True, False])
    for _ in range(50):
        ctrl.step(y, np.zeros(2), np.zeros(2), np.zeros(2), no, np.ones(2, dtype=np.bool_))
    # axis 0 sees y = 1 cm and its estimate moves there; axis 1 never gets a sample
    assert ctrl.x1_hat[0] > 0.005
    assert abs(ctrl.x1_hat[1]) < 1e-4
    assert np.all(np.isfinite(ctrl.state))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_held_period_keeps_the_command_and_moves_the_spool_estimate_under_it(backend):
    """hold_in = 1.0 (a skipped deadline: nothing is sent): the step's command is the
    previous one, and the spool estimate advances under that one, not under a command
    the valve never got; both paths agree on it."""
    # a horizon within the period, so the spool estimate moves under the new command in it
    # (the shipped design predicts past the period: its second segment is empty)
    gains = design_gains(ValveParams()).with_overrides(horizon=0.0)
    a = make_controller("cfvftc-adc", backend=backend, gains=gains)
    ref = make_controller("cfvftc-adc", backend=backend, gains=gains)
    for c in (a, ref):
        c.reset(np.array([0.0]), np.array([0.0]))
        for k in range(80):
            c.step(np.array([1e-5 * k]), np.array([0.5]), np.array([2e-5 * k]), np.array([0.02]))
    u_before = float(a.u[0])
    a.hold_in[0] = 1.0
    a.step(np.array([8e-4]), np.array([0.5]), np.array([1.7e-3]), np.array([0.02]))
    a.hold_in[0] = 0.0
    assert a.u[0] == u_before
    ref.step(np.array([8e-4]), np.array([0.5]), np.array([1.7e-3]), np.array([0.02]))
    assert ref.u[0] != u_before and a.xv_hat[0] != ref.xv_hat[0]
