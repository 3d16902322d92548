"""Traffic recorded with python-can's can.Logger decodes with `python -m cantools decode`."""

from __future__ import annotations

import re
import subprocess
import sys

import can
import pytest

from ehs_rt.can import DEFAULT_DBC, load_codecs
from realclock import wait_until as _wait_for

#: frames sent, by message: the values to pack
TRAFFIC = {
    "SYNC": {},
    "LVDT_Position": {"Position": -0.01234567, "SensorFault": 0, "OutOfRange": 1},
    "Pressure": {"P_A": 12.5e6, "P_B": 3.25e6, "P_S": 21e6},
    "Valve_Command": {"ControlWord": "ACTIVE", "SpoolSetpoint": -42.5, "HoldSetpoint": 1.0},
    "Valve_Status": {"DeviceState": "HOLD", "SpoolActual": 3.0, "FaultCode": "NONE",
                     "CommandRejects": 2},
    "Controller_Status": {"State": "FAULT", "FaultCode": "SENSOR_TIMEOUT",
                          "TrackingError": -1.5e-4, "Overruns": 7},
    "Controller_Estimates": {"x2_hat": -0.0123, "xe1_hat": 1.5, "xe2_hat": -250.0},
    "Setpoint": {"PositionRef": 0.05, "VelocityRef": -0.2},
    "EStop": {"Command": "STOP"},
    "Heartbeat_Valve": {"NMTState": "OPERATIONAL"},
}
LINE = re.compile(r"::\s*(\w+)\((.*)\)\s*$")


def _decode(log_text: str) -> list[tuple[str, dict[str, str]]]:
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                          str(DEFAULT_DBC)], input=log_text, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    decoded = []
    for line in out.stdout.splitlines():
        m = LINE.search(line)
        assert m, f"cantools did not decode: {line!r}"
        fields = dict(part.split(": ", 1) for part in m.group(2).split(", "))
        decoded.append((m.group(1), fields))
    return decoded


def _check(decoded, codecs) -> None:
    assert [name for name, _ in decoded] == list(TRAFFIC)
    for (name, fields), (_, sent) in zip(decoded, TRAFFIC.items()):
        codec = codecs[name]
        for sig, value in sent.items():
            spec = codec.signals[codec.index(sig)]
            text = fields[sig].removesuffix(f" {spec.unit}") if spec.unit else fields[sig]
            if isinstance(value, str):
                assert text == value, (name, sig, text)
            else:
                assert abs(float(text) - value) <= 0.5 * spec.scale * (1 + 1e-9), (name, sig)
        if "Counter" in codec.signal_names:
            assert int(fields["Counter"]) == list(TRAFFIC).index(name)


def test_logger_log_decodes_with_cantools(tmp_path, virtual_channel) -> None:
    """Frames sent by one node over the virtual bus, recorded by can.Logger (the format of
    `python -m can.logger -f run.log`, i.e. candump -l), decoded by cantools."""
    codecs = load_codecs()
    log_path = tmp_path / "run.log"
    with can.Bus(interface="virtual", channel=virtual_channel) as tx, \
            can.Bus(interface="virtual", channel=virtual_channel) as rx:
        logger = can.Logger(str(log_path))
        try:
            for k, (name, values) in enumerate(TRAFFIC.items()):
                c = codecs[name].set(**values)
                c.pack(k)
                tx.send(c.msg)  # the preallocated message; virtual copies on send
            for _ in TRAFFIC:
                msg = rx.recv(timeout=5.0)
                assert msg is not None, "frame lost on the virtual bus"
                logger(msg)
        finally:
            logger.stop()
    text = log_path.read_text()
    assert text.count("\n") == len(TRAFFIC), text
    _check(_decode(text), codecs)


def test_candump_screen_format_decodes_with_cantools() -> None:
    """`candump vcan0 | python -m cantools decode dbc/ehs.dbc` (candump's default format)."""
    codecs = load_codecs()
    lines = []
    for k, (name, values) in enumerate(TRAFFIC.items()):
        c = codecs[name].set(**values)
        c.pack(k)
        hexbytes = " ".join(f"{b:02X}" for b in c.data)
        lines.append(f"  vcan0  {c.frame_id:03X}   [{c.length}]  {hexbytes}")
    _check(_decode("\n".join(lines) + "\n"), codecs)


# --- the daemon's --candump thread (ehs_rt.runtime.candump) ---------------------------------

class Chatter:
    """A node that never falls silent (a real-time emulator's 100 Hz Valve_Status): one
    frame every ``period_s`` until stopped."""

    def __init__(self, channel: str, period_s: float = 0.002) -> None:
        import threading

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.period_s = period_s
        self.sent = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.wait(self.period_s):
            self.bus.send(can.Message(arbitration_id=0x1A0, is_extended_id=False,
                                      data=bytes(8)))
            self.sent += 1

    def stop(self) -> None:
        self._halt.set()
        self._thread.join()
        self.bus.shutdown()


def _thread_errors(monkeypatch) -> list:
    import threading

    errors: list = []
    monkeypatch.setattr(threading, "excepthook", lambda args: errors.append(args.exc_value))
    return errors


@pytest.mark.timing  # real clock: how long the stop takes, threads of their own
def test_candump_stops_promptly_on_a_bus_that_never_falls_silent(tmp_path, virtual_channel,
                                                                 monkeypatch) -> None:
    """The stop drains what is queued for at most drain_s (0.3 s) and returns, although
    the bus never falls silent; the frame sent just before it is in the log. The writer
    is first let catch up with the chatter (60 frames written), so what the stop has to
    drain is a few frames on any machine; an attempt whose stop a starved machine still
    kept over 2 s is run once more with its figures and the load (tests/realclock.py)."""
    import time

    from realclock import retry_when_spoiled

    from ehs_rt.runtime.candump import CandumpWriter

    errors = _thread_errors(monkeypatch)

    def attempt():
        chatter = Chatter(virtual_channel)
        dump_bus = can.Bus(interface="virtual", channel=virtual_channel)
        sender = can.Bus(interface="virtual", channel=virtual_channel)
        log = tmp_path / f"run-{time.monotonic_ns()}.log"
        try:
            writer = CandumpWriter(dump_bus, str(log), drain_s=0.3)
            caught_up = _wait_for(lambda: writer.frames >= 60)
            sender.send(can.Message(arbitration_id=0x220, is_extended_id=False, data=bytes(8)))
            t0 = time.monotonic()
            writer.stop()  # the frame sent just before (the shutdown command) is in the log
            took = time.monotonic() - t0
            alive = writer._thread.is_alive()
            dump_bus.shutdown()  # the bus goes away only after the thread has ended
        finally:
            chatter.stop()
            sender.shutdown()
        return writer, log.read_text().splitlines(), took, alive, caught_up, chatter.sent

    def spoiled(outcome):
        writer, lines, took, alive, caught_up, sent = outcome
        if not alive and took >= 2.0:
            return f"the stop took {took:.2f} s ({writer.frames} of {sent} frames written)"
        return None

    writer, lines, took, alive, caught_up, sent = retry_when_spoiled(attempt, spoiled,
                                                                     attempts=2)
    assert caught_up, f"the writer wrote {writer.frames} of {sent} frames in 10 s"
    assert not alive and took < 2.0, took
    assert errors == []
    assert any(" 220#" in line for line in lines)
    assert writer.frames == len(lines) > 50 and writer.complete


def test_candump_on_a_full_disk_warns_once_and_keeps_going(tmp_path, virtual_channel,
                                                           monkeypatch) -> None:
    """A write that fails (ENOSPC) stops the log with one warning; the thread goes on
    reading (and dropping) the bus. Each step waits for what it needs (frames written, a
    failed write, frames read after it), not for a fixed time."""
    import errno
    import os

    from ehs_rt.runtime.candump import CandumpWriter

    errors = _thread_errors(monkeypatch)
    chatter = Chatter(virtual_channel)
    dump_bus = can.Bus(interface="virtual", channel=virtual_channel)
    warnings: list[str] = []
    try:
        writer = CandumpWriter(dump_bus, str(tmp_path / "run.log"), on_error=warnings.append)
        assert _wait_for(lambda: writer.frames >= 20), writer.frames
        real = writer.writer.on_message_received
        calls = {"n": 0}
        reads = {"n": 0}
        real_recv = writer._recv

        def counting_recv(timeout):
            msg = real_recv(timeout)
            reads["n"] += msg is not None
            return msg

        def full(msg):
            calls["n"] += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        writer._recv = counting_recv
        writer.writer.on_message_received = full
        assert _wait_for(lambda: calls["n"] >= 1 and reads["n"] >= 30), (calls, reads)
        assert writer._thread.is_alive()  # still reading (and dropping) the bus
        writer.writer.on_message_received = real
        writer.stop()
        dump_bus.shutdown()
    finally:
        chatter.stop()
    assert errors == [] and calls["n"] == 1  # one failed write, then it stops writing
    assert len(warnings) == 1 and "No space left on device" in warnings[0]
    assert not writer.complete and writer.error == warnings[0]


def test_candump_refuses_a_format_python_can_cannot_write(tmp_path, virtual_channel) -> None:
    import pytest

    from ehs_rt.config import ConfigError
    from ehs_rt.runtime.candump import CandumpWriter, check_log_path

    with pytest.raises(ConfigError, match=r"--candump '.*x\.weird': python-can writes no "
                                          r"'\.weird' log; valid suffixes: .*\.log"):
        check_log_path(str(tmp_path / "x.weird"))
    check_log_path(str(tmp_path / "x.log.gz"))  # compressed text formats are fine
    (tmp_path / "old.log").write_text("(1.0) vcan0 080#00 R\n")
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        writer = CandumpWriter(bus, str(tmp_path / "old.log"))
        writer.stop()
    finally:
        bus.shutdown()
    assert writer.kept == [(tmp_path / "old.log", tmp_path / "old.1.log")]
    assert (tmp_path / "old.1.log").read_text() == "(1.0) vcan0 080#00 R\n"
