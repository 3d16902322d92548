"""FrameValidator: every reject counted by reason, counter rules, budget and freshness with
hysteresis, and a 10^5-frame fuzz that must never raise."""

from __future__ import annotations

import random

import can
import pytest

from ehs_rt.can import REASONS, FrameValidator, Reject, load_codecs
from ehs_rt.config import ConfigError

EXPECTED = {"LVDT_Position": 1e-3, "Pressure": 1e-3, "Valve_Status": 1e-2, "EStop": None}


def frame(codec, counter: int, **values) -> can.Message:
    codec.set(**values)
    codec.pack(counter)
    return can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                       data=bytes(codec.data))


@pytest.fixture
def tx():
    """Sender-side codecs (separate buffers from the validator's)."""
    return load_codecs()


@pytest.fixture
def v():
    return FrameValidator(load_codecs(), EXPECTED)


def test_sync_mode_accepts_only_the_answer_to_this_sync(tx, v) -> None:
    lvdt = tx["LVDT_Position"]
    got = v.feed(frame(lvdt, 10, Position=0.125), 0.0, expected_counter=10)
    assert got is v.codec("LVDT_Position") and got.values[0] == 0.125
    late = frame(lvdt, 10, Position=0.5)  # the answer to SYNC(10) arriving in cycle 11
    assert v.feed(late, 1e-3, expected_counter=11) is None
    assert v.rejects[Reject.COUNTER] == 1 and got.values[0] == 0.125  # untouched
    assert v.feed(frame(lvdt, 11, Position=0.25), 1e-3, expected_counter=11) is got
    assert v.feed(frame(lvdt, 0, Position=0.25), 2e-3, expected_counter=256) is got  # k mod 256


def test_cyclic_mode_counter_rules(tx, v) -> None:
    st = tx["Valve_Status"]
    assert v.feed(frame(st, 200), 0.00) is not None  # first frame: any counter
    assert v.feed(frame(st, 201), 0.01) is not None
    assert v.feed(frame(st, 201), 0.02) is None  # repeated
    assert v.feed(frame(st, 204), 0.03) is not None  # jump of 3 (2 lost): accepted
    assert v.stats("Valve_Status")["lost"] == 2
    assert v.feed(frame(st, 250), 0.04) is None  # out of sequence: rejected, resync
    assert v.feed(frame(st, 251), 0.05) is not None
    for k in range(252, 262):  # wraps 255 -> 0
        assert v.feed(frame(st, k), 0.05 + (k - 251) * 0.01) is not None
    assert v.rejects[Reject.COUNTER] == 2
    assert v.stats("Valve_Status")["last_counter"] == 261 & 0xFF


def test_each_reason_is_counted(tx, v) -> None:
    lvdt = tx["LVDT_Position"]
    good = frame(lvdt, 1, Position=0.1)
    short = can.Message(arbitration_id=0x190, is_extended_id=False, data=good.data[:6])
    bad_crc = can.Message(arbitration_id=0x190, is_extended_id=False,
                          data=bytes(good.data[:7]) + bytes([good.data[7] ^ 0x01]))
    remote = can.Message(arbitration_id=0x190, is_extended_id=False, is_remote_frame=True)
    out_of_range = frame(lvdt, 1, Position=2.5)
    extended = can.Message(arbitration_id=0x190, is_extended_id=True, data=good.data)
    foreign = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\0" * 8)
    own_sync = frame(tx["SYNC"], 1)  # in the DBC but not expected by this node
    for m in (short, bad_crc, remote, out_of_range, extended, foreign, own_sync):
        assert v.feed(m, 0.0, expected_counter=1) is None
    assert v.rejects == {Reject.DLC: 1, Reject.CRC: 1, Reject.COUNTER: 0,
                         Reject.RANGE: 1, Reject.FRAME: 1}
    assert v.rejected_total == 4 and v.unknown_ids == 3 and v.accepted == 0
    assert v.stats("LVDT_Position")["rejects"]["CRC"] == 1


def test_valid_needs_consecutive_good_frames_and_freshness(tx) -> None:
    v = FrameValidator(load_codecs(), {"LVDT_Position": 1e-3}, valid_after=3)
    lvdt = tx["LVDT_Position"]
    assert not v.valid("LVDT_Position", 0.0) and v.age("LVDT_Position", 0.0) == float("inf")
    for k in range(3):
        v.feed(frame(lvdt, k), k * 1e-3, expected_counter=k)
        assert v.valid("LVDT_Position", k * 1e-3) == (k == 2)
    assert v.age("LVDT_Position", 2.5e-3) == pytest.approx(0.5e-3)
    assert v.valid("LVDT_Position", 2e-3 + 3e-3)  # age = 3 periods: still fresh
    assert not v.valid("LVDT_Position", 2e-3 + 3.1e-3)  # stale
    # after a gap it takes valid_after frames again
    v.feed(frame(lvdt, 10), 0.1, expected_counter=10)
    assert not v.valid("LVDT_Position", 0.1)
    v.feed(frame(lvdt, 11), 0.101, expected_counter=11)
    v.feed(frame(lvdt, 12), 0.102, expected_counter=12)
    assert v.valid("LVDT_Position", 0.102)


def test_error_budget_is_leaky_with_hysteresis(tx) -> None:
    v = FrameValidator(load_codecs(), {"Pressure": 1e-3}, budget=5, leak=0.5, valid_after=2,
                       max_age={"Pressure": 1.0})  # freshness out of the way
    p = tx["Pressure"]
    t = 0.0

    def good(k):
        nonlocal t
        t += 1e-3
        return v.feed(frame(p, k), t, expected_counter=k)

    def corrupt(k):
        nonlocal t
        t += 1e-3
        m = frame(p, k)
        m.data[0] ^= 0xFF
        return v.feed(m, t, expected_counter=k)

    for k in range(4):
        good(k)
    assert v.valid("Pressure", t)
    for k in range(4, 9):  # 5 errors: bucket 5, not above the budget: still valid
        corrupt(k)
    assert v.valid("Pressure", t) and not v.over_budget("Pressure")
    good(9)  # bucket 4.5
    assert v.valid("Pressure", t)
    corrupt(10)
    corrupt(11)  # bucket 6.5 > 5: invalid
    assert v.over_budget("Pressure") and not v.valid("Pressure", t)
    for k in range(12, 17):  # drain to 4.0: under budget but above budget/2
        good(k)
    assert not v.over_budget("Pressure") and not v.valid("Pressure", t)
    for k in range(17, 20):  # 2.5 <= budget/2: valid again
        good(k)
    assert v.valid("Pressure", t)
    # interleaved errors below the sustainable rate never invalidate
    for k in range(20, 400):
        (corrupt if k % 5 == 0 else good)(k & 0xFF)
        assert v.valid("Pressure", t)
    assert v.rejects[Reject.CRC] == 5 + 2 + 76


def test_bad_parameters_raise_config_error() -> None:
    codecs = load_codecs()
    with pytest.raises(ConfigError, match="no message 'LVDT'"):
        FrameValidator(codecs, {"LVDT": 1e-3})
    with pytest.raises(ConfigError, match="period must be > 0"):
        FrameValidator(codecs, {"Pressure": 0.0})
    with pytest.raises(ConfigError, match="max_delta"):
        FrameValidator(codecs, {"Pressure": 1e-3}, max_delta=0)
    with pytest.raises(ConfigError, match="leak"):
        FrameValidator(codecs, {"Pressure": 1e-3}, leak=0)
    with pytest.raises(KeyError, match="not an expected message"):
        FrameValidator(codecs, {"Pressure": 1e-3}).valid("LVDT_Position", 0.0)


def test_fuzz_100k_random_frames_never_raise_and_counters_add_up(tx) -> None:
    """Random ids (ours, other DBC ids, foreign 11- and 29-bit ids), DLC 0-8, random bytes,
    random flags; plus valid frames and valid frames with one flipped bit."""
    codecs = load_codecs()
    expected = {n: 1e-3 for n in ("LVDT_Position", "Pressure", "Valve_Command", "SYNC",
                                  "Valve_Status", "Heartbeat_Valve", "EStop")}
    v = FrameValidator(codecs, expected)
    rng = random.Random(20250301)
    ours = [c.frame_id for c in codecs.values()]
    n_frames = 100_000
    valid_frames = []
    for name in expected:
        c = tx[name]
        for k in range(16):
            c.pack(k)
            valid_frames.append((c.frame_id, bytes(c.data)))
    accepted_seen = 0
    for i in range(n_frames):
        roll = rng.random()
        extended = False
        if roll < 0.15:  # a valid frame, maybe with one bit flipped
            fid, data = rng.choice(valid_frames)
            if rng.random() < 0.5 and data:
                b = bytearray(data)
                bit = rng.randrange(8 * len(b))
                b[bit // 8] ^= 1 << (bit % 8)
                data = bytes(b)
        else:
            if roll < 0.7:
                fid = rng.choice(ours)
            elif roll < 0.9:
                fid = rng.randrange(0x800)
            else:
                fid, extended = rng.randrange(1 << 29), True
            data = rng.randbytes(rng.randrange(9))
        msg = can.Message(arbitration_id=fid, is_extended_id=extended, data=data,
                          is_remote_frame=rng.random() < 0.01,
                          is_error_frame=rng.random() < 0.01)
        counter = rng.randrange(512) if rng.random() < 0.5 else None
        got = v.feed(msg, i * 1e-4, expected_counter=counter)
        accepted_seen += got is not None
    assert v.accepted == accepted_seen
    assert v.rejected_total == sum(v.rejects.values())
    assert v.accepted + v.rejected_total + v.unknown_ids == n_frames
    per_message = sum(sum(v.stats(n)["rejects"].values()) for n in expected)
    assert per_message == v.rejected_total
    assert all(v.rejects[r] > 0 for r in REASONS)  # the fuzz reached every reason
    assert v.accepted > 1000


def test_a_late_answer_is_checked_like_any_frame_but_its_counter(tx, v) -> None:
    lvdt = tx["LVDT_Position"]
    good = frame(lvdt, 7, Position=0.5)
    assert v.feed_late(good) is True  # intact: a late answer, neither accepted nor rejected
    assert (v.late, v.accepted, v.rejected_total) == (1, 0, 0)
    junk = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False,
                       data=bytes(good.data[:7]) + bytes([good.data[7] ^ 0x55]))
    assert v.feed_late(junk) is False  # a bad CRC on a sensor id is a reject, not "late"
    short = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False, data=b"\x01\x02")
    assert v.feed_late(short) is False
    remote = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False,
                         is_remote_frame=True, dlc=8)
    assert v.feed_late(remote) is False
    assert v.rejects[Reject.CRC] == 1 and v.rejects[Reject.DLC] == 1
    assert v.rejects[Reject.FRAME] == 1 and v.late == 1
    assert v.summary()["late"] == 1
