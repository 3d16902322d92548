"""CiA 408 device state machine of the emulated valve: every allowed and refused transition."""

import itertools

import pytest

from firmware_sim.dsm import CW_R, DeviceState as S, FaultCode, ValveDSM, requested_state

HEALTHY = (S.INIT, S.DISABLED, S.HOLD, S.ACTIVE)
# the DBC's named control words (VAL_ 544 ControlWord) and the state each requests
NAMED_WORDS = {0: S.INIT, 1: S.DISABLED, 3: S.HOLD, 7: S.ACTIVE,
               9: S.DISABLED, 11: S.HOLD, 15: S.ACTIVE}


def dsm_in(state: S, fault: FaultCode = FaultCode.COMMAND_WATCHDOG) -> ValveDSM:
    """A DSM driven into ``state`` by the control word / a fault, as the valve would be."""
    d = ValveDSM()
    if state in HEALTHY:
        d.command({S.INIT: 0, S.DISABLED: 1, S.HOLD: 3, S.ACTIVE: 7}[state])
    elif state == S.FAULT_HOLD:
        d.command(7)
        d.fault(fault, hold=True)
    else:
        d.command(7)
        d.fault(fault, hold=False)
    assert d.state == state
    return d


def test_requested_state_follows_d_h_m_bits():
    for cw, want in NAMED_WORDS.items():
        assert requested_state(cw) == want, cw
    # H or M without D request nothing (INIT); M without H is not ACTIVE
    assert requested_state(0b0110) == S.INIT
    assert requested_state(0b0101) == S.DISABLED


@pytest.mark.parametrize("start,cw", list(itertools.product(HEALTHY, range(16))))
def test_healthy_states_take_the_requested_state(start, cw):
    """Healthy: every transition between present and requested state is processed at once
    (INIT -> DISABLED -> HOLD -> ACTIVE in one frame, and all the way down again)."""
    d = dsm_in(start)
    d._last_r = bool(cw & CW_R)  # no R edge: R is an event that only matters in a fault
    assert d.command(cw) == requested_state(cw)
    assert d.fault_code == FaultCode.NONE


@pytest.mark.parametrize("fault_state", [S.FAULT_HOLD, S.FAULT_DISABLED])
@pytest.mark.parametrize("cw", [w for w in range(16) if not w & CW_R])
def test_fault_is_latched_against_every_control_word_without_reset(fault_state, cw):
    d = dsm_in(fault_state)
    d.command(cw)
    if fault_state == S.FAULT_HOLD and requested_state(cw) <= S.DISABLED:
        assert d.state == S.FAULT_DISABLED  # lowering is allowed (TR15), raising never
    else:
        assert d.state == fault_state
    assert d.fault_code == FaultCode.COMMAND_WATCHDOG


@pytest.mark.parametrize("fault_state", [S.FAULT_HOLD, S.FAULT_DISABLED])
@pytest.mark.parametrize("cw", [w | CW_R for w in (0, 1, 3, 7)])
def test_rising_r_edge_resets_to_the_requested_state(fault_state, cw):
    d = dsm_in(fault_state)
    d.command(cw & ~CW_R)  # R low first (FAULT_HOLD may drop to FAULT_DISABLED)
    d.command(cw)
    assert d.state == requested_state(cw)
    assert d.fault_code == FaultCode.NONE


def test_r_held_high_is_not_an_edge():
    d = ValveDSM()
    d.command(15)  # R rises while healthy: no effect besides ACTIVE
    assert d.state == S.ACTIVE
    d.fault(FaultCode.COMMAND_WATCHDOG)
    d.command(15)  # R still high: no edge -> refused
    assert d.state == S.FAULT_DISABLED
    d.command(7)
    d.command(15)  # 0 -> 1: reset
    assert d.state == S.ACTIVE


@pytest.mark.parametrize("start", HEALTHY)
def test_fault_reaction_hold_only_from_hold_or_active(start):
    d = dsm_in(start)
    d.fault(FaultCode.SPOOL_STUCK, hold=True)
    want = S.FAULT_HOLD if start in (S.HOLD, S.ACTIVE) else S.FAULT_DISABLED
    assert d.state == want
    assert d.fault_code == FaultCode.SPOOL_STUCK
    d2 = dsm_in(start)
    assert d2.fault(FaultCode.ESTOP, hold=False) == S.FAULT_DISABLED


def test_first_fault_code_is_kept_and_disabling_fault_lowers_fault_hold():
    d = dsm_in(S.FAULT_HOLD, FaultCode.SPOOL_STUCK)
    d.fault(FaultCode.COMMAND_WATCHDOG, hold=True)
    assert (d.state, d.fault_code) == (S.FAULT_HOLD, FaultCode.SPOOL_STUCK)
    d.fault(FaultCode.ESTOP, hold=False)
    assert (d.state, d.fault_code) == (S.FAULT_DISABLED, FaultCode.SPOOL_STUCK)


def test_estop_reset_clears_to_disabled_and_next_word_moves_on():
    d = dsm_in(S.FAULT_DISABLED)
    assert d.reset() == S.DISABLED and d.fault_code == FaultCode.NONE
    assert d.command(7) == S.ACTIVE
    healthy = dsm_in(S.HOLD)
    assert healthy.reset() == S.HOLD  # nothing to reset
