"""Host stalls through the whole loop, on the injected virtual clock (deterministic):
lockstep rides any stall, a real-time stall past the valve's watchdog is a fault that
names it, ``[safety] auto_reset`` brings the loop back bumplessly within the documented
cycles, at most ``auto_reset_per_minute`` times.

The clock is :class:`ehs_rt.timing.clock.VirtualClock` handed to the loop (no module is
patched): every reading costs 1 us, every wake-up lands 0-150 us after its deadline, and
a test's ``on_cycle`` hook advances it to stall the process after a given cycle.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.runtime.daemon import summary_text
from ehs_rt.runtime.supervisor import State
from ehs_rt.timing.clock import VirtualClock

#: documented bound (docs/daemon.md, "auto_reset"): ACTIVE again at most this many cycles
#: after the fault once its cause has cleared: the R-bit pulse, the next Valve_Status (10
#: cycles at 1 kHz), _PULSE_SETTLE, arm_cycles of HOLD
RECOVERY_CYCLES = 20
#: the largest command step allowed at re-activation [V]
BUMP_V = 0.5
STALL_NS = 21_300_000  # a 21.3 ms freeze, as this VM's hypervisor does now and then


def _run(duration: float, stalls: dict[int, int], mode: str = "realtime", **safety):
    """Run with the virtual clock; ``stalls``: {cycles run: ns} to stall after that cycle."""
    clock = VirtualClock(lateness_ns=lambda n: (n * 7919) % 150_000)

    def hook(loop, emulator):
        ns = stalls.get(loop.cycles)
        if ns:
            clock.advance(ns)

    lines: list[str] = []
    res = run_loopback(duration, LoopbackOptions(
        mode=mode, synchronous=True, clock=clock, on_cycle=hook,
        config={"safety": safety} if safety else None, progress=lines.append))
    return res, lines


def _activations(res) -> np.ndarray:
    """Row indices of the first ACTIVE cycle of each closed-loop stretch."""
    active = res.data["state"] == int(State.ACTIVE)
    return np.flatnonzero(active[1:] & ~active[:-1]) + 1


def test_lockstep_rides_a_300_deadline_stall_identically():
    """A lockstep plant advances one period per SYNC: a 300-deadline stall of the loop is
    no time for it. Every timeout counts cycles run, so no fault, and the run is the
    same, cycle for cycle, as one without the stall. (Counting deadlines, the supervisor
    took the 300 ms without a Valve_Status as VALVE_FAULT.)"""
    quiet, _ = _run(3.0, {}, mode="lockstep")
    res, _ = _run(3.0, {1500: 300 * 1_000_000}, mode="lockstep")
    d = res.summary
    assert d["faults"] == 0 and d["state"] == "ACTIVE", (d["last_fault"], d["fault_events"])
    assert d["missed_cycles"] == 300 and d["cycles"] == 3000
    e_quiet = quiet.data["x1"] - quiet.data["x1d"]
    e_stall = res.data["x1"] - res.data["x1d"]
    assert np.array_equal(e_quiet, e_stall)
    assert d["rms_after_3s"] == quiet.summary["rms_after_3s"] or d["rms"] == quiet.summary["rms"]
    (stall,) = d["stalls"]
    assert stall["skipped"] == 300 and 300.0 <= stall["length_ms"] < 302.0
    assert stall["t_s"] == pytest.approx(1.499)  # control time of the cycle before it


def test_only_a_plant_on_the_wall_clock_blames_faults_on_stalls():
    """The loop hands its run log the blame window with a plant on the wall clock and none
    with a lockstep one (whose faults cannot follow from a stall of this process)."""
    seen = {}

    def hook(loop, emulator):
        seen.setdefault("blame", loop.log.blame_cycles)

    for mode, blame in (("lockstep", None), ("realtime", 100)):
        seen.clear()
        run_loopback(0.05, LoopbackOptions(mode=mode, synchronous=True,
                                           clock=VirtualClock(), on_cycle=hook))
        assert seen["blame"] == blame, mode


def test_a_stall_past_the_watchdog_is_a_fault_that_names_it():
    """auto_reset off (ehs-rt run's default): a 21.3 ms stall in real time trips the
    valve's 10 ms command watchdog; the fault latches and every report names the stall."""
    res, lines = _run(3.0, {2000: STALL_NS})
    d = res.summary
    assert d["state"] == "FAULT" and d["faults"] == 1
    (ev,) = d["fault_events"]
    text = ("VALVE_FAULT / COMMAND_WATCHDOG after a 22.0 ms stall of this process at "
            "t = 1.999 s (the valve's watchdog is 10 ms)")
    assert ev["text"] == text and ev["recovered"] is None
    assert ev["stall"] == {"t_s": 1.999, "length_ms": pytest.approx(22.0, abs=0.1),
                           "skipped": 21}
    assert d["stalls"] == [ev["stall"]] and d["latched_because"] == "auto_reset is off"
    table = re.sub(r" +", " ", summary_text(d))  # the table's columns as single spaces
    assert f" fault 1 {text}; latched (auto_reset is off)\n" in table
    assert " stalls > 5 ms 1 (longest 22.0 ms at t = 1.999 s, 21 deadlines skipped)\n" in table
    assert any(line.startswith(f"FAULT {text} at cycle ") for line in lines), lines
    assert ("warning: a 22.0 ms stall of this process at t = 1.999 s, longer than the "
            "valve's 10 ms command watchdog (21 deadlines skipped)") in lines, lines
    assert json.loads(json.dumps(d))["stalls"] == d["stalls"]  # JSON-able as written


def test_a_stall_just_before_the_end_is_still_named(monkeypatch):
    """The reporter looks at the loop every 50 ms of wall clock, and a 3 s run on the
    virtual clock takes ~0.15 s: a loaded machine could end the run before its next look
    after the stall (the stall's warning was then lost, the fault's line not). Here it never
    looks during the run: what the stop flushes must still carry the warning."""
    from ehs_rt.runtime.daemon import Reporter

    monkeypatch.setattr(Reporter, "poll_s", 60.0)
    res, lines = _run(3.0, {2000: STALL_NS})
    assert res.summary["state"] == "FAULT"
    assert any(line.startswith("FAULT VALVE_FAULT / COMMAND_WATCHDOG after a 22.0 ms stall")
               for line in lines), lines
    assert ("warning: a 22.0 ms stall of this process at t = 1.999 s, longer than the "
            "valve's 10 ms command watchdog (21 deadlines skipped)") in lines, lines


@pytest.mark.parametrize("at", [2000, 3500, 4700], ids=["rising", "falling", "fast"])
def test_auto_reset_recovers_bumplessly_within_the_documented_cycles(at):
    """auto_reset on: the watchdog fault is reset once the valve reports again, and the
    loop is ACTIVE again within RECOVERY_CYCLES; the first command after the return is
    the held one to within BUMP_V (the axis coasted on its oil column meanwhile, at up to
    0.7 m/s), nothing saturates after it and the trajectory goes on where it was."""
    res, lines = _run(6.0, {at: STALL_NS}, auto_reset=True)
    d = res.summary
    assert d["state"] == "ACTIVE" and d["faults"] == 1, d["fault_events"]
    (rec,) = d["recoveries"]
    assert rec["cycles"] <= RECOVERY_CYCLES
    assert d["fault_events"][0]["recovered"] == {"t_s": rec["t_s"], "cycles": rec["cycles"]}
    first, again = _activations(res)
    u = res.data["u"]
    assert abs(u[again] - u[again - 1]) <= BUMP_V, (u[again - 1], u[again])
    assert np.max(np.abs(u[again:again + 200])) < 9.9  # no saturation after the return
    # the reference goes on in the run's time (no restart at 0): its velocity is the
    # trajectory's, not the start's 0
    assert abs(res.data["x1d_dot"][again]) > 0.1
    e1 = (res.data["x1"] - res.data["x1d"])[again:]
    # the valve closed at its watchdog's deadline, 10 ms into the stall: at 0.7 m/s
    # ("fast") the return starts ~0.2 mm off, and rejoins within 0.4 s
    assert np.max(np.abs(e1[:400])) < 2.5e-4 and np.max(np.abs(e1[400:])) < 2e-5
    assert any(line.startswith("recovered from VALVE_FAULT / COMMAND_WATCHDOG after a "
                               "22.0 ms stall") for line in lines), lines


def test_more_faults_in_a_minute_than_allowed_stay_latched():
    """auto_reset_per_minute = 3: stalls at 1, 2, 3 and 4 s: three recoveries, the fourth
    fault stays latched and says why."""
    res, lines = _run(5.0, {1000: STALL_NS, 2000: STALL_NS, 3000: STALL_NS, 4000: STALL_NS},
                      auto_reset=True, auto_reset_per_minute=3)
    d = res.summary
    assert d["state"] == "FAULT" and d["faults"] == 4
    assert len(d["recoveries"]) == 3
    assert [ev["recovered"] is None for ev in d["fault_events"]] == [False] * 3 + [True]
    assert d["latched_because"] == "3 automatic resets in the last 60 s"
    assert any("FAULT stays latched: 3 automatic resets in the last 60 s" in line
               for line in lines), lines


def test_healthy_overruns_are_in_the_statistics_line_not_warnings():
    """Every 97th cycle overruns by 2.5 periods (no budget at risk): no warning line, the
    overruns are counted in the once-a-second line."""
    clock = VirtualClock(lateness_ns=lambda n: (n * 7919) % 150_000)

    def hook(loop, emulator):
        if loop.k % 97 == 0:
            clock.advance(2_500_000)

    lines: list[str] = []
    res = run_loopback(3.0, LoopbackOptions(
        synchronous=True, clock=clock, on_cycle=hook,
        config={"loop": {"stats_interval_s": 0.001}}, progress=lines.append))
    assert res.summary["overruns"] >= 25 and res.summary["faults"] == 0
    assert not [line for line in lines if line.startswith("warning")], lines
    stats = [line for line in lines if line.startswith("ACTIVE | cycles")]
    assert stats and " overruns " in stats[-1] and " | stalls 0 | " in stats[-1]


def test_a_run_of_overruns_at_half_the_budget_is_a_warning():
    clock = VirtualClock()

    def hook(loop, emulator):
        if 1000 <= loop.cycles < 1006:  # six cycles in a row end past the next deadline
            clock.advance(1_500_000)

    lines: list[str] = []
    res = run_loopback(2.0, LoopbackOptions(synchronous=True, clock=clock, on_cycle=hook,
                                            progress=lines.append))
    assert res.loop.overrun_risks == 1 and res.summary["faults"] == 0
    assert any(line.startswith("warning: 5 overruns in a row (OVERRUN_BUDGET after 10")
               for line in lines), lines


def test_stalls_estimated_from_a_recording_match_the_loops_table():
    from ehs_rt.runtime.events import stalls_from_recording

    res, _ = _run(3.0, {1000: STALL_NS, 2200: 7_000_000})
    est = stalls_from_recording(res.data)
    assert [s["skipped"] for s in est] == [s["skipped"] for s in res.summary["stalls"]]
    for a, b in zip(est, res.summary["stalls"]):
        # the loop's table is in whole microseconds; the estimate's lag term (the change
        # of wake lateness + SYNC-to-command, here up to 0.16 ms) is in it
        assert a["t_s"] == pytest.approx(b["t_s"]) and a["length_ms"] == pytest.approx(
            b["length_ms"], abs=1e-3)
    # without the timing columns: whole periods only
    bare = stalls_from_recording({"k": res.data["k"], "t": res.data["t"]})
    assert [round(s["length_ms"], 9) for s in bare] == [22.0, 8.0]


def test_stalls_from_a_recording_take_the_period_from_consecutive_rows():
    """T is the median ``t`` step of rows one deadline apart (rows across a skip and a
    repeated ``t`` do not count); a gap of exactly the threshold is no stall; a recording
    with one consecutive pair has its T, one without any has no stalls."""
    from ehs_rt.runtime.events import stalls_from_recording

    def est(k, t, threshold_ms=250.0):
        return stalls_from_recording({"k": np.array(k), "t": np.array(t)}, threshold_ms)

    # a plant on the wall clock: t jumps with k (T = 0.125 s: exact in binary)
    k = [0, 1, 3, 7, 11, 12, 13, 14]
    t = [0.0, 0.125, 0.375, 0.875, 1.375, 1.5, 1.5, 1.5]
    # steps in k: 1 (0.125 s), 2 (a skip), 4, 4, 1 (0.125 s), 1, 1 (t repeated: no step)
    want = [{"t_s": 0.375, "length_ms": 500.0, "skipped": 3},
            {"t_s": 0.875, "length_ms": 500.0, "skipped": 3}]
    assert est(k, t) == want
    # one timing column without the other: no lag term
    assert stalls_from_recording({"k": np.array(k), "t": np.array(t),
                                  "wake_late_us": np.arange(8.0) * 1e3}, 250.0) == want
    # exactly the threshold (2 T = 250 ms) is no stall; 3 T is
    assert est([0, 1, 3], [0.0, 0.125, 0.375]) == []
    assert est([0, 1, 4], [0.0, 0.125, 0.5]) == [{"t_s": 0.125, "length_ms": 375.0,
                                                  "skipped": 2}]
    assert est([0, 5], [0.0, 0.625]) == []  # no consecutive rows: no period to go by
    assert est([0], [0.0]) == [] and stalls_from_recording({"k": np.array([0, 9])}) == []


def test_a_fault_names_the_longest_recent_stall_not_a_shorter_later_one():
    from ehs_rt.runtime.events import StallTable

    table = StallTable(5.0, capacity=4)
    table.add(1.000, 12.0, 11, cycle=1000)   # trips a 10 ms watchdog
    table.add(1.005, 6.0, 5, cycle=1006)     # a shorter one before the valve reports
    assert table.blamed(1010, 100).length_ms == 12.0
    assert table.blamed(1200, 100) is None    # too long after either
    for i in range(5):                        # full: the shortest kept gives way
        table.add(2.0 + i, 7.0 + i, 6, cycle=2000 + 10 * i)
    assert sorted(s.length_ms for s in table.stalls()) == [9.0, 10.0, 11.0, 12.0]
    assert table.total == 7 and table.last.length_ms == 11.0
    # a second fault after the first (detected at 1010) is not blamed on the first's stall
    two = StallTable(5.0, capacity=4)
    two.add(1.000, 12.0, 11, cycle=1000)
    two.add(1.030, 11.0, 10, cycle=1030)
    assert two.blamed(1040, 100, after=1010).length_ms == 11.0
    assert two.blamed(1040, 100).length_ms == 12.0  # without it: the longest


@pytest.mark.parametrize("stalls", [{1500: 3_000_000}, {1500: 6_000_000},
                                    {k: 4_000_000 for k in range(500, 2900, 23)}],
                         ids=["one 3 ms", "one 6 ms", "4 ms every 23 cycles"])
def test_stalls_shorter_than_the_watchdog_are_ridden_through_on_the_real_valve(stalls):
    """The default 150 Hz spool and its valve-aware controller: the skipped deadlines are
    held periods (the spool estimate moves under the command the valve holds) and step 4
    corrects at most spool_authority from alpha3, so the returns are no kick into a limit
    cycle or the valve's spool monitor (SPOOL_STUCK)."""
    res, _ = _run(3.0, stalls)
    assert res.summary["faults"] == 0 and res.summary["state"] == "ACTIVE", \
        res.summary["fault_events"]
    assert res.summary["rms"] < 2e-5


def test_a_second_fault_names_its_own_stall():
    """A 22 ms stall, the recovery, then a 15 ms one soon after: each watchdog fault names
    the stall that tripped it (the first is the longest in the second's window too)."""
    res, lines = _run(3.0, {1000: STALL_NS, 1060: 15_000_000}, auto_reset=True)
    events = res.summary["fault_events"]
    assert len(events) == 2, events
    first, second = (e["stall"]["length_ms"] for e in events)
    assert first == pytest.approx(22.0, abs=0.5) and 14.5 <= second <= 17.0, events
