"""``[safety] auto_reset`` in the pure supervisor: off, a fault stays latched (today's
behaviour, ``ehs-rt run``'s default); on, a resettable fault is reset once its cause has
cleared and the loop goes READY -> HOLD -> ACTIVE; at most ``auto_reset_per_minute`` in
any 60 s of control time; ESTOP, the stroke and pressure limits, NON_FINITE and a valve
fault code that needs an operator never auto-reset, also when they come while another
fault is latched."""

from __future__ import annotations

import pytest

from ehs_rt.runtime.settings import LimitsSettings, SafetySettings
from ehs_rt.runtime.supervisor import (AUTO_RESETTABLE, ControlWord, EStopCommand, Fault,
                                       State, Supervisor, ValveState)

T = 1e-3
WATCHDOG = 1  # Valve_Status.FaultCode COMMAND_WATCHDOG
SPOOL_STUCK = 3


def make(**safety) -> Supervisor:
    safety.setdefault("ready_cycles", 5)
    safety.setdefault("auto_reset", True)
    return Supervisor(SafetySettings(**safety), LimitsSettings(), T)


def cycle(sv: Supervisor, k: int, *, sensors: bool = True, valve_code: int = 0,
          y: float = 0.0, consecutive_overruns: int = 0) -> int:
    """One cycle; every 10th a Valve_Status (a latched code with a FAULT device state).
    Returns the control word."""
    sv.sensors(k, sensors, sensors)
    sv.check_measurements(k, y, 3.5e6, 3.5e6)
    if k % 10 == 0:
        device = ValveState.FAULT_DISABLED if valve_code else (
            ValveState.ACTIVE if sv.state == State.ACTIVE else ValveState.DISABLED)
        sv.valve_status(k, device, valve_code)
    sv.rejects(k, 0)
    sv.overruns(k, consecutive_overruns)
    sv.update(k)
    sv.check_step(k, True)
    return sv.command(k)[0]


def to_active(sv: Supervisor, k0: int = 0) -> int:
    for k in range(k0, k0 + 300):
        cycle(sv, k)
        if sv.state == State.ACTIVE:
            return k + 1
    raise AssertionError(sv.state)


def test_off_a_cleared_valve_fault_stays_latched():
    sv = make(auto_reset=False)
    k = to_active(sv)
    sv.valve_status(k, ValveState.FAULT_DISABLED, WATCHDOG)
    assert sv.state == State.FAULT
    for i in range(1, 2000):  # the cause clears: the valve is healthy again
        cycle(sv, k + i)
    assert sv.state == State.FAULT and sv.fault == Fault.VALVE_FAULT and sv.auto_resets == 0


def test_on_a_watchdog_fault_is_reset_once_the_valve_reports_and_returns_through_hold():
    sv = make()
    k = to_active(sv)
    sv.valve_status(k, ValveState.FAULT_DISABLED, WATCHDOG)
    assert sv.state == State.FAULT
    words = [sv.command(k)[0]]
    for i in range(1, 200):  # the valve latched its watchdog; it reports so until the pulse
        code = WATCHDOG if not words.count(ControlWord.DISABLED_RESET) else 0
        words.append(cycle(sv, k + i, valve_code=code))
        if sv.state == State.ACTIVE and sv.auto_resets:
            break
    assert sv.auto_resets == 1 and sv.state == State.ACTIVE and sv.fault_count == 1
    # FAULT's safe command, then the R-bit pulse, DISABLED, HOLD for arm_cycles, ACTIVE
    assert words[0] == ControlWord.HOLD
    pulse = words.index(ControlWord.DISABLED_RESET)
    assert words[-3:] == [ControlWord.HOLD, ControlWord.HOLD, ControlWord.ACTIVE]
    assert set(words[pulse + 1:-3]) == {ControlWord.DISABLED}
    assert len(words) <= 20  # docs/daemon.md: within 20 cycles at 1 kHz


def test_on_a_sensor_timeout_waits_for_fresh_samples():
    sv = make(max_missing=2)
    k = to_active(sv)
    for i in range(300):  # the LVDT stays silent: never reset
        cycle(sv, k + i, sensors=False)
    assert sv.state == State.FAULT and sv.fault == Fault.SENSOR_TIMEOUT
    k += 300
    for i in range(100):
        cycle(sv, k + i)
        if sv.state == State.ACTIVE:
            break
    assert sv.state == State.ACTIVE and sv.auto_resets == 1
    assert i >= sv.safety.ready_cycles  # fresh for ready_cycles first


def test_on_an_overrun_fault_waits_for_the_overruns_to_stop():
    sv = make(overrun_budget=3)
    k = to_active(sv)
    for i in range(100):
        cycle(sv, k + i, consecutive_overruns=4 + i)
    assert sv.state == State.FAULT and sv.fault == Fault.OVERRUN_BUDGET
    k += 100
    for i in range(40):
        cycle(sv, k + i)
    assert sv.state == State.ACTIVE and sv.auto_resets == 1


def test_on_an_e2e_fault_waits_for_the_bucket_to_drain_to_half_its_budget():
    """The reject bucket trips E2E_BUDGET above its budget (20) and leaks one frame per
    e2e_leak_cycles (100); the reset waits until it is at half the budget (10) or less:
    ~1100 cycles here, not the ~100 it takes to fall back under the budget itself."""
    sv = make(e2e_budget=20, e2e_leak_cycles=100)
    k = to_active(sv)
    sv.rejects(k, 21)
    assert sv.state == State.FAULT and sv.fault == Fault.E2E_BUDGET
    for i in range(1, 2000):
        cycle(sv, k + i)
        if sv.state != State.FAULT:
            break
    assert sv.state != State.FAULT and sv.auto_resets == 1
    assert sv.reject_bucket <= 10.0
    assert 1090 <= i <= 1100 + 20, i  # leak to 10 (~1099 cycles), then the reset's own


def test_more_than_the_limit_in_a_minute_stays_latched_until_an_operator():
    sv = make(auto_reset_per_minute=2)
    k = to_active(sv)
    for _ in range(3):  # three watchdog faults, 5 s apart
        sv.valve_status(k, ValveState.FAULT_DISABLED, WATCHDOG)
        assert sv.state == State.FAULT
        for i in range(5000):
            cycle(sv, k + i)
        k += 5000
    assert sv.auto_resets == 2 and sv.state == State.FAULT
    assert sv.keep_latched == "2 automatic resets in the last 60 s"
    for i in range(70_000):  # a minute later it is still latched: it waits for an operator
        cycle(sv, k + i)
    assert sv.state == State.FAULT
    sv.request_reset()
    k += 70_000
    k = to_active(sv, k)
    assert sv.keep_latched == ""
    sv.valve_status(k, ValveState.FAULT_DISABLED, WATCHDOG)  # the window has passed
    for i in range(40):
        cycle(sv, k + i)
    assert sv.state == State.ACTIVE and sv.auto_resets == 3


def _trip(kind: str, sv: Supervisor, k: int) -> None:
    if kind == "ESTOP":
        sv.estop(k, EStopCommand.STOP)
    elif kind == "STROKE_LIMIT":
        sv.check_measurements(k, sv.limits.stroke_max + 1e-3, 3.5e6, 3.5e6)
    elif kind == "PRESSURE_LIMIT":
        sv.check_measurements(k, 0.0, 3.5e6, sv.limits.pressure_max + 1.0)
    elif kind == "NON_FINITE":
        sv.check_step(k, False)
    elif kind == "SETPOINT_TIMEOUT":
        sv.setpoint_timeout(k)
    elif kind == "SPOOL_STUCK":
        sv.valve_status(k, ValveState.FAULT_DISABLED, SPOOL_STUCK)
    else:
        raise AssertionError(kind)


NEVER = ["ESTOP", "STROKE_LIMIT", "PRESSURE_LIMIT", "NON_FINITE", "SETPOINT_TIMEOUT",
         "SPOOL_STUCK"]


@pytest.mark.parametrize("kind", NEVER)
def test_never_auto_reset(kind):
    assert set(AUTO_RESETTABLE) == {Fault.SENSOR_TIMEOUT, Fault.E2E_BUDGET, Fault.VALVE_FAULT,
                                    Fault.OVERRUN_BUDGET}
    sv = make()
    k = to_active(sv)
    _trip(kind, sv, k)
    assert sv.state == State.FAULT
    for i in range(1, 3000):  # everything healthy again (the valve included)
        cycle(sv, k + i)
    assert sv.state == State.FAULT and sv.auto_resets == 0
    assert sv.keep_latched, kind


@pytest.mark.parametrize("kind", ["ESTOP", "STROKE_LIMIT", "SPOOL_STUCK"])
def test_a_hard_fault_during_a_resettable_latch_keeps_it(kind):
    """An EStop, a limit or a valve code that needs an operator arriving while a watchdog
    fault is latched (the first fault's code is kept) still forbids the automatic reset."""
    sv = make()
    k = to_active(sv)
    sv.valve_status(k, ValveState.FAULT_DISABLED, WATCHDOG)
    _trip(kind, sv, k + 1)
    assert sv.fault == Fault.VALVE_FAULT
    for i in range(2, 3000):
        cycle(sv, k + i)
    assert sv.state == State.FAULT and sv.auto_resets == 0


def test_an_operator_reset_is_still_the_way_out_of_a_hard_fault():
    sv = make()
    k = to_active(sv)
    sv.estop(k, EStopCommand.STOP)
    sv.estop(k + 1, EStopCommand.RESET)
    k = to_active(sv, k + 1)
    assert sv.state == State.ACTIVE and sv.keep_latched == "" and sv.auto_resets == 0
