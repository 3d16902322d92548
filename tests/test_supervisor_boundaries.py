"""The supervisor's budgets and limits at their exact boundaries (what mutation testing
found unpinned): a limit value itself is allowed, one budget's worth is tolerated and one
more trips, the leaky bucket leaks 1 / e2e_leak_cycles a cycle, a Valve_Status fault
within the R pulse's settling is ignored, only ACTIVE makes the spool setpoint live."""

from __future__ import annotations

import pytest

from ehs_rt.runtime.settings import LimitsSettings, SafetySettings
from ehs_rt.runtime.supervisor import ControlWord, Fault, State, Supervisor, Transition, ValveState

T = 1e-3


def _until_active(sv: Supervisor, k0: int) -> int:
    """Healthy cycles from ``k0`` until ACTIVE; returns the next cycle."""
    for k in range(k0, k0 + 300):
        sv.sensors(k, True, True)
        if k % 10 == 0:
            sv.valve_status(k, ValveState.DISABLED if sv.state != State.ACTIVE
                            else ValveState.ACTIVE, 0)
        sv.update(k)
        sv.command(k)
        if sv.state == State.ACTIVE:
            return k + 1
    raise AssertionError(f"never ACTIVE: {sv.state.name}")


def _active(**safety) -> tuple[Supervisor, int]:
    """A supervisor taken to ACTIVE by healthy cycles; returns it and the next cycle."""
    safety = {"ready_cycles": 5, "arm_cycles": 2, **safety}
    sv = Supervisor(SafetySettings(**safety), LimitsSettings(), T)
    return sv, _until_active(sv, 0)


def test_only_active_makes_the_spool_setpoint_live():
    safety = {"ready_cycles": 5, "arm_cycles": 2}
    sv = Supervisor(SafetySettings(**safety), LimitsSettings(), T)
    seen = set()
    for k in range(200):
        sv.sensors(k, True, True)
        if k % 10 == 0:
            sv.valve_status(k, ValveState.DISABLED, 0)
        sv.update(k)
        word, live = sv.command(k)
        seen.add(word)
        assert live == (sv.state == State.ACTIVE), (k, sv.state, word)
        if sv.state == State.ACTIVE:
            break
    # INIT/READY: DISABLED, the R pulse, HOLD while arming; then ACTIVE
    assert seen == {int(ControlWord.DISABLED), int(ControlWord.DISABLED_RESET),
                    int(ControlWord.HOLD), int(ControlWord.ACTIVE)}
    for safe in ("hold", "disabled"):
        sv, k = _active(safe_state=safe)
        assert sv.trip(Fault.ESTOP, k) is True
        word, live = sv.command(k)
        assert live is False
        assert word == int(ControlWord.HOLD if safe == "hold" else ControlWord.DISABLED)


def test_trip_latches_the_first_fault_once():
    sv, k = _active()
    assert sv.trip(Fault.STROKE_LIMIT, k) is True
    assert sv.trip(Fault.PRESSURE_LIMIT, k + 1) is False
    assert (sv.fault, sv.last_fault, sv.fault_cycle, sv.fault_count, sv.arm_left) == \
        (Fault.STROKE_LIMIT, Fault.STROKE_LIMIT, k, 1, 0)


@pytest.mark.parametrize("y, trips", [(-1.2, False), (1.2, False), (-1.2000001, True),
                                      (1.2000001, True)])
def test_the_stroke_limits_themselves_are_allowed(y, trips):
    sv, k = _active()
    sv.check_measurements(k, y, 3.5e6, 3.5e6)
    assert (sv.state == State.FAULT) is trips
    if trips:
        assert sv.fault == Fault.STROKE_LIMIT


@pytest.mark.parametrize("pa, pb, trips", [(10e6, 10e6, False), (10e6 + 1, 0.0, True),
                                           (0.0, 10e6 + 1, True)])
def test_the_pressure_limit_itself_is_allowed(pa, pb, trips):
    sv, k = _active()
    sv.check_measurements(k, 0.0, pa, pb)
    assert (sv.state == State.FAULT) is trips


@pytest.mark.parametrize("which", ["y", "p"])
def test_max_missing_cycles_are_predicted_and_one_more_trips(which):
    sv, k = _active(max_missing=3)
    for i in range(3):
        sv.sensors(k + i, which != "y", which != "p")
        assert sv.state == State.ACTIVE, i
    assert sv.predicted == 3
    sv.sensors(k + 3, which != "y", which != "p")
    assert (sv.state, sv.fault, sv.fault_cycle) == (State.FAULT, Fault.SENSOR_TIMEOUT, k + 3)


def test_ready_after_exactly_ready_cycles_fresh_cycles():
    sv = Supervisor(SafetySettings(ready_cycles=7), LimitsSettings(), T)
    assert sv.fresh == 0 and sv.missing_y > sv.safety.max_missing  # not fresh at start
    sv.valve_status(10, ValveState.DISABLED, 0)  # healthy and past the pulse's settling
    for k in range(11, 17):
        sv.sensors(k, True, True)
        sv.update(k)
        assert sv.state == State.INIT, (k, sv.fresh)
    sv.sensors(17, True, True)
    sv.update(17)
    assert sv.fresh == 7 and sv.state == State.READY


def test_the_reject_bucket_trips_above_the_budget_and_leaks():
    sv, k = _active(e2e_budget=5, e2e_leak_cycles=4)
    sv.rejects(k, 5)
    assert sv.reject_bucket == pytest.approx(5 - 0.25)
    sv.rejects(k + 1, 0)
    sv.rejects(k + 2, 0)
    assert sv.reject_bucket == pytest.approx(5 - 0.75)
    for i in range(3, 30):
        sv.rejects(k + i, 0)
    assert sv.reject_bucket == 0.0  # never below empty
    sv.rejects(k + 30, 5)
    sv.rejects(k + 31, 1)  # 5 - 0.25 + 1 - 0.25 = 5.5 > 5
    assert sv.state == State.FAULT and sv.fault == Fault.E2E_BUDGET
    sv2, k2 = _active(e2e_budget=5, e2e_leak_cycles=4)
    sv2.rejects(k2, 5.25)  # exactly the budget after this cycle's leak
    assert sv2.reject_bucket == pytest.approx(5.0) and sv2.state == State.ACTIVE


def test_overrun_budget_consecutive_overruns_are_tolerated_one_more_trips():
    sv, k = _active(overrun_budget=4)
    sv.overruns(k, 4)
    assert sv.state == State.ACTIVE
    sv.overruns(k + 1, 5)
    assert sv.fault == Fault.OVERRUN_BUDGET


@pytest.mark.parametrize("timeout_s, cycles", [(0.1, 100), (T, 1)])
def test_valve_status_timeout_is_its_seconds_in_cycles(timeout_s, cycles):
    """0.1 s at 1 ms: 100 cycles after the last Valve_Status is still fine, 101 trips;
    a one-period timeout is one cycle."""
    sv, k = _active(valve_status_timeout_s=timeout_s)
    sv.valve_status(k, ValveState.ACTIVE, 0)
    sv.update(k + cycles)
    assert sv.state == State.ACTIVE
    sv.update(k + cycles + 1)
    assert sv.fault == Fault.VALVE_FAULT


def test_a_latched_valve_report_right_after_the_r_pulse_is_ignored():
    """The valve may still show its old latch for 3 cycles after the R pulse; after that a
    fault code or a FAULT_* device state (either alone) trips."""
    sv, k = _active()
    r = sv.reset_cycle
    sv.valve_status(r + 3, ValveState.FAULT_DISABLED, 5)
    assert sv.state == State.ACTIVE
    sv.valve_status(k + 10, ValveState.ACTIVE, 5)  # a code alone
    assert sv.fault == Fault.VALVE_FAULT
    sv, k = _active()
    sv.valve_status(k + 10, ValveState.FAULT_HOLD, 0)  # a state alone
    assert sv.fault == Fault.VALVE_FAULT


def test_ready_stays_ready_through_max_missing_cycles():
    """READY falls back to INIT only when a sensor is missing for more than max_missing."""
    sv = Supervisor(SafetySettings(ready_cycles=3, max_missing=3, auto_start=False),
                    LimitsSettings(), T)
    sv.valve_status(10, ValveState.DISABLED, 0)
    k = 11
    while sv.state != State.READY:
        sv.sensors(k, True, True)
        sv.update(k)
        k += 1
    for i in range(4):  # three missing cycles are within the budget, the fourth is not
        sv.sensors(k + i, False, True)
        sv.update(k + i)
        assert sv.state == (State.READY if i < 3 else State.INIT), i


def test_a_partly_drained_bucket_keeps_its_fraction():
    sv, k = _active(e2e_leak_cycles=4)
    sv.rejects(k, 1)
    assert sv.reject_bucket == pytest.approx(0.75)
    sv.rejects(k + 1, 0)
    assert sv.reject_bucket == pytest.approx(0.5)


def test_the_valve_counts_as_healthy_only_after_the_pulse_settled():
    """A healthy Valve_Status 3 cycles after the R pulse may predate it: READY waits for
    one from the 4th cycle on."""
    sv = Supervisor(SafetySettings(ready_cycles=1), LimitsSettings(), T)
    sv.valve_status(0, ValveState.DISABLED, 0)  # the pulse waits for the valve's first word
    k = 1
    while sv.reset_cycle == 0 and k < 1000:  # the start-up R pulse
        sv.command(k)
        k += 1
    r = sv.reset_cycle
    for c, expect in ((r + 3, State.INIT), (r + 4, State.READY)):
        sv.valve_status(c, ValveState.DISABLED, 0)
        sv.sensors(c, True, True)
        sv.update(c)
        assert sv.state == expect, c - r


def test_a_reset_clears_the_bucket_and_faults_are_counted():
    sv, k = _active(e2e_budget=2)
    sv.rejects(k, 3)
    assert sv.fault == Fault.E2E_BUDGET and sv.reject_bucket > 2
    sv.request_reset()
    assert sv.update(k + 1) == Transition.NONE
    assert (sv.state, sv.reject_bucket, sv.fault) == (State.READY, 0.0, Fault.NONE)
    k = _until_active(sv, k + 2)
    sv.trip(Fault.ESTOP, k)
    assert sv.fault_count == 2 and sv.last_fault == Fault.ESTOP


def test_a_reset_request_outside_fault_is_dropped():
    """A RESET while ACTIVE must not pre-acknowledge the next fault."""
    sv, k = _active()
    sv.request_reset()
    sv.update(k)
    sv.trip(Fault.STROKE_LIMIT, k + 1)
    for i in range(2, 10):
        assert sv.update(k + i) == Transition.NONE
    assert sv.state == State.FAULT


def test_ready_falls_back_to_init_without_going_active():
    sv = Supervisor(SafetySettings(ready_cycles=2, max_missing=0, arm_cycles=3),
                    LimitsSettings(), T)
    sv.valve_status(10, ValveState.DISABLED, 0)
    for k in range(11, 14):
        sv.sensors(k, True, True)
        assert sv.update(k) == Transition.NONE
    assert sv.state == State.READY and sv.arm_left > 0  # arming
    sv.sensors(14, False, True)
    assert sv.update(14) == Transition.NONE
    assert (sv.state, sv.arm_left) == (State.INIT, 0)


def test_without_valve_status_required_the_valve_counts_as_healthy():
    sv = Supervisor(SafetySettings(ready_cycles=2, require_valve_status=False),
                    LimitsSettings(), T)
    for k in range(1, 4):
        sv.sensors(k, True, True)
        sv.update(k)
    assert sv.state == State.READY  # no Valve_Status ever seen


# ---- auto_reset's condition at its edges (_cause_cleared) ---------------------------------
def _latched(**safety) -> tuple[Supervisor, int]:
    """An auto_reset supervisor latched in VALVE_FAULT / COMMAND_WATCHDOG at cycle k, every
    other condition of its reset met: sensors fresh, the valve seen since, no overrun, an
    empty bucket."""
    safety = {"ready_cycles": 5, "auto_reset": True, **safety}
    sv, k = _active(**safety)
    sv.valve_status(k, ValveState.FAULT_DISABLED, 1)  # COMMAND_WATCHDOG
    assert sv.state == State.FAULT
    sv.fresh = sv.safety.ready_cycles
    sv.valve_seen_cycle, sv.valve_code = sv.fault_cycle, 1
    sv._overrun_run, sv.reject_bucket = 0, 0.0
    assert sv._cause_cleared(k)
    return sv, k


def test_auto_reset_waits_for_exactly_ready_cycles_of_fresh_sensors():
    sv, k = _latched()
    sv.fresh = sv.safety.ready_cycles - 1
    assert not sv._cause_cleared(k)


def test_auto_reset_takes_a_valve_status_since_the_fault_within_its_timeout():
    sv, k = _latched()
    timeout = sv._valve_timeout_cycles
    seen = sv.fault_cycle
    assert sv._cause_cleared(seen + timeout)      # exactly the timeout old: still recent
    assert not sv._cause_cleared(seen + timeout + 1)
    sv.valve_seen_cycle = sv.fault_cycle - 1     # recent, resettable, but from before
    assert not sv._cause_cleared(sv.fault_cycle)
    sv.valve_seen_cycle = sv.fault_cycle         # since the fault, but a code for an operator
    sv.valve_code = 3                            # SPOOL_STUCK
    assert not sv._cause_cleared(sv.fault_cycle)


def test_auto_reset_takes_a_bucket_at_exactly_half_the_budget():
    sv, k = _latched()
    sv.reject_bucket = 0.5 * sv.safety.e2e_budget
    assert sv._cause_cleared(k)
    sv.reject_bucket = 0.5 * sv.safety.e2e_budget + 0.01
    assert not sv._cause_cleared(k)
