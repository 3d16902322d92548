"""Loop correctness (no tight wall-clock asserts): absolute deadlines do not drift,
an injected slow step produces counted, skipped overruns and no catch-up burst, the
statistics' percentiles agree with the raw per-cycle samples, and the loop's cycle work
allocates no arrays.

The slow-step, late-answer, spin and allocation tests run on a ``VirtualClock`` with the
scripted nodes served in the loop's thread (``ScriptedRig(synchronous=True)``): a slow
step advances the clock instead of sleeping, so a loaded machine runs the very cycles a
quiet one does. Only the drift and percentile runs (``slow``) are on the real clock."""

from __future__ import annotations

import math
import time
import tracemalloc

import numpy as np
import pytest

from ehs_rt.control import make_controller
from ehs_rt.harness.responder import ScriptedRig
from ehs_rt.runtime.stats import SERIES
from ehs_rt.runtime.supervisor import State
from ehs_rt.timing.clock import VirtualClock, monotonic_ns


class SlowSteps:
    """A real controller whose step takes ``delay_s`` on the listed step numbers: it
    advances ``clock`` (a ``VirtualClock``) that much, or sleeps without one."""

    def __init__(self, delay_s: float, slow_steps: set[int],
                 clock: VirtualClock | None = None) -> None:
        self.inner = make_controller("cfvftc-adc")
        self.delay_s = delay_s
        self.slow_steps = slow_steps
        self.clock = clock
        self.n = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, y0, x3_0, t0=0.0):
        self.inner.reset(y0, x3_0, t0)

    def step_in_place(self):
        self.n += 1
        if self.n in self.slow_steps:
            if self.clock is None:
                time.sleep(self.delay_s)
            else:
                self.clock.advance(round(self.delay_s * 1e9))
        return self.inner.step_in_place()


TS = 5.0          #: time scale of the slow-step rigs (5 ms wall-clock cycles)
P = 1e-3 * TS     #: their wall-clock period [s]


def _slow_step_rig(delay_periods: float, slow_steps: set[int], reference_time: str = "deadline",
                   max_missing: int = 50) -> tuple[ScriptedRig, SlowSteps]:
    """A rig at time scale TS whose controller takes ``delay_periods`` P on the listed
    steps (budgets wide open: the overruns are the point), on a virtual clock with the
    nodes in the loop's thread."""
    clock = VirtualClock()
    ctrl = SlowSteps(delay_periods * P, slow_steps, clock)
    rig = ScriptedRig({"loop": {"time_scale": TS, "stats_interval_s": 0,
                                "reference_time": reference_time},
                       "safety": {"ready_cycles": 5, "max_missing": max_missing,
                                  "valve_status_timeout_s": 100.0, "overrun_budget": 100}},
                      controller=ctrl, clock=clock, synchronous=True)
    return rig, ctrl


@pytest.mark.slow
@pytest.mark.timing
def test_no_drift_over_5_s():
    """Deadlines are t_0 + k P: after 5 s the cycle index is elapsed / P within one cycle,
    and every deadline was either run or counted as missed."""
    rig = ScriptedRig({"loop": {"time_scale": 2.0, "stats_interval_s": 0, "reference_time": "deadline"},
                       "safety": {"max_missing": 1000, "valve_status_timeout_s": 100.0}})
    P_s = rig.settings.loop.wall_period_ns * 1e-9
    res = rig.run(duration_s=5.0 / 2.0)  # 2.5 s of control time = 5 s of wall clock
    t_end = monotonic_ns()
    rig.close()
    loop = rig.loop
    elapsed = (t_end - loop.t0_ns) * 1e-9
    assert 4.9 < elapsed < 5.5
    # the loop stopped at the first deadline past its duration: deadline index = time / P
    assert abs(loop.k_end - elapsed / P_s) <= 1.0
    assert loop.k_end >= 2500 and res.last_cycle < 2500
    # every deadline was either run or counted as missed
    assert res.cycles + res.stats.missed_cycles == loop.k_end


def test_slow_steps_are_counted_and_skipped_without_a_burst():
    slow = {40, 80, 120}
    rig, _ = _slow_step_rig(3.5, slow)
    res = rig.run(max_cycles=260)
    d = rig.close()
    st = res.stats
    assert rig.loop.sv.state == State.ACTIVE
    # each slow step is one overrun that skipped the 3 deadlines its 3.5 P covered (on
    # the virtual clock nothing else is late)
    k = d["k"].astype(int)
    jumps = np.diff(k)
    big = np.flatnonzero(jumps > 1)
    assert st.overruns == len(slow) and list(jumps[big]) == [4] * len(slow)
    # every cycle index is either run or counted as missed
    assert len(k) + st.missed_cycles == rig.loop.k_end
    assert int(np.sum(jumps - 1)) == st.missed_cycles - (rig.loop.k_end - 1 - k[-1])
    # the cycle after each skip waited for its (future) deadline: no catch-up burst, so its
    # wake lateness is far below a period (a burst would start it 1..4 periods late)
    after = big + 1
    assert len(after) >= len(slow)
    assert np.median(d["wake_late_us"][after]) < 0.5 * P * 1e6
    assert st.longest_miss_run >= 3


def test_the_loop_wakes_with_the_configured_spin():
    """[loop] spin_us reaches every deadline sleep of the loop (the knob that trades CPU
    for wake-up precision on hosts with late timer wake-ups)."""
    from ehs_rt.timing import clock

    spins = []

    class Recording(VirtualClock):
        def sleep_until_ns(self, deadline_ns, spin_ns=clock.DEFAULT_SPIN_NS, ts=None):
            spins.append(spin_ns)
            return super().sleep_until_ns(deadline_ns, spin_ns)

    rig = ScriptedRig({"loop": {"time_scale": 2.0, "stats_interval_s": 0, "spin_us": 1234.0},
                       "safety": {"valve_status_timeout_s": 100.0}}, clock=Recording(),
                      synchronous=True)
    res = rig.run(max_cycles=30)
    rig.close()
    assert res.cycles == 30 and len(spins) == 30
    assert set(spins) == {1_234_000}


@pytest.mark.slow
@pytest.mark.timing  # real clock: slow steps sleep, wake-ups are the kernel's
def test_stats_percentiles_agree_with_the_raw_samples():
    rig = ScriptedRig({"loop": {"time_scale": 2.0, "stats_interval_s": 0, "reference_time": "deadline"},
                       "safety": {"max_missing": 1000, "valve_status_timeout_s": 100.0}})
    res = rig.run(max_cycles=1500)
    d = rig.close()
    assert len(d["k"]) == res.stats.cycles
    for name in SERIES:
        h = res.stats.hist[name]
        raw = np.sort(d[name])
        n = raw.size
        assert h.count == n
        assert h.max == pytest.approx(raw[-1], rel=1e-12, abs=1e-9)
        assert h.min == pytest.approx(raw[0], rel=1e-12, abs=1e-9)
        for q in (50.0, 99.0, 99.9):
            exact = raw[max(1, math.ceil(q / 100.0 * n - 1e-9)) - 1]
            got = h.percentile(q)
            # the histogram reports the upper edge of the bin holding the exact sample
            i = h.bin_of(exact)
            edges = h.edges()
            upper = edges[i + 1] if i + 1 < len(edges) else h.max
            assert exact - 1e-9 <= got <= min(upper, h.max) + 1e-9, (name, q, exact, got)


def test_a_cycle_allocates_no_arrays():
    """tracemalloc over 300 ACTIVE cycles: no growth beyond Python's small-object noise."""
    rig = ScriptedRig({"loop": {"time_scale": 2.0, "stats_interval_s": 0, "reference_time": "deadline"},
                       "safety": {"ready_cycles": 5, "max_missing": 1000,
                                  "valve_status_timeout_s": 100.0}},
                      clock=VirtualClock(), synchronous=True)
    snap = {}

    def hook(loop, nodes):
        if loop.sv.state == State.ACTIVE and "start" not in snap and loop.k > 50:
            nodes.commands.clear()
            tracemalloc.start()
            snap["start"] = tracemalloc.take_snapshot()
            snap["k"] = loop.k
        elif "start" in snap and loop.k >= snap["k"] + 300 and "end" not in snap:
            nodes.commands.clear()
            snap["end"] = tracemalloc.take_snapshot()
            tracemalloc.stop()
            loop.stop()

    rig.run(max_cycles=2000, hook=hook)
    rig.close()
    assert "end" in snap
    stats = snap["end"].compare_to(snap["start"], "filename")
    # the loop's own code (the scripted nodes' log and the in-memory recorder's chunks
    # grow by design, in other threads)
    mine = ("runtime/loop.py", "runtime/supervisor.py", "runtime/setpoint.py",
            "ehs_rt/control/", "ehs_rt/can/", "runtime/stats.py", "ehs_rt/timing/")
    ours = [s for s in stats if any(m in str(s.traceback) for m in mine)]
    grown = sum(s.size_diff for s in ours)
    # 300 cycles of one float64 array (1 element, ~100 bytes) each would be 30 kB
    assert grown < 8_000, [str(s) for s in ours[:5]]


def test_late_answers_are_late_frames_not_protection_errors():
    """Answers that arrive after the window (a slow node), also across skipped deadlines,
    are counted as late and predicted over; the E2E reject count stays 0."""
    rig, _ = _slow_step_rig(2.5, {30, 60, 90}, max_missing=1000)
    marks = {}

    def hook(loop, nodes):
        if loop.sv.state == State.ACTIVE and "slow" not in marks:
            marks["slow"] = loop.k
            nodes.answer_delay_s = 0.6 * P  # past the 0.4 P window
    rig.run(max_cycles=200, hook=hook)
    d = rig.close()
    assert rig.loop.stats.overruns >= 3
    assert rig.loop.sampling.late_frames > 50
    assert rig.validator.rejected_total == 0
    assert rig.loop.sv.state == State.ACTIVE
    late = d["k"] > marks["slow"] + 2
    assert d["have_y"][late].mean() < 0.5  # the cycles predicted over the late answers


@pytest.mark.parametrize("reference_time", ["deadline", "cycle"])
def test_skipped_deadlines_keep_the_controller_on_the_plants_time(reference_time):
    """A plant on the wall clock (reference_time = "deadline") moved on during skipped
    deadlines: the loop runs one prediction-only step for each, so the controller's
    schedule time counts deadlines since ACTIVE, and the command it keeps as the previous
    one is the last one sent (the predicted ones never went out). A lockstep plant
    ("cycle") advances one period per SYNC: no prediction steps there."""
    rig, ctrl = _slow_step_rig(2.5, {30, 60, 90}, reference_time)
    res = rig.run(max_cycles=150)
    d = rig.close()
    loop = rig.loop
    assert loop.sv.state == State.ACTIVE
    active = d["state"] == int(State.ACTIVE)
    k = d["k"].astype(int)
    missed_active = int(np.sum(np.diff(k[active]) - 1))
    assert missed_active >= 6  # each slow step skipped 2-3 deadlines
    n_active = int(active.sum())
    T = loop.T
    if reference_time == "deadline":
        assert loop.phase.skip_predicted == missed_active
        # one step per deadline since ACTIVE, run or skipped
        assert ctrl.inner.t == pytest.approx((k[-1] - k[active][0] + 1) * T, abs=1e-9)
    else:
        assert loop.phase.skip_predicted == 0
        assert ctrl.inner.t == pytest.approx(n_active * T, abs=1e-9)
    assert res.stats.missed_cycles >= missed_active
    # a prediction-only step: no innovation, time advances, and the previous command the
    # controller keeps is the one sent last (the computed ones never went out)
    # (the observers hold their last innovation through a step without a sample; zeroed
    # here, so the step is the pure prediction: a late sample under load left a large one)
    from ehs_rt.control.state import S_E3O, S_EY

    ctrl.inner.state[0, S_EY] = ctrl.inner.state[0, S_E3O] = 0.0
    t_before, u_sent = ctrl.inner.t, loop.valve.u
    x1h_before, x2h_before = float(ctrl.inner.x1_hat[0]), float(ctrl.inner.x2_hat[0])
    v = loop.valve
    loop.phase.predict(loop.k + 1, 3, loop.cycles, loop.t0_ns + (loop.k + 1) * loop.P, loop.P,
                       (v.u, v.u_before, v.t_cmd_ns))
    assert ctrl.inner.t == pytest.approx(t_before + 3 * T, abs=1e-12)
    assert ctrl.inner.u[0] == u_sent
    # the position estimate moved by prediction (x2^ integrated over 3 T), not onto a
    # measurement: the step lies within 3 T times the x2^ it started and ended with
    x2h_after = float(ctrl.inner.x2_hat[0])
    assert float(ctrl.inner.x1_hat[0]) - x1h_before == pytest.approx(
        1.5 * T * (x2h_before + x2h_after), abs=1.5 * T * abs(x2h_after - x2h_before) + 1e-7)


def test_the_timing_columns_are_the_clock_readings_of_their_steps():
    """On the injected clock (every reading 1 us later, the n-th wake-up ``late(n)``
    late) each timing column is an exact difference of two readings of its own step:
    whole microseconds, SYNC-to-command = receive wait + compute, the cycle longer than
    SYNC-to-command, and the wake-up lateness exactly the clock's. A scale or a sign
    slipped into any of them breaks the equalities."""
    import numpy as np

    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
    from ehs_rt.timing.clock import VirtualClock

    def late(n: int) -> int:
        return 250_000 if n % 7 == 0 else 0

    res = run_loopback(0.3, LoopbackOptions(mode="lockstep", synchronous=True, config={},
                                            clock=VirtualClock(lateness_ns=late)))
    d = res.data
    wake, rx, comp, s2c, cyc = (d[c] for c in ("wake_late_us", "rx_wait_us", "compute_us",
                                               "s2c_us", "cycle_us"))
    n = np.arange(1, len(wake) + 1)
    assert len(wake) == 300
    assert np.array_equal(wake, np.where(n % 7 == 0, 250.0, 0.0))
    for col in (rx, comp, s2c, cyc):
        assert np.array_equal(col, np.round(col)) and np.all(col >= 1.0)
    assert np.array_equal(s2c, rx + comp)
    assert np.all(cyc > s2c)
    # the statistics take the same samples: the histogram's maximum is the column's
    assert res.stats.hist["wake_late_us"].max == pytest.approx(250.0, abs=0.5)
