"""Real time: the samples reach the controller on its t_k grid whatever the wake-up
lateness, and a skipped deadline or a lost sample does not kick the command.

The shipped gains turn 0.05 um of white position noise into ~0.5 V of command noise
(docs/control.md, "Sensor noise"), so these are what keeps the real-time demo smooth on a
busy machine: before them a 60 us jitter of the sample instant rang the command by volts
and the valve's spool monitor latched SPOOL_STUCK. All on the injected virtual clock
(deterministic); the in-process emulator samples at the instant the SYNC carries.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.control import make_controller
from ehs_rt.control.state import S_E3O, S_EY, S_X1H, S_YM
from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.physics.valve import ValveParams
from ehs_rt.runtime.samples import RecentSamples
from ehs_rt.runtime.supervisor import State
from ehs_rt.timing.clock import VirtualClock


def test_recent_samples_interpolate_a_line_and_a_parabola_exactly():
    def f(t):
        return 0.3 + 0.4 * t - 5.0 * t * t

    ts = [0, 1_000_030, 2_000_410]  # ns, uneven like late wake-ups
    three, two = RecentSamples(3), RecentSamples(2)
    assert not three.within(2, 3)  # nothing yet
    for k, t in enumerate(ts):
        three.push(f(t * 1e-9), t, k)
        two.push(0.1 + 2.0 * t * 1e-9, t, k)
    assert three.within(2, 3) and not three.within(4, 3)
    at = 1_400_000
    assert three.at(at) == pytest.approx(f(at * 1e-9), abs=1e-15)
    assert two.at(at) == pytest.approx(0.1 + 2.0 * at * 1e-9, abs=1e-15)
    assert three.at(ts[2]) == pytest.approx(f(ts[2] * 1e-9), abs=1e-15)
    assert two.values == [0.1 + 2.0 * t * 1e-9 for t in ts[1:]]  # the oldest dropped out


def _du(clock, duration=2.0, on_cycle=None):
    res = run_loopback(duration, LoopbackOptions(synchronous=True, mode="realtime", config={},
                                                 clock=clock, on_cycle=on_cycle))
    d = res.data
    active = d["state"] == int(State.ACTIVE)
    return res, np.diff(d["u"]), active[1:] & active[:-1], d


def test_jittered_sample_instants_give_no_command_noise():
    """Wake-ups 0-600 us late (exponential, mean 60 us): du rms as on time (~0.03 V, the
    sensors' quantisation); carried to t_k with the velocity estimate it was ~0.6 V, with
    a second clock read for the sample ~3 V and SPOOL_STUCK."""
    rng = np.random.default_rng(3)
    late = VirtualClock(lateness_ns=lambda n: int(min(rng.exponential(60_000), 600_000)))
    res, du, ok, d = _du(late)
    assert res.summary["state"] == "ACTIVE" and res.summary["faults"] == 0
    after = ok & (d["t"][1:] > 0.5)
    rms_late = float(np.sqrt(np.mean(du[after] ** 2)))
    res0, du0, ok0, d0 = _du(VirtualClock())
    rms_on_time = float(np.sqrt(np.mean(du0[ok0 & (d0["t"][1:] > 0.5)] ** 2)))
    assert rms_late <= max(2.0 * rms_on_time, 0.06), (rms_late, rms_on_time)


@pytest.mark.parametrize("stall_us, limit_v", [(3000, 0.4), (6000, 1.5)])
def test_a_skipped_deadline_does_not_kick_the_command(stall_us, limit_v):
    """A 3 ms (6 ms) stall of the loop: the largest command step in the 50 cycles after it
    is <= 0.4 V (1.5 V); predicting without the last innovation it was 2.9 V (7 V)."""
    clock = VirtualClock()
    at = 1000

    def hook(loop, emulator):
        if loop.k == at:
            clock.advance(stall_us * 1000)

    res, du, ok, d = _du(clock, 1.3, hook)
    assert res.summary["state"] == "ACTIVE" and res.summary["skip_predicted"] >= stall_us // 1000 - 1
    i = int(np.searchsorted(d["k"], at))
    assert np.max(np.abs(du[i - 20:i])) < 0.15  # smooth before
    assert np.max(np.abs(du[i:i + 50])) <= limit_v, np.max(np.abs(du[i:i + 50]))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_lost_sample_keeps_the_law_position_continuous(backend):
    """Without a sample the law sees x1^ + the last innovation (not x1^ alone: a step of
    that innovation), and the observer goes on with it."""
    ctrl = make_controller("cfvftc-adc", n_axes=1, backend=backend, valve=ValveParams())
    ctrl.reset(np.array([0.0]), np.array([0.0]))
    v = 0.3  # m/s ramp, +-0.1 um of alternating sensor noise: the innovations are not 0
    for k in range(400):
        t = k * 1e-3
        ctrl.step(np.array([v * t + 1e-7 * (-1) ** k]), np.array([0.0]), np.array([v * t]),
                  np.array([v]))
    s = ctrl.state
    ey, e3o = float(s[0, S_EY]), float(s[0, S_E3O])
    assert abs(ey) > 1e-8  # an innovation to hold
    x1h = float(s[0, S_X1H])
    ctrl.step(np.array([1.0]), np.array([99.0]), np.array([v * 0.4]), np.array([v]),
              np.array([False]), np.array([False]))  # inputs not read (finite: numpy path)
    assert float(s[0, S_EY]) == ey and float(s[0, S_E3O]) == e3o  # held
    assert float(s[0, S_YM]) == pytest.approx(x1h + ey, abs=1e-15)
    assert abs(float(s[0, S_YM]) - v * 0.4) < 3e-7  # where the axis is, to the noise
