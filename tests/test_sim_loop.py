"""The compiled closed loop equals the one written with Controller.step and Plant.advance;
latency is applied as on the bus."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.control import make_controller
from ehs_rt.physics import DisturbanceParams, Plant, PlantParams
from ehs_rt.physics.sensor import NNOISE, SensorParams, pack_sensor, x3_per_pa
from ehs_rt.sim import SimBackend, simulate
from ehs_rt.sim.loop import NREC, R_XV, delay_split, run_loop_python
from ehs_rt.sim.reproduce import paper_axis


def _max_rel_diff(a, b, until: float | None = None) -> float:
    """Largest difference of two recordings, relative to each channel's range."""
    rows = slice(None) if until is None else a.t <= until
    return float(np.max(np.abs(a.rec[rows] - b.rec[rows]) / (np.max(np.abs(b.rec), axis=0) + 1e-30)))


@pytest.mark.parametrize("latency", [0.0, 0.35e-3])
def test_compiled_loop_equals_python_loop(latency):
    """Same controller kernel, both loops, the default 150 Hz valve: equal to 1e-9 (the
    loops keep time differently, and the Python loop's plant runs numpy's SIMD paths; on
    this smooth loop the difference stays below 1e-10 on every CPU path measured)."""
    a = simulate("cfvftc-adc", case=2, duration=1.5, latency=latency,
                 backend=SimBackend("numba"))
    b = simulate("cfvftc-adc", case=2, duration=1.5, latency=latency,
                 backend=SimBackend("numba", python_loop=True))
    assert _max_rel_diff(a, b) < 1e-9


def test_compiled_loop_equals_python_loop_on_a_chattering_loop():
    """1.4 ms of latency (a whole period plus a remainder: the delay line's other branch),
    where the shipped gains chatter (u swings ~2.4 V a sample): equal to 1e-9 over the
    first 0.1 s, before the loop amplifies the rounding difference of numpy's SIMD paths
    (9e-13 there with AVX2/AVX-512 disabled, 4.8e-9 at 1.5 s), then the same chatter."""
    a = simulate("cfvftc-adc", case=2, duration=1.5, latency=1.4e-3,
                 backend=SimBackend("numba"))
    b = simulate("cfvftc-adc", case=2, duration=1.5, latency=1.4e-3,
                 backend=SimBackend("numba", python_loop=True))
    assert _max_rel_diff(a, b, until=0.1) < 1e-9
    ma, mb = a.metrics, b.metrics
    assert ma["du_rms_after_1s"] > 1.0
    assert ma["du_rms_after_1s"] == pytest.approx(mb["du_rms_after_1s"], rel=1e-3)
    assert ma["rms"] == pytest.approx(mb["rms"], rel=1e-3)


@pytest.mark.parametrize("latency", [0.0, 0.35e-3])
def test_compiled_loop_equals_numpy_controller_loop(latency):
    """The numpy step in the Python loop against the numba kernel in the compiled loop, on
    the stable loops (the numpy step sums in another order, so a limit cycle would amplify
    its rounding differences)."""
    cfg = paper_axis()  # the static valve: a loop that is stable with today's gains
    a = simulate("cfvftc-adc", case=2, duration=1.5, latency=latency,
                 backend=SimBackend("numba"), config=cfg)
    b = simulate("cfvftc-adc", case=2, duration=1.5, latency=latency,
                 backend=SimBackend("numpy"), config=cfg)
    assert _max_rel_diff(a, b) < 1e-9


def test_delay_split():
    assert delay_split(0.0, 1e-3) == (0, 0.0)
    n, r = delay_split(0.4e-3, 1e-3)
    assert n == 0 and r == pytest.approx(0.4e-3)
    n, r = delay_split(2.5e-3, 1e-3)
    assert n == 2 and r == pytest.approx(0.5e-3)


class _Constant:
    """A stand-in controller that commands 1 V from step 0 on (for the timing check)."""

    T = 1e-3
    n_axes = 1

    def __init__(self):
        self.u = np.ones(1)
        z = np.zeros(1)
        self.x1_hat = self.x2_hat = self.xe1_hat = self.x3_hat = self.xe2_hat = z
        self.omega1 = self.omega2 = z
        self.y_in, self.x3_in, self.x1d_in, self.x1d_dot_in, self.have_y_in, self.have_x3_in = (
            np.zeros(1) for _ in range(6))

    def step_in_place(self):
        return self.u


def test_command_acts_after_the_latency():
    # plant at rest, no disturbance: x3 stays 0 until the first command reaches the valve
    p = PlantParams()
    plant = Plant(p, DisturbanceParams(d1_amplitude=0.0))
    rec = np.zeros((3, 1, NREC))
    zeros = np.zeros(3)
    sensor = pack_sensor(SensorParams(paper_noise=False, position_noise_m=0.0,
                                      pressure_noise_pa=0.0))
    run_loop_python(_Constant(), plant, sensor, np.array([x3_per_pa(p)]),
                    np.zeros((3, NNOISE)), zeros, zeros, 1.6e-3, rec)
    assert rec[0, 0, 2] == 0.0 and rec[1, 0, 2] == 0.0  # t = 0, 1 ms: still no flow
    assert rec[2, 0, 2] > 0.0  # t = 2 ms: the command acted from 1.6 ms
    # the spool (channel xv): still at 0 V at 1 ms, on its way to 1 V at 2 ms (150 Hz lag)
    assert rec[1, 0, R_XV] == 0.0 and 0.0 < rec[2, 0, R_XV] < 0.1


def test_many_axes_share_one_kernel_call():
    ctrl = make_controller("cfvftc-adc", n_axes=64)
    y = np.linspace(-1e-6, 1e-6, 64)
    u = ctrl.step(y, np.zeros(64), np.zeros(64), np.zeros(64))
    assert u.shape == (64,) and np.all(np.diff(u) < 0) and np.max(np.abs(u)) < 10.0
