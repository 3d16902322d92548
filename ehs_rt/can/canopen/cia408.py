"""The CiA 408 status word (0x6041) and the valve's device state (``DeviceState``).

The status word's low four bits mirror the control word's: D (bit 0), H (bit 1), M (bit 2)
and R (bit 3). R = 1 says the device is ready (no fault): INIT (R only), DISABLED (R D),
HOLD (R H D), DEVICE_MODE_ACTIVE (R M H D). R = 0 is a fault state: FAULT_HOLD (H D),
FAULT_DISABLED (D), NOT_READY / FAULT (none). A combination the DSM never shows (H
without D, M without H) is read as FAULT_DISABLED: an unknown state is not a healthy one.
"""

from __future__ import annotations

from ehs_rt.can.cia408 import DeviceState

SW_D, SW_H, SW_M, SW_R = 1, 2, 4, 8

_READY = {0: DeviceState.INIT, SW_D: DeviceState.DISABLED, SW_D | SW_H: DeviceState.HOLD,
          SW_D | SW_H | SW_M: DeviceState.ACTIVE}
_FAULT = {SW_D | SW_H: DeviceState.FAULT_HOLD}


def _decode(bits: int) -> DeviceState:
    if bits & SW_R:
        return _READY.get(bits & 7, DeviceState.FAULT_DISABLED)
    return _FAULT.get(bits & 7, DeviceState.FAULT_DISABLED)


#: device state by the status word's low four bits (a table: one index per frame)
STATE_BY_BITS: tuple[int, ...] = tuple(int(_decode(b)) for b in range(16))

#: the status word a valve in each state shows (the emulated valve's TPDO)
STATUS_WORD: dict[DeviceState, int] = {
    DeviceState.INIT: SW_R,
    DeviceState.DISABLED: SW_R | SW_D,
    DeviceState.HOLD: SW_R | SW_H | SW_D,
    DeviceState.ACTIVE: SW_R | SW_M | SW_H | SW_D,
    DeviceState.FAULT_HOLD: SW_H | SW_D,
    DeviceState.FAULT_DISABLED: SW_D,
}


def device_state(status_word: int) -> DeviceState:
    """The device state a CiA 408 status word reports (bits above 3 are ignored)."""
    return DeviceState(STATE_BY_BITS[status_word & 15])
