"""The plausibility monitors (docs/safety.md): each one alone, on the values it judges;
then the value faults the emulator injects (frames with a valid CRC and counter) caught
in their bound over the lockstep rig, and no alarm on a healthy axis with the real
sensor's noise (the robustness grid's corners, both paper cases, the offline runs)."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.runtime import plausibility as pl
from ehs_rt.runtime.settings import SafetySettings

T = 1e-3


def monitors(**safety) -> pl.Plausibility:
    return pl.Plausibility(SafetySettings(**safety), T)


def feed(p: pl.Plausibility, ys, x2=0.0, x1d=None, x1d_dot=0.1, k0=0) -> list[str]:
    """The position monitors over the samples ``ys`` (one per cycle)."""
    out = []
    for i, y in enumerate(ys):
        out.append(p.position(k0 + i, y, y, x2, y if x1d is None else x1d, x1d_dot))
    return out


# ---- each monitor alone ----------------------------------------------------------------
def test_a_frozen_position_trips_after_its_repeats_only_while_the_axis_must_move():
    p = monitors()
    n = SafetySettings().frozen_position_cycles
    got = feed(p, [0.1] * (n + 1))
    assert got[:n] == [""] * n and got[n] == pl.POSITION_FROZEN
    still = monitors()  # the same samples with the reference and the observer at rest
    assert set(feed(still, [0.1] * 50, x2=0.0, x1d_dot=0.0)) == {""}
    moving_obs = monitors()  # the observer alone says it moves: frozen too
    assert feed(moving_obs, [0.1] * (n + 1), x2=0.05, x1d_dot=0.0)[n] == pl.POSITION_FROZEN


def test_a_changing_position_never_counts_as_frozen():
    p = monitors()
    ys = 0.1 + 1e-8 * np.arange(200)  # one LSB a cycle: slow, but it changes
    assert set(feed(p, ys, x2=1e-5, x1d_dot=0.1)) == {""}


def test_an_innovation_jump_trips_in_its_cycle_after_the_settling():
    s = SafetySettings()
    p = monitors()
    v = 0.2
    ys = list(v * T * np.arange(20))
    ys[10] += 1e-3  # a 1 mm step of the conditioner
    got = feed(p, ys, x2=v, x1d_dot=v)
    assert got.index(pl.POSITION_INNOVATION) == 10
    # just below the bound passes, above trips; the bound: innovation_max, half the
    # acceleration allowed over one period, the velocity times the sample jitter allowed
    bound = s.innovation_max + s.acceleration_max * T * T + v * s.sample_jitter
    for step, expect in ((0.95 * bound, ""), (1.05 * bound, pl.POSITION_INNOVATION)):
        q = monitors()
        ys = list(v * T * np.arange(20))
        ys[10] += step
        assert feed(q, ys, x2=v, x1d_dot=v)[10] == expect, step


def test_the_innovation_bound_grows_with_the_sample_window_only_past_the_jitter():
    """A node that samples somewhere in the window after its SYNC (an emulator thread a
    loaded machine starves) puts the line up to 2 v w off: the bound takes the larger of
    sample_jitter and twice the longest window of the three samples; a window within half
    the jitter changes nothing (a real rig's sensors answer in a fraction of it)."""
    s = SafetySettings()
    v, w = 0.2, 1.5e-3
    bound_w = s.innovation_max + s.acceleration_max * T * T + v * 2.0 * w
    for window, step, expect in ((w, 0.95 * bound_w, ""),
                                 (w, 1.05 * bound_w, pl.POSITION_INNOVATION),
                                 (0.0, 0.95 * bound_w, pl.POSITION_INNOVATION),
                                 (0.4 * s.sample_jitter, 0.95 * bound_w, pl.POSITION_INNOVATION)):
        p = monitors()
        ys = list(v * T * np.arange(20))
        ys[10] += step
        got = [p.position(k, y, y, v, y, v, window) for k, y in enumerate(ys)]
        assert got[10] == expect, (window, step)


def test_the_innovation_is_not_judged_right_after_active():
    p = monitors()
    settle = SafetySettings().plausibility_settle_cycles
    ys = [0.0, 5e-3] + [5e-3] * 3  # a seeding transient in the first cycles
    assert feed(p, ys[:settle], x2=0.0, x1d_dot=0.0) == [""] * settle


def test_the_innovation_bound_grows_over_a_gap_of_samples():
    """After 20 cycles without a sample the axis may have accelerated: a/2 dt^2 more."""
    s = SafetySettings()
    dt = 20 * T
    off = s.innovation_max + 0.4 * s.acceleration_max * dt * dt  # inside the grown bound
    p = monitors()
    feed(p, [0.0] * 10, x1d_dot=0.0)
    assert p.position(29, off, off, 0.0, off, 0.0) == ""
    q = monitors()
    feed(q, [0.0] * 10, x1d_dot=0.0)
    assert q.position(10, off, off, 0.0, off, 0.0) == pl.POSITION_INNOVATION  # no gap


def test_the_drift_mean_trips_only_when_configured():
    """A drift that bends (1 um a cycle off the straight line, every cycle): far inside
    the one-cycle bound, its mean over the window is what a drift_max sees."""
    ys = list(0.5e-6 * np.arange(60) ** 2)
    assert set(feed(monitors(), ys, x2=0.0, x1d_dot=0.0)) == {""}  # default: off
    got = feed(monitors(drift_max=0.5e-6, drift_window_cycles=10), ys, x2=0.0, x1d_dot=0.0)
    assert got.index(pl.POSITION_INNOVATION) == 10  # a full window of innovations


def test_the_following_error_limit():
    lim = SafetySettings().following_error_max
    assert monitors().position(0, 0.0, 0.0, 0.0, 0.99 * lim, 0.0) == ""
    assert monitors().position(0, 0.0, 0.0, 0.0, -1.01 * lim, 0.0) == pl.FOLLOWING_ERROR
    assert monitors(following_error_max=0.0).position(0, 0.0, 0.0, 0.0, 1.0, 0.0) == ""


def test_a_frozen_pressure_trips_after_its_repeats_while_moving():
    n = SafetySettings().frozen_pressure_cycles
    p = monitors()
    got = [p.pressure(4e6, 3e6, 7e6, 0.1, 0.1) for _ in range(n + 1)]
    assert got[:n] == [""] * n and got[n] == pl.PRESSURE_FROZEN
    q = monitors()  # one channel alive is not frozen
    assert {q.pressure(4e6 + 500.0 * (i % 2), 3e6, 7e6, 0.1, 0.1) for i in range(3 * n)} == {""}
    r = monitors()  # at rest a steady load pressure is no evidence
    assert {r.pressure(4e6, 3e6, 7e6, 0.0, 0.0) for _ in range(3 * n)} == {""}


@pytest.mark.parametrize("pa, pb, ps, bad", [
    (0.0, 0.0, 0.0, True),            # an all-zero reading
    (3.5e6, 3.5e6, 3.4e6, True),      # supply below the minimum
    (9.0e6, 1.0e6, 7.0e6, True),      # a chamber far above the supply
    (8.4e6, 0.0, 7.0e6, False),       # within the margin (a load-induced peak)
    (7.0e6, 0.0, 7.0e6, False),
])
def test_implausible_pressures(pa, pb, ps, bad):
    got = monitors().pressure(pa, pb, ps, 0.0, 0.0)
    assert got == (pl.PRESSURE_IMPLAUSIBLE if bad else "")


def test_every_monitor_can_be_turned_off():
    p = monitors(plausibility=False)
    assert set(feed(p, [0.1] * 50)) == {""}
    assert p.pressure(0.0, 0.0, 0.0, 0.1, 0.1) == ""


def test_the_monitors_fault_names_are_the_supervisors_and_the_dbcs():
    from ehs_rt.runtime.supervisor import BUS_RESETTABLE, PLAUSIBILITY, Fault

    names = {pl.POSITION_FROZEN, pl.POSITION_INNOVATION, pl.FOLLOWING_ERROR,
             pl.PRESSURE_FROZEN, pl.PRESSURE_IMPLAUSIBLE}
    assert {f.name for f in PLAUSIBILITY} == names
    assert not PLAUSIBILITY & BUS_RESETTABLE  # only an operator at the axis clears them
    assert all(Fault[n] for n in names)
