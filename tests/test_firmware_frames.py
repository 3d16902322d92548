"""The emulator's fast frame path: the sensor kernel's bytes equal the codecs' (and
cantools'), and the cheap-copy messages arrive on the virtual bus as the frames sent."""

import copy
import math

import can
import numpy as np
import pytest

from ehs_rt.can import load_codecs
from firmware_sim import Emulator, EmulatorConfig, SensorConfig, parse_fault
from firmware_sim.frames import TxFrame, frame_table, pack_frame, tx_frame
from firmware_sim.scripted import ScriptedController
from firmware_sim.sensors import (IO_N, IO_OOR, IO_PA, IO_PB, IO_PS, IO_SF, IO_Y, IO_ZERO,
                                  LVDT_SOURCES, PRESSURE_SOURCES)


@pytest.fixture(scope="module")
def codecs():
    return load_codecs()


def _kernel_bytes(codecs, io, counter):
    lv, pr = codecs["LVDT_Position"], codecs["Pressure"]
    tab = frame_table((lv, pr), (LVDT_SOURCES, PRESSURE_SOURCES), IO_ZERO)
    out = [np.zeros(8, np.uint8), np.zeros(8, np.uint8)]
    ok = [bool(pack_frame(out[f], tab, f, io, counter)) for f in (0, 1)]
    return ok, [bytes(b) for b in out]


def _codec_bytes(codecs, io, counter):
    lv, pr = codecs["LVDT_Position"], codecs["Pressure"]
    lv.set(Position=float(io[IO_Y]), SensorFault=int(io[IO_SF]), OutOfRange=int(io[IO_OOR]))
    pr.set(P_A=float(io[IO_PA]), P_B=float(io[IO_PB]), P_S=float(io[IO_PS]))
    return bytes(lv.pack(counter)), bytes(pr.pack(counter))


def test_kernel_packs_the_codecs_bytes_and_cantools_decodes_them(codecs):
    rng = np.random.default_rng(7)
    db = codecs.db
    io = np.zeros(IO_N)
    # random values, exact half counts (round half to even), the field limits, signs
    ys = list(rng.uniform(-2.0, 2.0, 400)) + [0.0, -0.0, 5e-9, 1.5e-8, -2.5e-8, 2.0, -2.0,
                                              21.4748, -21.4748]
    ps = list(rng.uniform(0.0, 3.2e7, 400)) + [0.0, 250.0, 750.0, 1250.0, 32767500.0,
                                               65535 * 500.0]
    for i, (y, p) in enumerate(zip(ys * 2, ps * 2)):
        io[IO_Y], io[IO_SF], io[IO_OOR] = y, i % 2, (i // 2) % 2
        io[IO_PA], io[IO_PB], io[IO_PS] = p, ps[-1 - i % len(ps)], 7e6
        counter = i & 0xFF
        ok, (klv, kpr) = _kernel_bytes(codecs, io, counter)
        assert ok == [True, True]
        assert (klv, kpr) == _codec_bytes(codecs, io, counter), (y, p)
        d = db.decode_message(codecs["LVDT_Position"].frame_id, klv, decode_choices=False)
        assert d["Position"] == pytest.approx(round(y / 1e-8) * 1e-8, abs=1e-15)
        assert (d["SensorFault"], d["OutOfRange"], d["Counter"]) == (i % 2, (i // 2) % 2, counter)
        d = db.decode_message(codecs["Pressure"].frame_id, kpr, decode_choices=False)
        assert d["P_A"] == pytest.approx(round(p / 500) * 500)


@pytest.mark.parametrize("y,p", [(21.5, 0.0), (-21.5, 0.0), (0.0, 65535.5 * 500), (0.0, -300.0),
                                 (math.nan, 0.0), (0.0, math.inf)])
def test_kernel_refuses_what_does_not_fit_the_field_and_leaves_it_to_the_codec(codecs, y, p):
    io = np.zeros(IO_N)
    io[IO_Y], io[IO_PA], io[IO_PS] = y, p, 7e6
    ok, _ = _kernel_bytes(codecs, io, 3)
    assert ok == [math.isfinite(y) and abs(y) < 21.47, 0 <= p <= 65535 * 500]


def test_frame_table_refuses_frames_the_kernel_cannot_pack(codecs):
    with pytest.raises(ValueError, match="8-byte E2E"):
        frame_table((codecs["Heartbeat_LVDT"],), ({},), IO_ZERO)
    with pytest.raises(ValueError, match="no signal 'Pos'"):
        frame_table((codecs["LVDT_Position"],), ({"Pos": IO_Y},), IO_ZERO)


def test_tx_frame_deep_copy_is_a_full_independent_copy(codecs, virtual_channel):
    lv = codecs["LVDT_Position"]
    lv.set(Position=1e-3, SensorFault=0, OutOfRange=0).pack(5)
    msg = tx_frame(lv)
    assert isinstance(msg, can.Message) and msg.data is lv.data
    dup = copy.deepcopy(msg)
    assert type(dup) is TxFrame and dup.data is not msg.data and isinstance(dup.data, bytearray)
    for name in can.Message.__slots__[1:]:
        assert getattr(dup, name) == getattr(msg, name), name
    tx = can.Bus(interface="virtual", channel=virtual_channel)
    rx = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        tx.send(msg)
        sent = bytes(lv.data)
        lv.pack(6)  # the buffer is reused at once: what was received must not change
        got = rx.recv(1.0)
        assert got is not None and bytes(got.data) == sent and got.arbitration_id == lv.frame_id
        assert got.is_rx and not got.is_extended_id and got.dlc == 8
    finally:
        tx.shutdown()
        rx.shutdown()


def _frames(virtual_channel, faults, sensors):
    """Raw LVDT_Position and Pressure payloads of 300 real-time SYNCs with the valve ACTIVE."""
    b1 = can.Bus(interface="virtual", channel=virtual_channel)
    b2 = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        emu = Emulator(b1, config=EmulatorConfig(mode="realtime", sensors=sensors, seed=3),
                       faults=[parse_fault(f) for f in faults])
        ctl = ScriptedController(b2)
        out = []
        for k in range(300):
            now = 10.0 + 1e-3 * k
            emu.handle(ctl.sync_message(k), now)
            emu.handle(ctl.command_message(7, 60.0 * math.sin(0.02 * k), counter=k), now + 3e-4)
            msg = b2.recv(0.0)
            while msg is not None:
                if msg.arbitration_id in (0x190, 0x191):
                    out.append((msg.arbitration_id, bytes(msg.data)))
                msg = b2.recv(0.0)
        return out, emu
    finally:
        b1.shutdown()
        b2.shutdown()


@pytest.mark.parametrize("sensors", [SensorConfig(),
                                     SensorConfig(paper_noise=False, position_noise_m=1e-6,
                                                  pressure_noise_pa=2e4),
                                     SensorConfig(noise_case=2, lvdt_range_m=2e-3)])
def test_kernel_frames_equal_the_codec_path_byte_for_byte(virtual_channel, sensors):
    """Healthy nodes go out as the kernel packed them; a fault that never becomes active
    sends the same nodes through the codec path: the bus must carry the same bytes."""
    fast, emu = _frames(virtual_channel + "a", (), sensors)
    slow, _ = _frames(virtual_channel + "b", ("lvdt:stop@1000", "pressure:stop@1000"), sensors)
    assert len(fast) == 600 and fast == slow
    assert emu.plant.x[0, 0] != 0.0
