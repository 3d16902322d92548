"""python-can's ``socketcan`` interface on kernel vcan0, opened the project's way
(:func:`ehs_rt.can.open_bus` / :class:`ehs_rt.can.BusOptions`): frames, kernel receive
filters, the fast codecs, a candump log decoded by cantools, and the error paths (interface
down mid-run, ENOBUFS). Runs where vcan0 exists: tools/vcan-vm or tools/vcan-up."""

from __future__ import annotations

import argparse
import errno
import re
import select
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from ehs_rt.can import BusOpenError, Reject, load_codecs, open_bus
from ehs_rt.flags import add_bus_arguments, bus_options

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / "ehs.dbc"
# struct can_frame: id u32, dlc u8, 3 pad bytes, 8 data bytes
_CAN_FRAME = struct.Struct("=IB3x8s")
# generous: Python in the emulated guest is 15-20x slower than on the host
WAIT = 5.0


def _raw_ids(sock, quiet: float = 0.5) -> list[int]:
    """Frame ids the kernel delivers to ``sock`` until it stays quiet for ``quiet`` s.
    Reads the socket directly, so nothing in python-can can filter."""
    ids = []
    while select.select([sock], [], [], quiet)[0]:
        can_id, _dlc, _data = _CAN_FRAME.unpack(sock.recv(_CAN_FRAME.size))
        ids.append(can_id & 0x7FF)
    return ids


def _sample_values(codec) -> dict[str, float | int]:
    """A physical value for every signal except Counter/CRC, spread over its DBC range and
    exactly representable (computed from a raw value)."""
    out = {}
    for i, s in enumerate(codec.signals):
        if s.name in ("Counter", "CRC"):
            continue
        span = s.range_hi - s.range_lo
        raw = s.range_lo + (span * (3 + 2 * i)) // 11 if span else s.range_lo
        out[s.name] = raw if s.integer else s.scale * raw + s.offset
    return out


def test_open_bus_gives_socketcan_on_vcan0(vcan0):
    with open_bus("socketcan", vcan0) as tx, open_bus("socketcan", vcan0) as rx:
        assert type(tx).__name__ == "SocketcanBus"
        assert vcan0 in tx.channel_info
        sent = can.Message(arbitration_id=0x220, is_extended_id=False,
                           data=bytes(range(1, 9)))
        tx.send(sent)
        got = rx.recv(WAIT)
        assert got is not None, "frame sent on vcan0 did not arrive on a second socket"
        assert (got.arbitration_id, bytes(got.data), got.dlc) == (0x220, bytes(range(1, 9)), 8)
        assert got.channel == vcan0
        assert tx.recv(0.2) is None, "the sender heard its own frame without receive_own_messages"


def test_bus_from_args_installs_kernel_receive_filters(vcan0):
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    args = parser.parse_args(["-i", "socketcan", "-c", vcan0])
    with bus_options(args).open(receive_ids=[0x190, 0x080]) as rx, \
            open_bus("socketcan", vcan0) as everything, open_bus("socketcan", vcan0) as tx:
        # python-can must have delegated filtering to the kernel, not kept it in Python
        assert rx._is_filtered is True
        for fid in (0x191, 0x220, 0x190, 0x1A0, 0x080, 0x190, 0x7FF):
            tx.send(can.Message(arbitration_id=fid, is_extended_id=False, data=b"\0" * 8))
        # the socket itself only ever sees the filtered ids: the kernel dropped the rest
        assert _raw_ids(rx.socket) == [0x190, 0x080, 0x190]
        assert _raw_ids(everything.socket) == [0x191, 0x220, 0x190, 0x1A0, 0x080, 0x190, 0x7FF]


def test_open_bus_explains_a_missing_interface():
    with pytest.raises(BusOpenError, match="no such CAN interface 'ehs-nosuch0'"):
        open_bus("socketcan", "ehs-nosuch0")


def test_every_codec_frame_round_trips_over_vcan0(vcan0):
    tx_codecs, rx_codecs = load_codecs(DBC), load_codecs(DBC)
    db = tx_codecs.db
    with open_bus("socketcan", vcan0) as tx, open_bus("socketcan", vcan0) as rx:
        for k, (name, codec) in enumerate(sorted(tx_codecs.items())):
            expected = _sample_values(codec)
            codec.set(**expected)
            counter = (37 * k + 200) & 0xFF
            codec.pack(counter)
            tx.send(codec.msg)
            got = rx.recv(WAIT)
            assert got is not None, f"{name} did not arrive"
            assert got.arbitration_id == codec.frame_id and got.dlc == codec.length
            peer = rx_codecs.by_id[got.arbitration_id]
            assert peer.unpack(got.data, counter, 0) == Reject.OK, name
            decoded = db.decode_message(got.arbitration_id, bytes(got.data),
                                        decode_choices=False)
            for sig, value in expected.items():
                assert peer.values[peer.index(sig)] == pytest.approx(value), f"{name}.{sig}"
                assert decoded[sig] == pytest.approx(value), f"cantools {name}.{sig}"
            if codec.e2e:
                assert decoded["Counter"] == counter
                # one flipped bit is caught by the CRC on the receiving side
                bad = bytearray(got.data)
                bad[0] ^= 0x04
                assert peer.unpack(bad, counter, 0) == Reject.CRC, name


def test_candump_log_recorded_on_vcan0_decodes_with_cantools(vcan0, artifacts_dir):
    codecs = load_codecs(DBC)
    log_path = artifacts_dir / "vcan-candump.log"
    with open_bus("socketcan", vcan0) as tx, open_bus("socketcan", vcan0) as rec:
        logger = can.Logger(str(log_path))
        notifier = can.Notifier(rec, [logger])
        try:
            for k, codec in enumerate(codecs.values()):
                codec.set(**_sample_values(codec))
                codec.pack(k)
                tx.send(codec.msg)
            deadline = time.monotonic() + WAIT
            while time.monotonic() < deadline and \
                    len(log_path.read_text().splitlines()) < len(codecs):
                time.sleep(0.05)
        finally:
            notifier.stop()
            logger.stop()
    lines = log_path.read_text().splitlines()
    assert len(lines) == len(codecs)
    assert all(f" {vcan0} " in line for line in lines)  # candump -L: (t) vcan0 190#...
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
                         stdin=log_path.open(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    decoded = [line for line in out.stdout.splitlines() if " :: " in line]
    assert len(decoded) == len(codecs), out.stdout
    for name in codecs:
        assert any(f":: {name}(" in line for line in decoded), f"{name} not decoded"
    lvdt = next(line for line in decoded if ":: LVDT_Position(" in line)
    position = float(re.search(r"Position: ([-0-9.e]+)", lvdt).group(1))
    assert position == pytest.approx(_sample_values(codecs["LVDT_Position"])["Position"])


def test_interface_down_mid_run_is_a_clear_error_not_a_hang(scratch_vcan, ip):
    errors: list[BaseException] = []
    received = threading.Event()

    with open_bus("socketcan", scratch_vcan) as rx, open_bus("socketcan", scratch_vcan) as tx:
        def reader():
            try:
                while True:
                    if rx.recv(0.1) is not None:
                        received.set()
            except can.CanError as exc:
                errors.append(exc)

        t = threading.Thread(target=reader, daemon=True)
        t.start()
        tx.send(can.Message(arbitration_id=0x190, is_extended_id=False, data=b"\1" * 8))
        assert received.wait(WAIT), "no traffic before the interface went down"
        ip("link", "set", scratch_vcan, "down")
        t.join(WAIT)
        assert not t.is_alive(), "recv() kept blocking after the interface went down"
        assert len(errors) == 1 and isinstance(errors[0], can.CanOperationError)
        assert errors[0].error_code == errno.ENETDOWN, errors[0]
        with pytest.raises(can.CanOperationError) as sent:
            tx.send(can.Message(arbitration_id=0x220, is_extended_id=False, data=b"\0" * 8))
        assert sent.value.error_code == errno.ENETDOWN
    with pytest.raises(BusOpenError, match=f"{scratch_vcan}.* is down"):
        open_bus("socketcan", scratch_vcan)


def test_enobufs_is_an_operation_error_and_the_bus_recovers(scratch_vcan, tc):
    # a FIFO qdisc of length 0 drops every frame: the kernel answers send() with ENOBUFS,
    # as a real controller does when its transmit queue is full
    with open_bus("socketcan", scratch_vcan) as tx, open_bus("socketcan", scratch_vcan) as rx:
        tc("qdisc", "replace", "dev", scratch_vcan, "root", "pfifo", "limit", "0")
        msg = can.Message(arbitration_id=0x220, is_extended_id=False, data=b"\0" * 8)
        with pytest.raises(can.CanOperationError) as full:
            tx.send(msg)
        assert full.value.error_code == errno.ENOBUFS
        assert "No buffer space" in str(full.value)
        assert rx.recv(0.2) is None
        tc("qdisc", "del", "dev", scratch_vcan, "root")
        tx.send(msg)
        assert rx.recv(WAIT) is not None, "the bus did not recover after the queue drained"
