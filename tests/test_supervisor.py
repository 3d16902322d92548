"""The safety supervisor as a pure state machine: transitions, every fault kind, the safe
command in the cycle of detection, latching until reset, the DBC's enum values."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from ehs_rt.runtime.settings import LimitsSettings, SafetySettings
from ehs_rt.runtime.supervisor import (
    ControlWord,
    EStopCommand,
    Fault,
    State,
    Supervisor,
    ValveState,
)

DBC = Path(__file__).resolve().parents[1] / "dbc" / "ehs.dbc"
T = 1e-3


def make(**safety) -> Supervisor:
    safety.setdefault("ready_cycles", 5)
    safety.setdefault("arm_cycles", 2)
    return Supervisor(SafetySettings(**safety), LimitsSettings(), T)


def healthy_cycle(sv: Supervisor, k: int, y: float = 0.0, pa: float = 3.5e6) -> tuple[int, bool]:
    """One cycle with both sensors fresh and, every 10th cycle, a healthy Valve_Status."""
    sv.sensors(k, True, True)
    sv.check_measurements(k, y, pa, pa)
    if k % 10 == 0:
        sv.valve_status(k, ValveState.DISABLED if sv.state != State.ACTIVE else ValveState.ACTIVE, 0)
    sv.rejects(k, 0)
    went_active = sv.update(k)
    if went_active:
        assert sv.state == State.ACTIVE
    sv.check_step(k, True)
    return sv.command(k)


def run_to_active(sv: Supervisor, start: int = 0, limit: int = 200) -> int:
    for k in range(start, start + limit):
        healthy_cycle(sv, k)
        if sv.state == State.ACTIVE:
            return k
    raise AssertionError(f"never went ACTIVE, state {sv.state.name}")


def test_enums_match_the_dbc_value_tables():
    db = cantools.database.load_file(str(DBC), strict=True)

    def table(msg, sig):
        return {str(v): int(k) for k, v in db.get_message_by_name(msg).get_signal_by_name(sig).choices.items()}

    assert table("Controller_Status", "State") == {s.name: s.value for s in State}
    assert table("Controller_Status", "FaultCode") == {f.name: f.value for f in Fault}
    assert table("Valve_Command", "ControlWord") == {c.name: c.value for c in ControlWord}
    assert table("Valve_Status", "DeviceState") == {v.name: v.value for v in ValveState}
    assert table("EStop", "Command") == {e.name: e.value for e in EStopCommand}


def test_start_up_sequence_init_ready_hold_active_with_reset_pulse():
    sv = make()
    words = []
    states = []
    for k in range(60):
        word, live = healthy_cycle(sv, k)
        words.append(word)
        states.append(sv.state)
        if sv.state == State.ACTIVE:
            assert live
            break
    assert states[0] == State.INIT
    assert State.READY in states and states[-1] == State.ACTIVE
    # the valve is claimed: DISABLED, one R-bit pulse, DISABLED ...
    assert words[0] == ControlWord.DISABLED
    assert words[1] == ControlWord.DISABLED_RESET
    assert words.count(ControlWord.DISABLED_RESET) == 1
    # ... then HOLD for arm_cycles, then ACTIVE (CiA 408 order D -> H -> M)
    assert words[-3:] == [ControlWord.HOLD, ControlWord.HOLD, ControlWord.ACTIVE]
    assert all(w in (ControlWord.DISABLED, ControlWord.DISABLED_RESET) for w in words[:-3])


def test_ready_needs_a_healthy_valve_status():
    sv = make()
    for k in range(50):
        sv.sensors(k, True, True)
        sv.update(k)
        sv.command(k)
    assert sv.state == State.INIT  # sensors fresh but no Valve_Status
    sv.valve_status(50, ValveState.DISABLED, 0)
    sv.sensors(50, True, True)
    sv.update(50)
    assert sv.state == State.READY


def test_manual_start_waits_for_request():
    sv = make(auto_start=False)
    for k in range(100):
        healthy_cycle(sv, k)
    assert sv.state == State.READY
    sv.request_start()
    k = run_to_active(sv, 100)
    assert k <= 100 + 3


def test_missing_samples_are_predicted_then_sensor_timeout():
    sv = make(max_missing=3)
    k = run_to_active(sv) + 1
    for i in range(3):  # three missing cycles: predicted, no fault
        sv.sensors(k + i, False, True)
        sv.update(k + i)
        assert sv.state == State.ACTIVE
    assert sv.predicted == 3
    sv.sensors(k + 3, False, True)  # the fourth: fault, safe command in the same cycle
    sv.update(k + 3)
    assert sv.state == State.FAULT and sv.fault == Fault.SENSOR_TIMEOUT
    assert sv.command(k + 3) == (ControlWord.HOLD, False)


def test_an_intermittent_sample_resets_the_missing_count():
    sv = make(max_missing=2)
    k = run_to_active(sv) + 1
    for i in range(40):
        sv.sensors(k + i, i % 3 != 0, True)  # every third missing
        sv.update(k + i)
    assert sv.state == State.ACTIVE


def _trip(kind: str, sv: Supervisor, k: int) -> None:
    if kind == "SENSOR_TIMEOUT":
        for _ in range(sv.safety.max_missing + 1):
            sv.sensors(k, True, False)
    elif kind == "E2E_BUDGET":
        sv.rejects(k, sv.safety.e2e_budget + 1)
    elif kind == "STROKE_LIMIT":
        sv.check_measurements(k, sv.limits.stroke_max + 1e-3, 3.5e6, 3.5e6)
    elif kind == "PRESSURE_LIMIT":
        sv.check_measurements(k, 0.0, 3.5e6, sv.limits.pressure_max + 1.0)
    elif kind == "VALVE_FAULT":
        sv.valve_status(k, ValveState.FAULT_DISABLED, 1)
    elif kind == "OVERRUN_BUDGET":
        sv.overruns(k, sv.safety.overrun_budget + 1)
    elif kind == "NON_FINITE":
        sv.check_step(k, False)
    elif kind == "SETPOINT_TIMEOUT":
        sv.setpoint_timeout(k)
    elif kind == "ESTOP":
        sv.estop(k, EStopCommand.STOP)
    elif kind == "POSITION_FROZEN":  # the same value while the reference moves
        for _ in range(sv.safety.frozen_position_cycles + 1):
            sv.check_position(k, 0.1, 0.1, 0.0, 0.1, 0.05)
    elif kind == "POSITION_INNOVATION":  # 1 mm a cycle while the observer says still
        for i in range(sv.safety.plausibility_settle_cycles + 2):
            sv.check_position(k, 1e-3 * i, 1e-3 * i, 0.0, 1e-3 * i, 0.0)
    elif kind == "FOLLOWING_ERROR":
        sv.check_position(k, 0.0, 0.0, 0.0, sv.safety.following_error_max * 1.01, 0.0)
    elif kind == "PRESSURE_FROZEN":
        for _ in range(sv.safety.frozen_pressure_cycles + 1):
            sv.check_pressure(k, 3.6e6, 3.4e6, 7e6, 0.05, 0.05)
    elif kind == "PRESSURE_IMPLAUSIBLE":  # all zero
        sv.check_pressure(k, 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        raise AssertionError(kind)


FAULT_KINDS = [f.name for f in Fault if f != Fault.NONE]


@pytest.mark.parametrize("kind", FAULT_KINDS)
@pytest.mark.parametrize("safe_state", ["hold", "disabled"])
def test_every_fault_latches_with_the_safe_command_until_reset(kind, safe_state):
    sv = make(safe_state=safe_state)
    k = run_to_active(sv) + 1
    _trip(kind, sv, k)
    assert sv.state == State.FAULT and sv.fault == Fault[kind]
    assert sv.fault_cycle == k
    safe = ControlWord.HOLD if safe_state == "hold" else ControlWord.DISABLED
    assert sv.command(k) == (safe, False)  # same cycle as the detection
    # latched: healthy cycles do not clear it, a second fault does not replace it
    for i in range(1, 100):
        word, live = healthy_cycle(sv, k + i)
        assert (word, live) == (safe, False)
        assert sv.state == State.FAULT and sv.fault == Fault[kind]
    sv.estop(k + 100, EStopCommand.STOP)
    assert sv.fault == Fault[kind]
    # reset -> READY, R-bit pulse, then (auto start) ACTIVE again
    sv.request_reset()
    sv.update(k + 101)
    assert sv.state == State.READY and sv.fault == Fault.NONE
    assert sv.last_fault == Fault[kind]
    assert sv.command(k + 101)[0] == ControlWord.DISABLED_RESET
    run_to_active(sv, k + 102)
    assert sv.fault_count == 1


def test_reset_request_outside_fault_is_ignored():
    sv = make()
    k = run_to_active(sv) + 1
    sv.request_reset()
    sv.update(k)
    _trip("NON_FINITE", sv, k + 1)
    sv.update(k + 2)
    assert sv.state == State.FAULT  # the stale request did not clear the new fault


def test_estop_in_init_latches_and_reset_by_estop_frame():
    sv = make()
    sv.estop(0, EStopCommand.STOP)
    assert sv.state == State.FAULT and sv.fault == Fault.ESTOP
    sv.estop(1, EStopCommand.RESET)
    sv.update(1)
    assert sv.state == State.READY


def test_e2e_bucket_leaks():
    sv = make(e2e_budget=5, e2e_leak_cycles=10)
    k = run_to_active(sv) + 1
    for i in range(500):  # one reject every 20 cycles: leaks faster than it fills
        sv.rejects(k + i, 1 if i % 20 == 0 else 0)
    assert sv.state == State.ACTIVE
    sv.rejects(k + 500, 6)
    assert sv.fault == Fault.E2E_BUDGET


def test_valve_status_silence_in_active_is_a_valve_fault():
    sv = make(valve_status_timeout_s=0.02)
    k = run_to_active(sv) + 1
    for i in range(25):
        sv.sensors(k + i, True, True)
        sv.update(k + i)
    assert sv.state == State.FAULT and sv.fault == Fault.VALVE_FAULT


def test_stale_sensors_in_ready_drop_back_to_init_without_fault():
    sv = make(auto_start=False, max_missing=1)
    for k in range(50):
        healthy_cycle(sv, k)
    assert sv.state == State.READY
    for k in range(50, 53):
        sv.sensors(k, False, True)
        sv.update(k)
    assert sv.state == State.INIT and sv.fault == Fault.NONE


def test_init_reclaims_a_valve_that_latched_before_the_loop_closed():
    sv = make()
    pulses = []
    for k in range(400):
        sv.sensors(k, True, True)
        if k % 10 == 0:  # the valve's watchdog tripped before we ever went READY
            sv.valve_status(k, ValveState.FAULT_DISABLED if k < 250 else ValveState.DISABLED,
                            1 if k < 250 else 0)
        sv.update(k)
        word, _ = sv.command(k)
        if word == ControlWord.DISABLED_RESET:
            pulses.append(k)
        if k < 250:
            assert sv.state == State.INIT
    assert len(pulses) >= 3 and all(b - a >= 100 for a, b in zip(pulses, pulses[1:]))
    assert sv.state == State.ACTIVE and sv.fault_count == 0


@pytest.mark.parametrize("reset_by", ["sigusr1", "estop"])
def test_after_an_unclean_exit_the_valve_stays_disabled_until_a_reset(reset_by):
    sv = make()  # auto_start = true
    sv.block_start()
    for k in range(500):  # sensors fresh, valve healthy: READY, but never further
        word, live = healthy_cycle(sv, k)
        assert word == ControlWord.DISABLED and not live, (k, word)  # not even the R pulse
        assert sv.state in (State.INIT, State.READY)
    assert sv.state == State.READY and sv.start_blocked
    if reset_by == "estop":
        sv.estop(500, EStopCommand.RESET)
    else:
        sv.request_reset()
    words = [healthy_cycle(sv, k)[0] for k in range(500, 530)]
    # the valve is claimed as at a normal start: the R pulse first, then HOLD, ACTIVE
    assert words[0] == ControlWord.DISABLED_RESET
    assert ControlWord.HOLD in words and sv.state == State.ACTIVE and not sv.start_blocked
    assert words.index(ControlWord.HOLD) > 3  # a healthy Valve_Status after the pulse first


def test_a_blocked_start_does_not_reclaim_a_latched_valve_by_itself():
    sv = make()
    sv.block_start()
    for k in range(400):  # the valve's watchdog tripped when the last run died
        sv.sensors(k, True, True)
        if k % 10 == 0:
            sv.valve_status(k, ValveState.FAULT_DISABLED, 1)
        sv.update(k)
        assert sv.command(k) == (int(ControlWord.DISABLED), False)
    assert sv.state == State.INIT and sv.valve_code == 1  # the fault stays visible
    sv.request_reset()
    sv.update(400)
    assert sv.command(400)[0] == ControlWord.DISABLED_RESET


def test_a_fault_reset_also_lifts_the_start_block():
    sv = make()
    sv.block_start()
    sv.estop(3, EStopCommand.STOP)
    sv.update(3)
    sv.request_reset()
    sv.update(4)
    assert sv.state == State.READY and not sv.start_blocked
    assert run_to_active(sv, 5) < 60
