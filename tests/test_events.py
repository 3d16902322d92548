"""The run's events as the summary, the JSON and the operator's lines carry them
(``ehs_rt.runtime.events``): a stall, a fault named with the stall it follows, a recovery,
and which stall a fault is blamed on at the edges of its window. Pure objects: no loop,
no clock (the loop's use of them is ``tests/test_recovery.py``'s)."""

from __future__ import annotations

from ehs_rt.runtime.events import FaultEvent, Recovery, RunLog, Stall, StallTable


def test_a_fault_and_its_recovery_as_the_json_and_the_lines_carry_them():
    stall = Stall(4.31234567, 21.34567, 21, 4312)
    assert stall.as_dict() == {"t_s": 4.312346, "length_ms": 21.346, "skipped": 21}
    watchdog = FaultEvent(4.33456789, 4340, 4333, "VALVE_FAULT", "COMMAND_WATCHDOG", stall,
                          0.01)
    text = ("VALVE_FAULT / COMMAND_WATCHDOG after a 21.3 ms stall of this process at "
            "t = 4.312 s (the valve's watchdog is 10 ms)")
    assert watchdog.text() == text
    assert watchdog.as_dict() == {"t_s": 4.334568, "k": 4340, "fault": "VALVE_FAULT",
                                  "valve_fault_code": "COMMAND_WATCHDOG",
                                  "stall": stall.as_dict(), "text": text}
    back = Recovery(4.35123456, watchdog, 14)
    assert back.as_dict() == {"t_s": 4.351235, "fault": "VALVE_FAULT",
                              "valve_fault_code": "COMMAND_WATCHDOG", "stall": stall.as_dict(),
                              "cycles": 14,
                              "text": f"{text}: ACTIVE again at t = 4.351 s, 14 cycles after "
                                      "the fault"}
    # no valve code, no stall: the fault and its time alone
    alone = FaultEvent(2.5, 2500, 2500, "SENSOR_TIMEOUT", "NONE", None, 0.01)
    assert alone.text() == "SENSOR_TIMEOUT at t = 2.500 s"
    assert alone.as_dict()["stall"] is None
    assert Recovery(2.6, alone, 100).as_dict()["stall"] is None
    # another valve code after a stall: no watchdog clause; the watchdog's without a
    # known watchdog time: none either
    stuck = FaultEvent(1.0, 1000, 1000, "VALVE_FAULT", "SPOOL_STUCK", stall, 0.01)
    assert stuck.text() == ("VALVE_FAULT / SPOOL_STUCK after a 21.3 ms stall of this "
                            "process at t = 4.312 s")
    unknown = FaultEvent(1.0, 1000, 1000, "VALVE_FAULT", "COMMAND_WATCHDOG", stall, None)
    assert unknown.text().endswith("at t = 4.312 s")


def _table(*stalls: tuple[float, float, int], capacity: int = 8) -> StallTable:
    """A table of (t_s, length_ms, cycle) stalls, added in order (skipped = length)."""
    table = StallTable(5.0, capacity=capacity)
    for t_s, length_ms, cycle in stalls:
        table.add(t_s, length_ms, int(length_ms), cycle)
    return table


def test_the_blamed_stall_at_the_edges_of_its_window():
    """A fault in cycle c, window w, after the previous fault's cycle a: a stall that
    ended in [max(c - w, a + 1), c] is a candidate, the longest wins (a tie: the most
    recent), the one returned is the stall itself."""
    # the longest of three in the window, not the first nor the last
    table = _table((1.000, 6.0, 1000), (1.003, 12.0, 1003), (1.006, 7.0, 1006))
    assert table.blamed(1010, 100) == Stall(1.003, 12.0, 12, 1003)
    # ended exactly at the fault's cycle, exactly at the window's start: blamed
    assert _table((1.0, 9.0, 1010), (2.0, 6.0, 2000)).blamed(1010, 100).cycle == 1010
    assert _table((1.0, 9.0, 910), (2.0, 6.0, 2000)).blamed(1010, 100).cycle == 910
    assert _table((1.0, 9.0, 909), (2.0, 6.0, 2000)).blamed(1010, 100) is None
    # after the previous fault's cycle: its next cycle counts, its own does not
    assert _table((1.0, 9.0, 951), (2.0, 6.0, 2000)).blamed(1010, 100, after=950).cycle == 951
    assert _table((1.0, 9.0, 950), (2.0, 6.0, 2000)).blamed(1010, 100, after=950) is None
    # the most recent stall, later than the fault: not blamed, an earlier one is
    assert _table((1.0, 12.0, 1000), (1.2, 8.0, 1200)).blamed(1010, 100).cycle == 1000
    # the most recent stall is blamed even when the full table did not keep it
    small = _table((0.01, 12.0, 10), (0.5, 6.0, 500), capacity=1)
    assert small.n == 1 and small.blamed(510, 100) == Stall(0.5, 6.0, 6, 500)
    # ... at the edges of the window too
    assert _table((0.01, 12.0, 10), (0.5, 6.0, 510), capacity=1).blamed(510, 100).cycle == 510
    assert _table((0.01, 12.0, 10), (0.5, 6.0, 410), capacity=1).blamed(510, 100).cycle == 410
    # a tie between the one kept and the most recent (not kept): the most recent
    tie = _table((1.0, 12.0, 100), (2.0, 12.0, 105), capacity=1)
    assert tie.blamed(110, 100) == Stall(2.0, 12.0, 12, 105)


def test_a_run_log_blames_each_fault_on_its_own_stall():
    log = RunLog(_table((0.0, 9.0, 0)), blame_cycles=100, valve_watchdog_s=0.01)
    log.fault(0.005, 7, 5, "VALVE_FAULT", "COMMAND_WATCHDOG")  # the stall ended in cycle 0
    first = log.faults[0]
    assert (first.k, first.cycle, first.stall) == (7, 5, Stall(0.0, 9.0, 9, 0))
    assert first.valve_watchdog_s == 0.01
    log.fault(0.05, 52, 50, "VALVE_FAULT", "COMMAND_WATCHDOG")  # no new stall since
    assert log.faults[1].stall is None
    log.recovered(0.07, 64)
    assert log.recoveries[0].cycles == 14 and log.recoveries[0].fault is log.faults[1]


def test_with_a_lockstep_plant_no_fault_names_a_stall():
    """blame_cycles None (a lockstep plant: a stall of this process is no time for it): a
    fault just after a stall does not name it, and its text says nothing of one; the stall
    is still listed."""
    table = _table((0.0, 9.0, 0))
    log = RunLog(table, blame_cycles=None, valve_watchdog_s=0.01)
    log.fault(0.005, 7, 5, "SENSOR_TIMEOUT", "")
    assert log.faults[0].stall is None and "stall" not in log.faults[0].text()
    assert table.total == 1 and table.stalls() == [Stall(0.0, 9.0, 9, 0)]
