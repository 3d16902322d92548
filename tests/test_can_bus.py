"""Bus opening: options, python-can's own configuration, receive filters, one-line errors;
and on kernel SocketCAN (vcan0): kernel filters, receive buffer, reuse of the preallocated
message, no-such-device and device-down messages."""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import time

import can
import pytest

from ehs_rt.can import DEFAULT_BITRATE, BusOpenError, load_codecs, open_bus
from ehs_rt.flags import add_bus_arguments, bus_options
from ehs_rt.can.bus import _set_rx_buffer
from ehs_rt.config import ConfigError


@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    """No python-can configuration from the environment or the user's files."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # python-can also reads ./can.ini
    return tmp_path


def _drain(bus: can.BusABC, seconds: float = 0.3) -> list[can.Message]:
    got, deadline = [], time.monotonic() + seconds
    while (m := bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
        got.append(m)
    return got


def _send_ids(bus: can.BusABC, ids) -> None:
    for i in ids:
        bus.send(can.Message(arbitration_id=i, is_extended_id=False, data=bytes([i & 0xFF])))


def _parse(argv):
    p = argparse.ArgumentParser(prog="node")
    add_bus_arguments(p)
    return p.parse_args(argv)


def test_options_open_a_filtered_virtual_bus(virtual_channel) -> None:
    args = _parse(["-i", "virtual", "-c", virtual_channel, "-b", "500000",
                   "--rx-buffer", "65536"])
    assert args.bitrate == 500000 and args.rx_buffer == 65536
    assert bus_options(args).effective_bitrate == 500000
    with bus_options(args).open(receive_ids=[0x190, 0x191]) as rx, \
            open_bus("virtual", virtual_channel) as tx:
        _send_ids(tx, [0x080, 0x190, 0x220, 0x191, 0x700])
        assert [m.arbitration_id for m in _drain(rx)] == [0x190, 0x191]


def test_python_can_environment_configuration(no_can_config, monkeypatch, virtual_channel) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", virtual_channel)
    with open_bus() as a, open_bus("virtual", virtual_channel) as b:
        assert virtual_channel in a.channel_info
        _send_ids(b, [0x190])
        assert [m.arbitration_id for m in _drain(a)] == [0x190]
    monkeypatch.setenv("CAN_BITRATE", "250000")
    assert bus_options(_parse([])).effective_bitrate == 250000


def test_canrc_configuration(no_can_config, virtual_channel) -> None:
    (no_can_config / ".canrc").write_text(
        f"[default]\ninterface = virtual\nchannel = {virtual_channel}\n")
    with bus_options(_parse([])).open() as bus:
        assert virtual_channel in bus.channel_info
    assert bus_options(_parse([])).effective_bitrate == DEFAULT_BITRATE


def test_one_line_errors(no_can_config) -> None:
    with pytest.raises(BusOpenError, match="no CAN interface given: use -i/--interface"):
        open_bus()
    with pytest.raises(BusOpenError, match="unknown CAN interface 'nosuch'.*valid: .*socketcan"):
        open_bus("nosuch", "x")
    with pytest.raises(BusOpenError, match="0x800 is not an 11-bit id"):
        open_bus("virtual", "x", receive_ids=[0x800])
    # on a kernel without CAN: no AF_CAN; with CAN: no such device. Either way one line.
    with pytest.raises(BusOpenError) as exc:
        open_bus("socketcan", "ehsnosuch0")
    msg = str(exc.value)
    assert "\n" not in msg and isinstance(exc.value, ConfigError)
    assert ("no SocketCAN (AF_CAN) support" in msg
            or "no such CAN interface 'ehsnosuch0'" in msg), msg


@pytest.mark.parametrize("argv", [["-b", "0"], ["-b", "fast"], ["--rx-buffer", "-1"]])
def test_bad_bus_options_exit_2(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2
    assert "error: argument" in capsys.readouterr().err


def test_preallocated_message_can_be_sent_again_after_changing(virtual_channel) -> None:
    c = load_codecs()["Valve_Command"]
    with open_bus("virtual", virtual_channel) as tx, open_bus("virtual", virtual_channel) as rx:
        for sp in (10.0, -20.0):
            c.set(ControlWord=7, SpoolSetpoint=sp)
            c.pack(1)
            tx.send(c.msg)
        c.set(SpoolSetpoint=99.0)
        c.pack(2)  # mutating after send must not change what was sent
        got = _drain(rx)
        rcv = load_codecs()["Valve_Command"]
        assert [rcv.unpack(m.data) for m in got] == [0, 0]
        assert rcv.values[rcv.index("SpoolSetpoint")] == pytest.approx(-20.0, abs=0.01)
        assert got[0].data != got[1].data


# -- kernel SocketCAN (run in the micro-VM by tools/test) ------------------------------------
def _ip(*args: str) -> None:
    ip = shutil.which("ip", path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")
    assert ip, "the 'ip' command (iproute2) is needed to create a test vcan interface"
    subprocess.run([ip, *args], check=True, capture_output=True, timeout=20)


@pytest.mark.vcan
def test_kernel_filters_on_vcan(vcan0) -> None:
    with open_bus("socketcan", vcan0, receive_ids=[0x190, 0x1A0]) as rx, \
            open_bus("socketcan", vcan0) as tx:
        assert rx._is_filtered  # installed with CAN_RAW_FILTER, not filtered in Python
        _send_ids(tx, [0x080, 0x190, 0x191, 0x1A0, 0x220])
        assert [m.arbitration_id for m in _drain(rx, 1.0)] == [0x190, 0x1A0]


@pytest.mark.vcan
def test_reusing_the_message_on_socketcan(vcan0) -> None:
    c = load_codecs()["LVDT_Position"]
    with open_bus("socketcan", vcan0, receive_ids=[0x190]) as rx, \
            open_bus("socketcan", vcan0) as tx:
        for k, y in enumerate((0.1, -0.2)):
            c.set(Position=y)
            c.pack(k)
            tx.send(c.msg)
        c.set(Position=1.5)
        c.pack(9)
        rcv = load_codecs()["LVDT_Position"]
        got = [(rcv.unpack(m.data), rcv.values[0]) for m in _drain(rx, 1.0)]
        assert got == [(0, pytest.approx(0.1)), (0, pytest.approx(-0.2))]


@pytest.mark.vcan
def test_rx_buffer_on_socketcan(vcan0) -> None:
    with open_bus("socketcan", vcan0) as bus:
        default = bus.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    with open_bus("socketcan", vcan0, rx_buffer=4 * default) as bus:
        got = bus.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        # root (the micro-VM) forces it; elsewhere net.core.rmem_max caps it
        assert got > default
        assert _set_rx_buffer(bus, "socketcan", 8192) == bus.socket.getsockopt(
            socket.SOL_SOCKET, socket.SO_RCVBUF)


@pytest.mark.vcan
def test_no_such_device_and_device_down(vcan0) -> None:
    with pytest.raises(BusOpenError, match="no such CAN interface 'ehsnosuch0'.*ip link add"):
        open_bus("socketcan", "ehsnosuch0")
    _ip("link", "add", "dev", "ehsdown0", "type", "vcan")  # created down
    try:
        with pytest.raises(BusOpenError, match="'ehsdown0' is down .sudo ip link set ehsdown0 up"):
            open_bus("socketcan", "ehsdown0")
    finally:
        _ip("link", "del", "dev", "ehsdown0")


def test_permission_and_other_os_errors_become_one_line() -> None:
    """The errno -> message table (EPERM cannot be provoked as root or in the VM)."""
    import errno

    from ehs_rt.can.bus import _explain_os_error
    perm = _explain_os_error(OSError(errno.EPERM, "Operation not permitted"), "socketcan", "can0")
    assert perm == "cannot open socketcan:can0: permission denied (Operation not permitted)"
    down = _explain_os_error(OSError(errno.ENETDOWN, "Network is down"), "socketcan", "can0")
    assert "'can0' is down (sudo ip link set can0 up)" in down
    other = _explain_os_error(OSError(errno.EBUSY, "Device or resource busy"), "pcan", None)
    assert other == "cannot open pcan: Device or resource busy"
