"""The fast codecs agree with cantools bit for bit, and the DBC keeps the contract."""

from __future__ import annotations

import math
import subprocess
import sys
import tracemalloc

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehs_rt.can import DEFAULT_DBC, DbcError, Reject, e2e_crc, load_codecs
from ehs_rt.can.codec import SignalSpec

CODECS = load_codecs()
DB = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
NAMES = list(CODECS)

#: the frame table of docs/design.md, "Frames" (name -> id)
FRAME_TABLE = {
    "EStop": 0x010, "SYNC": 0x080, "LVDT_Position": 0x190, "Pressure": 0x191,
    "Valve_Command": 0x220, "Valve_Status": 0x1A0, "Controller_Status": 0x181,
    "Controller_Estimates": 0x281, "Setpoint": 0x201, "Heartbeat_Controller": 0x701,
    "Heartbeat_LVDT": 0x710, "Heartbeat_Pressure": 0x711, "Heartbeat_Valve": 0x720,
}


def _value_strategy(s: SignalSpec) -> st.SearchStrategy:
    """Physical values cantools accepts (strict): in [min|max], on and off the raw grid,
    the limits themselves, and the VAL_ choices."""
    raws = st.integers(s.range_lo, s.range_hi)
    if s.integer:
        options = [raws]
        if s.choices:
            options.append(st.sampled_from(sorted(s.choices)))
        return st.one_of(*options)
    lo = s.range_lo * s.scale + s.offset
    hi = s.range_hi * s.scale + s.offset
    return st.one_of(
        raws.map(lambda r: r * s.scale + s.offset),
        st.floats(min_value=lo, max_value=hi, allow_nan=False),
        st.sampled_from([lo, hi, 0.0 if lo <= 0.0 <= hi else lo]),
    )


def _frame_values(codec) -> st.SearchStrategy:
    sigs = [s for s in codec.signals if s.name not in ("Counter", "CRC")]
    return st.fixed_dictionaries({s.name: _value_strategy(s) for s in sigs})


def _cantools_input(codec, values: dict, counter: int) -> dict:
    ref = dict(values)
    if "Counter" in codec.signal_names:
        ref["Counter"] = counter & 0xFF
    if codec.e2e:
        ref["CRC"] = e2e_crc(codec.frame_id, codec.data)
    return ref


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fast_codec_matches_cantools(name: str, data: st.DataObject) -> None:
    codec = CODECS[name]
    message = DB.get_message_by_name(name)
    values = data.draw(_frame_values(codec))
    counter = data.draw(st.integers(0, 1000))
    for sig, v in values.items():
        codec.values[codec.index(sig)] = v
    packed = codec.pack(counter)
    assert packed is codec.data
    expected = message.encode(_cantools_input(codec, values, counter))
    assert bytes(codec.data) == expected  # exact bytes, CRC from the reference CRC
    # the slow (saturating) path packs in-range values to the same bytes
    fast = bytes(codec.data)
    saturated_before = codec.saturated
    codec._pack_slow(counter)
    assert bytes(codec.data) == fast and codec.saturated == saturated_before
    # decode: our unpack vs cantools decode, signal by signal
    for i in range(len(codec.values)):
        codec.values[i] = -12345  # poison, unpack must overwrite all
    assert codec.unpack(expected) == Reject.OK
    ref = message.decode(expected, decode_choices=False)
    for spec, got in zip(codec.signals, codec.values):
        want = ref[spec.name]
        assert abs(got - want) <= abs(spec.scale) * 1e-9 + 1e-15, (spec.name, got, want)
        if spec.name in values:  # within half an LSB of what was packed
            assert abs(got - values[spec.name]) <= 0.5 * spec.scale * (1 + 1e-9)
    if "Counter" in codec.signal_names:
        assert codec.counter == counter & 0xFF


@pytest.mark.parametrize("name", NAMES)
def test_limits_and_negative_values(name: str) -> None:
    """Minimum, maximum and the most negative value of every signal round-trip exactly."""
    codec, message = CODECS[name], DB.get_message_by_name(name)
    for pick in ("lo", "hi"):
        values = {}
        for i, s in enumerate(codec.signals):
            if s.name in ("Counter", "CRC"):
                continue
            raw = s.range_lo if pick == "lo" else s.range_hi
            values[s.name] = codec.values[i] = raw if s.integer else raw * s.scale + s.offset
        codec.pack(255)
        assert bytes(codec.data) == message.encode(_cantools_input(codec, values, 255))
        assert codec.unpack(codec.data) == Reject.OK
        assert codec.as_dict() | {} == {**message.decode(bytes(codec.data), decode_choices=False)}


def test_signed_fields_encode_twos_complement() -> None:
    cmd = CODECS["Valve_Command"]
    cmd.set(ControlWord="ACTIVE", SpoolSetpoint=-100.0, HoldSetpoint=-0.006103515625)
    cmd.pack(1)
    assert cmd.data[0] == 7
    assert cmd.data[2:4] == (-16384).to_bytes(2, "little", signed=True)
    assert cmd.data[4:6] == b"\xff\xff"
    assert cmd.unpack(cmd.data) == Reject.OK and cmd.choice("ControlWord") == "ACTIVE"
    lvdt = CODECS["LVDT_Position"]
    lvdt.set(Position=-1.23456789, SensorFault=1, OutOfRange=0)
    lvdt.pack(0)
    assert int.from_bytes(lvdt.data[0:4], "little", signed=True) == -123456789
    assert lvdt.data[4] == 0b01


def test_choices_decode_like_cantools() -> None:
    st_codec = CODECS["Valve_Status"]
    for raw, name in st_codec.signals[st_codec.index("DeviceState")].choices.items():
        st_codec.set(DeviceState=name)
        st_codec.pack(3)
        decoded = DB.get_message_by_name("Valve_Status").decode(bytes(st_codec.data))
        assert str(decoded["DeviceState"]) == name
        assert st_codec.unpack(st_codec.data) == Reject.OK
        assert st_codec.values[st_codec.index("DeviceState")] == raw


def test_unpack_rejects_and_leaves_values_untouched() -> None:
    c = load_codecs()["Pressure"]
    c.set(P_A=10e6, P_B=2e6, P_S=21e6)
    good = bytes(c.pack(42))
    assert c.unpack(good) == Reject.OK
    before = list(c.values)
    assert c.unpack(good[:7]) == Reject.DLC
    assert c.unpack(good + b"\0") == Reject.DLC
    for bit in range(64):  # CRC-8 detects every single-bit error
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert c.unpack(bad) == Reject.CRC, bit
    assert c.unpack(good, 43, 0) == Reject.COUNTER and c.seen_counter == 42
    assert c.unpack(good, 40, 1) == Reject.COUNTER
    assert c.unpack(good, 40, 2) == Reject.OK
    assert c.values == before
    # a frame with a valid CRC but a signal outside [min|max] is a RANGE reject
    lvdt = load_codecs()["LVDT_Position"]
    lvdt.values[0] = 2.5  # m, DBC range is +-2 m, the i32 field holds it
    frame = bytes(lvdt.pack(1))
    lvdt.values[0] = 0.5
    lvdt.pack(2)
    assert lvdt.unpack(frame) == Reject.RANGE and lvdt.values[0] == 0.5


def test_data_id_is_both_id_bytes() -> None:
    """0x181 and 0x281 share their low byte; with both id bytes their CRCs differ, so a
    Controller_Status frame can never pass as Controller_Estimates."""
    status, est = CODECS["Controller_Status"], CODECS["Controller_Estimates"]
    assert status.frame_id & 0xFF == est.frame_id & 0xFF
    frame = bytes(status.pack(9))
    assert est.unpack(frame) == Reject.CRC


def test_counter_wraps_and_bad_values_take_the_slow_path() -> None:
    c = load_codecs()["Valve_Command"]
    c.set(ControlWord=7, SpoolSetpoint=50.0, HoldSetpoint=0.0)
    assert c.pack(256 + 17)[6] == 17
    c.values[c.index("ControlWord")] = 7.0  # a float where an int is expected
    frame = bytes(c.pack(3))
    assert frame[0] == 7 and c.unpack(frame) == Reject.OK
    c.values[c.index("SpoolSetpoint")] = 1e9  # beyond the i16 field: saturates
    c.pack(4)
    assert c.saturated == 1 and int.from_bytes(c.data[2:4], "little", signed=True) == 32767
    assert c.unpack(c.data) == Reject.RANGE  # and the receiver rejects it (> 100 %)
    c.values[c.index("SpoolSetpoint")] = -math.inf
    c.pack(5)
    assert int.from_bytes(c.data[2:4], "little", signed=True) == -32768
    c.values[c.index("SpoolSetpoint")] = math.nan
    with pytest.raises(ValueError, match="Valve_Command.SpoolSetpoint = nan"):
        c.pack(6)
    with pytest.raises(ValueError, match="not one of"):
        c.set(ControlWord="FLYING")


def test_buffers_are_preallocated_and_nothing_accumulates() -> None:
    c = load_codecs()["Valve_Command"]
    data, msg, values = c.data, c.msg, c.values
    assert msg.data is data and msg.arbitration_id == 0x220 and not msg.is_extended_id
    c.set(ControlWord=7, SpoolSetpoint=12.5, HoldSetpoint=-3.0)
    frame = bytes(c.pack(0))
    for k in range(100):  # warm up
        c.pack(k)
        c.unpack(frame)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for k in range(20000):
        c.pack(k)
        c.unpack(frame)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename")
                if "codec" in str(s.traceback))
    assert grown < 1024, grown
    assert c.data is data and c.msg.data is data and c.values is values


def test_every_call_builds_independent_buffers() -> None:
    a, b = load_codecs(), load_codecs()
    a["SYNC"].pack(1)
    b["SYNC"].pack(2)
    assert a["SYNC"].data != b["SYNC"].data and a["SYNC"].data is not b["SYNC"].data


# -- the DBC contract ----------------------------------------------------------------------
def test_dbc_loads_strictly_and_keeps_the_frame_table() -> None:
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    assert {m.name: m.frame_id for m in db.messages} == FRAME_TABLE
    assert {n.name for n in db.nodes} >= {"Controller", "LVDT_Node", "Pressure_Node",
                                          "Valve_Node"}
    for m in db.messages:
        assert not m.is_extended_frame
        attrs = m.dbc.attributes
        assert "GenMsgCycleTime" in attrs and "GenMsgSendType" in attrs, m.name
        assert all(s.byte_order == "little_endian" for s in m.signals), m.name
        if m.length == 8:
            assert [(s.name, s.start, s.length) for s in m.signals[-2:]] == [
                ("Counter", 48, 8), ("CRC", 56, 8)], m.name
    for name in ("SYNC", "LVDT_Position", "Pressure", "Valve_Command"):
        assert CODECS[name].send_type == "OnSync", name


def test_quantisation_of_sensors() -> None:
    assert CODECS["LVDT_Position"].signals[0].scale <= 10e-9  # m per count
    for s in CODECS["Pressure"].signals[:3]:
        assert s.scale <= 1000 and s.unit == "Pa"
    sp = CODECS["Valve_Command"].signals[CODECS["Valve_Command"].index("SpoolSetpoint")]
    assert round(100 / sp.scale) == 16384  # 16384 counts = 100 %


def test_cantools_dump_shows_every_message() -> None:
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DEFAULT_DBC)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "warning" not in (out.stdout + out.stderr).lower()
    for name in FRAME_TABLE:
        assert f"Name:           {name}\n" in out.stdout


def _write(tmp_path, text: str):
    p = tmp_path / "x.dbc"
    p.write_text(text)
    return p


DBC_HEAD = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'


def test_bad_dbc_files_raise_dbc_error(tmp_path) -> None:
    with pytest.raises(DbcError, match="not found"):
        load_codecs(tmp_path / "missing.dbc")
    with pytest.raises(DbcError, match="invalid"):
        load_codecs(_write(tmp_path, "this is not a dbc\nBO_ nonsense"))
    no_crc = DBC_HEAD + 'BO_ 256 M: 8 A\n SG_ X : 0|16@1+ (1,0) [0|65535] "" B\n'
    with pytest.raises(DbcError, match="Counter .bit 48. and CRC .bit 56."):
        load_codecs(_write(tmp_path, no_crc))
    big_endian = DBC_HEAD + 'BO_ 256 M: 2 A\n SG_ X : 7|16@0+ (1,0) [0|65535] "" B\n'
    with pytest.raises(DbcError, match="big-endian"):
        load_codecs(_write(tmp_path, big_endian))


def test_bit_fields_of_another_dbc(tmp_path) -> None:
    """A 12-bit signed field straddling bytes, a 3-bit offset field and an unused byte
    (covered by the CRC) still agree with cantools: the layout code is generic."""
    text = DBC_HEAD + (
        'BO_ 300 M: 8 A\n'
        ' SG_ T : 4|12@1- (0.5,-10) [-1034|1013.5] "degC" B\n'
        ' SG_ F : 16|3@1+ (2,1) [1|15] "" B\n'
        ' SG_ W : 32|16@1+ (0.001,0) [0|65.535] "" B\n'
        ' SG_ Counter : 48|8@1+ (1,0) [0|255] "" B\n'
        ' SG_ CRC : 56|8@1+ (1,0) [0|255] "" B\n')
    codecs = load_codecs(_write(tmp_path, text))
    c = codecs["M"]
    msg = codecs.db.get_message_by_name("M")
    for t, f, w in ((-1034.0, 1, 0.0), (1013.5, 15, 65.535), (-10.0, 7, 12.345)):
        c.set(T=t, F=f, W=w)
        c.pack(7)
        ref = msg.encode({"T": t, "F": f, "W": w, "Counter": 7,
                          "CRC": e2e_crc(300, c.data)})
        assert bytes(c.data) == ref
        assert c.unpack(ref) == Reject.OK
        assert c.as_dict()["T"] == t and c.as_dict()["F"] == f
        assert abs(c.as_dict()["W"] - w) < 1e-9


def test_decimal_limits_keep_the_raw_extremes(tmp_path) -> None:
    """32767 * 0.1 is 3276.7000000000003 in floating point: the receive range check must
    still accept the raw limit a saturating sender produces (cantools' tolerance)."""
    text = DBC_HEAD + ('BO_ 300 M: 2 A\n'
                       ' SG_ E : 0|16@1- (0.1,0) [-3276.8|3276.7] "N" B\n')
    c = load_codecs(_write(tmp_path, text))["M"]
    spec = c.signals[0]
    assert 32767 * 0.1 > 3276.7
    assert (spec.range_lo, spec.range_hi) == (-32768, 32767)
    c.values[0] = 1e9  # saturates to the field
    c.pack(0)
    assert c.saturated == 1 and c.unpack(c.data) == Reject.OK
    assert c.values[0] == 32767 * 0.1


def test_two_messages_on_one_id_are_refused(tmp_path, caplog) -> None:
    text = DBC_HEAD + ('BO_ 400 A1: 2 A\n SG_ X : 0|16@1+ (1,0) [0|65535] "" B\n\n'
                       'BO_ 400 A2: 2 A\n SG_ Y : 0|16@1+ (1,0) [0|65535] "" B\n')
    with pytest.raises(DbcError, match=r"messages A1 and A2 share the id 0x190; every id "
                                       r"carries one message"):
        load_codecs(_write(tmp_path, text))
    assert not [r for r in caplog.records if r.name.startswith("cantools")]  # one line only


def test_a_dbc_without_what_a_program_needs_is_refused_by_name(tmp_path) -> None:
    from ehs_rt.runtime.loop import CODEC_NEEDS
    from firmware_sim.emulator import CODEC_NEEDS as EMULATOR_NEEDS

    src = DEFAULT_DBC.read_text()
    load_codecs(DEFAULT_DBC, CODEC_NEEDS, "the controller")  # the shipped contract has all
    load_codecs(DEFAULT_DBC, EMULATOR_NEEDS, "the emulator")
    block = src.index("BO_ 400 ")  # the LVDT_Position block ends at the next blank line
    no_lvdt = src[:block] + src[src.index("\n\n", block) + 2:]
    no_lvdt = "\n".join(line for line in no_lvdt.splitlines()
                        if not (line.startswith(("CM_ ", "BA_ ", "VAL_ ")) and " 400 " in line))
    with pytest.raises(DbcError, match="has no message LVDT_Position, which the controller "
                                       "needs; it has: EStop, SYNC, Pressure"):
        load_codecs(_write(tmp_path, no_lvdt), CODEC_NEEDS, "the controller")
    renamed = src.replace("SG_ CommandRejects ", "SG_ Rejects ")
    load_codecs(_write(tmp_path, renamed), CODEC_NEEDS, "the controller")  # it reads none
    with pytest.raises(DbcError, match="Valve_Status has no signal CommandRejects, which the "
                                       "emulator needs"):
        load_codecs(_write(tmp_path, renamed), EMULATOR_NEEDS, "the emulator")
    no_ps = src.replace("SG_ P_S ", "SG_ P_Supply ")  # the plausibility monitors read P_S
    with pytest.raises(DbcError, match="Pressure has no signal P_S, which the controller needs"):
        load_codecs(_write(tmp_path, no_ps), CODEC_NEEDS, "the controller")
