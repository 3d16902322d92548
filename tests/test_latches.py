"""Latches that mean it (docs/safety.md, "Who may clear what"): no R pulse clears a valve
that reports a fault only an operator may clear; an EStop RESET frame from the bus
clears only what the table allows; a latched fault survives a restart through the run
marker; a burst of rejected frames drains in a bounded time and says how long."""

from __future__ import annotations

import pytest

from ehs_rt.can.cia408 import ValveFaultCode
from ehs_rt.runtime.settings import LimitsSettings, SafetySettings
from ehs_rt.runtime.supervisor import (BUS_RESETTABLE, LIMITS, PLAUSIBILITY, ControlWord,
                                       EStopCommand, Fault, State, Supervisor, ValveState)
from ehs_rt.runtime.unclean import RunMarker, last_run_latch

T = 1e-3


def make(**safety) -> Supervisor:
    safety.setdefault("ready_cycles", 5)
    return Supervisor(SafetySettings(**safety), LimitsSettings(), T)


def cycle(sv: Supervisor, k: int, device: int | None = None, code: int = 0) -> int:
    """One cycle with fresh sensors and, every 10th, a Valve_Status; returns the word."""
    sv.sensors(k, True, True)
    sv.check_measurements(k, 0.0, 3.5e6, 3.5e6)
    if k % 10 == 0:
        if device is None:
            device = ValveState.ACTIVE if sv.state == State.ACTIVE else ValveState.DISABLED
        sv.valve_status(k, device, code)
    sv.rejects(k, 0)
    sv.update(k)
    return sv.command(k)[0]


def until_active(sv: Supervisor, k: int, limit: int = 300) -> int:
    for i in range(k, k + limit):
        cycle(sv, i)
        if sv.state == State.ACTIVE:
            return i + 1
    raise AssertionError(f"not ACTIVE, {sv.state.name}")


# ---- the R pulse and a valve that needs an operator ------------------------------------
@pytest.mark.parametrize("code", [ValveFaultCode.ESTOP, ValveFaultCode.SPOOL_STUCK,
                                  ValveFaultCode.INTERNAL])
def test_a_valve_latched_before_start_up_gets_no_pulse_until_an_operators_reset(code):
    sv = make()
    words = [cycle(sv, k, ValveState.FAULT_DISABLED, code) for k in range(1000)]
    assert ControlWord.DISABLED_RESET not in words  # neither the start-up nor the INIT re-pulse
    assert set(words) == {ControlWord.DISABLED} and sv.state == State.INIT
    assert ValveFaultCode(code).name in sv.valve_wait and "SIGUSR1" in sv.valve_wait
    assert sv.waiting_for() == sv.valve_wait
    sv.request_reset()  # SIGUSR1: the operator's reset claims the valve
    k = 1000
    word = cycle(sv, k, ValveState.FAULT_DISABLED, code)
    while word != ControlWord.DISABLED_RESET:
        k += 1
        word = cycle(sv, k, ValveState.FAULT_DISABLED, code)
        assert k < 1010
    assert until_active(sv, k + 1) > k  # the pulse cleared it: healthy reports, ACTIVE


def test_a_bus_reset_claims_a_valve_in_estop_but_not_a_stuck_spool():
    sv = make()
    for k in range(200):
        cycle(sv, k, ValveState.FAULT_DISABLED, ValveFaultCode.SPOOL_STUCK)
    sv.estop(200, EStopCommand.RESET)
    words = [cycle(sv, k, ValveState.FAULT_DISABLED, ValveFaultCode.SPOOL_STUCK)
             for k in range(200, 400)]
    assert ControlWord.DISABLED_RESET not in words
    assert "SPOOL_STUCK" in sv.reset_refused and "SIGUSR1" in sv.reset_refused
    sv2 = make()
    for k in range(200):
        cycle(sv2, k, ValveState.FAULT_DISABLED, ValveFaultCode.ESTOP)
    sv2.estop(200, EStopCommand.RESET)  # the EStop chain's own RESET
    words = [cycle(sv2, k, ValveState.FAULT_DISABLED, ValveFaultCode.ESTOP)
             for k in range(200, 220)]
    assert ControlWord.DISABLED_RESET in words and not sv2.reset_refused


def test_the_start_up_pulse_waits_for_the_valves_first_report():
    sv = make()
    words = [sv.command(k)[0] for k in range(1, 50)]  # no Valve_Status yet
    assert ControlWord.DISABLED_RESET not in words
    sv.valve_status(50, ValveState.DISABLED, 0)
    assert sv.command(51)[0] == ControlWord.DISABLED_RESET


def test_an_estop_heard_only_by_the_valve_is_not_cleared_by_the_init_re_pulse():
    """The valve latched ESTOP while the controller was in INIT (issue 20: ACTIVE at
    cycle 422 before): the re-pulse every 100 cycles must not claim it."""
    sv = make()
    for k in range(60):
        cycle(sv, k, ValveState.DISABLED, 0)
    words = [cycle(sv, k, ValveState.FAULT_DISABLED, ValveFaultCode.ESTOP)
             for k in range(60, 1000)]
    assert ControlWord.DISABLED_RESET not in words and sv.state != State.ACTIVE


# ---- who may clear what ------------------------------------------------------------------
def _latched(kind: Fault, **safety) -> tuple[Supervisor, int]:
    sv = make(**safety)
    k = until_active(sv, 0)
    sv.trip(kind, k)
    return sv, k + 1


@pytest.mark.parametrize("kind", [f for f in Fault if f != Fault.NONE])
def test_a_bus_reset_clears_exactly_the_table(kind):
    sv, k = _latched(kind)
    sv.estop(k, EStopCommand.RESET)
    sv.update(k)
    cleared = sv.state == State.READY
    assert cleared is (kind in BUS_RESETTABLE), kind.name
    if not cleared:
        assert kind.name in sv.reset_refused and sv.state == State.FAULT
        assert kind.name in sv.waiting_for()
        sv.request_reset()  # an operator's reset (SIGUSR1) clears any of them
        sv.update(k + 1)
        assert sv.state == State.READY and not sv.reset_refused


@pytest.mark.parametrize("kind, bus", [(Fault.SENSOR_TIMEOUT, True), (Fault.ESTOP, True),
                                       (Fault.STROKE_LIMIT, False),
                                       (Fault.POSITION_FROZEN, False)])
def test_the_operators_line_names_the_resets_that_may_clear_the_latch(kind, bus):
    from ehs_rt.runtime.daemon import latch_text

    sv, _ = _latched(kind)
    text = latch_text(sv)
    assert "SIGUSR1" in text
    assert ("EStop RESET frame or SIGUSR1" in text) is bus, text
    assert ("may not clear" in text) is not bus, text


def test_the_table_keeps_limits_and_plausibility_for_an_operator():
    assert not (LIMITS | PLAUSIBILITY) & BUS_RESETTABLE
    assert Fault.ESTOP in BUS_RESETTABLE and Fault.VALVE_FAULT in BUS_RESETTABLE


@pytest.mark.parametrize("kind", sorted(LIMITS))
def test_limits_are_the_buss_to_clear_only_when_configured(kind):
    sv, k = _latched(kind, bus_reset_clears_limits=True)
    sv.estop(k, EStopCommand.RESET)
    sv.update(k)
    assert sv.state == State.READY


def test_a_bus_reset_does_not_clear_a_limit_hidden_behind_an_earlier_fault():
    """A sensor timeout latched first, a stroke limit after it: the limit still counts."""
    sv, k = _latched(Fault.SENSOR_TIMEOUT)
    sv.check_measurements(k, 5.0, 3.5e6, 3.5e6)  # a limit while latched
    sv.estop(k, EStopCommand.RESET)
    sv.update(k)
    assert sv.state == State.FAULT and "STROKE_LIMIT" in sv.reset_refused


def test_a_held_start_after_a_latched_run_obeys_the_table():
    sv = make()
    sv.block_start(Fault.POSITION_FROZEN)
    for k in range(100):
        assert cycle(sv, k) == ControlWord.DISABLED
    sv.estop(100, EStopCommand.RESET)
    for k in range(100, 200):
        assert cycle(sv, k) == ControlWord.DISABLED
    assert sv.start_blocked and "POSITION_FROZEN" in sv.reset_refused
    sv.request_reset()
    assert until_active(sv, 200) > 200


# ---- the run marker keeps a latch ----------------------------------------------------
def test_the_run_marker_records_the_latch_and_carries_it_through_a_held_start(tmp_path):
    path = tmp_path / "running"
    RunMarker(path).latch("STROKE_LIMIT", "latched until reset")
    assert last_run_latch(path) == "STROKE_LIMIT"
    RunMarker(path, "STROKE_LIMIT")  # the next start, held: the line stays
    assert last_run_latch(path) == "STROKE_LIMIT"
    m = RunMarker(path)
    assert last_run_latch(path) is None  # a start without a latch (after a crash)
    m.clear()
    assert not path.exists() and last_run_latch(path) is None
    assert last_run_latch(None) is None


# ---- the reject bucket ---------------------------------------------------------------
def test_a_burst_of_1000_rejects_recovers_within_2_s_of_the_cause_clearing():
    sv = make(auto_reset=True)
    k = until_active(sv, 0)
    sv.rejects(k, 1000)
    assert sv.state == State.FAULT and sv.fault == Fault.E2E_BUDGET
    budget = sv.safety.e2e_budget
    assert sv.reject_bucket <= budget + 1  # capped: the burst's length does not count
    cycle(sv, k + 1)
    msg = sv.waiting_for()
    assert "reject bucket" in msg and "s more" in msg, msg
    seconds = float(msg.split(": ")[-1].split(" s more")[0])
    assert 0.5 < seconds <= 2.0
    start = k + 1
    for i in range(start, start + 2000):
        cycle(sv, i)
        if sv.state == State.ACTIVE:
            break
    assert sv.state == State.ACTIVE, sv.waiting_for()
    assert (i - start) * T <= 2.0
    assert (i - start) * T <= seconds + 0.05  # as long as it said, and the reset path


# ---- over the bus: the loop against scripted nodes whose valve latched ESTOP ----------
@pytest.mark.slow
def test_the_loop_keeps_a_valve_latched_in_estop_disabled_until_an_operators_reset():
    """The valve node reports FAULT_DISABLED / ESTOP from power-on (an EStop heard only by
    it): 300 cycles of start-up and INIT re-pulse time send DISABLED and no R pulse; an
    EStop RESET frame is its own chain's and claims it too, here the operator's SIGUSR1
    path (``request_reset``) does; then the pulse clears it and the loop goes ACTIVE."""
    from ehs_rt.harness.responder import ScriptedRig

    rig = ScriptedRig({"loop": {"time_scale": 3.0, "stats_interval_s": 0},
                       "safety": {"ready_cycles": 5, "max_missing": 50,
                                  "valve_status_timeout_s": 5.0}})
    rig.nodes.valve_fault = int(ValveFaultCode.ESTOP)
    marks: dict[str, int] = {}

    def hook(loop, nodes):
        if loop.cycles == 300:
            marks["reset"] = len(nodes.commands)
            nodes.valve_fault = 0  # the cause is gone, the valve's latch is not
            loop.request_reset()
        if loop.sv.state == State.ACTIVE:
            loop.stop()

    rig.run(max_cycles=1000, hook=hook)
    rig.close()
    words = [c[1] for c in rig.nodes.commands]
    assert "reset" in marks and rig.loop.sv.state == State.ACTIVE
    before = words[:marks["reset"]]
    assert len(before) >= 290 and set(before) == {int(ControlWord.DISABLED)}
    assert int(ControlWord.DISABLED_RESET) in words[marks["reset"]:]
