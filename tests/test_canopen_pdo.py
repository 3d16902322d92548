"""The CANopen profile's per-cycle codecs (ehs_rt.can.canopen): SYNC per CiA 301, the
CiA 408 status word, the PDO layouts; each encoding held to the canopen library's own
encoding of the same objects (an independent reference, as cantools is for the DBC)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import canopen
import pytest

from ehs_rt.can import Reject
from ehs_rt.can.canopen import (STATUS_WORD, MappedObject, PdoLayout, PositionPdo, PressurePdo,
                                SyncCodec, ValveCommandPdo, ValveStatusPdo, device_state,
                                layout_of)
from ehs_rt.can.canopen import objects as co
from ehs_rt.can.cia408 import DeviceState
from ehs_rt.config import ConfigError

ROOT = Path(__file__).resolve().parent.parent
VALVE_OD = canopen.import_od(str(co.project_eds("valve")), 0x20)
LVDT_OD = canopen.import_od(str(co.project_eds("lvdt")), 0x10)
PRES_OD = canopen.import_od(str(co.project_eds("pressure")), 0x11)
RPDO = layout_of(VALVE_OD, [(0x6040, 0, 16), (0x6300, 1, 16)])
TPDO = layout_of(VALVE_OD, [(0x6041, 0, 16), (0x6301, 1, 16)])


def _reference(od, entries_raws):
    """The canopen library's encoding of each mapped object, concatenated."""
    out = b""
    for (index, sub), raw in entries_raws:
        obj = od[index]
        var = obj if hasattr(obj, "data_type") else obj[sub]
        out += var.encode_raw(raw)
    return out


def test_sync_without_counter_is_dlc_0():
    s = SyncCodec(0)
    for k in range(3):
        assert bytes(s.pack(k)) == b""
    assert s.msg.dlc == 0 and s.msg.arbitration_id == 0x080


def test_sync_counter_runs_1_to_n_and_wraps_to_1_whatever_the_loops_k():
    s = SyncCodec(4)
    got = [bytes(s.pack(k))[0] for k in (0, 5, 7, 8, 200, 201)]  # the loop's k: ignored
    assert got == [1, 2, 3, 4, 1, 2]
    assert s.msg.dlc == 1


@pytest.mark.parametrize("bad", [1, 241, 255])
def test_sync_counter_overflow_outside_cia301_is_refused(bad):
    with pytest.raises(ConfigError, match="0x1019"):
        SyncCodec(bad)


def test_sync_consumer_checks_length_and_counter():
    assert SyncCodec(0).unpack(b"") == Reject.OK
    assert SyncCodec(0).unpack(b"\x01") == Reject.DLC
    c = SyncCodec(10)
    assert c.unpack(b"") == Reject.DLC
    assert c.unpack(b"\x00") == Reject.RANGE
    assert c.unpack(b"\x0b") == Reject.RANGE
    assert c.unpack(b"\x0a") == Reject.OK


def test_status_word_decodes_every_dsm_state():
    for state, word in STATUS_WORD.items():
        assert device_state(word) == state
        assert device_state(word | 0xFFF0) == state  # bits above 3 are not the DSM's


def test_status_word_with_r_clear_is_always_a_fault_state():
    for word in range(16):
        if not word & 8:
            assert device_state(word) in (DeviceState.FAULT_HOLD, DeviceState.FAULT_DISABLED)


def test_status_word_combinations_the_dsm_never_shows_are_faults():
    # H without D, M without H (R set): not a healthy state
    for word in (8 | 2, 8 | 4, 8 | 4 | 1, 8 | 4 | 2):
        assert device_state(word) == DeviceState.FAULT_DISABLED


def test_valve_command_matches_the_librarys_encoding():
    c = ValveCommandPdo(0x220, RPDO)
    for word, pct, raw in ((7, 50.0, 8192), (1, -100.0, -16384), (15, 12.345, 2023)):
        c.values[0], c.values[1] = word, pct
        assert bytes(c.pack(0)) == _reference(VALVE_OD, [((0x6040, 0), word), ((0x6300, 1), raw)])
    assert c.msg.arbitration_id == 0x220 and c.msg.dlc == 4


def test_valve_command_saturates_and_refuses_nan():
    c = ValveCommandPdo(0x220, RPDO)
    c.values[1] = 1e9
    assert bytes(c.pack(0))[2:] == (32767).to_bytes(2, "little", signed=True)
    c.values[1] = -math.inf
    assert bytes(c.pack(0))[2:] == (-32768).to_bytes(2, "little", signed=True)
    c.values[1] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        c.pack(0)


def test_valve_command_uses_the_valves_100_percent():
    c = ValveCommandPdo(0x220, RPDO, full_scale=10000)
    c.values[0], c.values[1] = 7, 50.0
    assert bytes(c.pack(0))[2:] == (5000).to_bytes(2, "little", signed=True)


def test_valve_status_decodes_state_and_spool_and_checks_the_length():
    c = ValveStatusPdo(0x1A0, TPDO)
    data = _reference(VALVE_OD, [((0x6041, 0), STATUS_WORD[DeviceState.ACTIVE]), ((0x6301, 1), -4096)])
    assert c.unpack(data) == Reject.OK
    assert c.values[0] == DeviceState.ACTIVE and c.values[1] == pytest.approx(-25.0)
    before = list(c.values)
    assert c.unpack(data[:3]) == Reject.DLC
    assert c.unpack(data + b"\x00") == Reject.DLC
    assert c.values == before  # a rejected frame leaves nothing half-decoded
    c.unpack(_reference(VALVE_OD, [((0x6041, 0), STATUS_WORD[DeviceState.FAULT_DISABLED]),
                                   ((0x6301, 1), 0)]))
    assert c.values[0] == DeviceState.FAULT_DISABLED


def test_position_and_pressure_decode_with_their_scalings():
    pos = PositionPdo(0x190, layout_of(LVDT_OD, [(0x6004, 0, 32)]), 10e-9)
    assert pos.unpack(_reference(LVDT_OD, [((0x6004, 0), -123456)])) == Reject.OK
    assert pos.values[0] == pytest.approx(-1.23456e-3)
    assert pos.unpack(b"\x00\x00\x00") == Reject.DLC
    ch = ((0x7130, 1), (0x7130, 2), (0x7130, 3))
    lay = layout_of(PRES_OD, [(i, s, 16) for i, s in ch])
    p = PressurePdo(0x191, lay, ch, 500.0)
    frame = _reference(PRES_OD, [(ch[0], 7200), (ch[1], 6801), (ch[2], 14000)])
    assert len(frame) == 6 and p.unpack(frame) == Reject.OK
    assert p.values == [3.6e6, 3_400_500.0, 7e6]
    for bad in ((-1, 0, 14000), (0, -1, 14000), (7200, 6800, -2)):
        assert p.unpack(_reference(PRES_OD, list(zip(ch, bad)))) == Reject.RANGE
    assert p.values == [3.6e6, 3_400_500.0, 7e6]


def test_a_codec_refuses_a_mapping_without_its_object():
    with pytest.raises(ConfigError, match="0x6300:01 is not mapped"):
        ValveCommandPdo(0x220, layout_of(VALVE_OD, [(0x6040, 0, 16)]))


def test_layouts_refuse_odd_sizes_and_more_than_8_bytes():
    with pytest.raises(ConfigError, match="only 8, 16 and 32"):
        PdoLayout([MappedObject(0x6040, 0, 12)])
    with pytest.raises(ConfigError, match="exceeds"):
        PdoLayout([MappedObject(0x9130, i, 32) for i in (1, 2, 3)])


def test_the_can_layers_canopen_package_imports_no_canopen_library():
    """The per-cycle codecs must not need the library (the 1 kHz path never calls it)."""
    for path in (ROOT / "ehs_rt" / "can" / "canopen").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n == "canopen" or n.startswith("canopen.") for n in names), path
