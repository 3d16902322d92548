"""Traffic recorded with python-can's can.Logger decodes with `python -m cantools decode`."""

from __future__ import annotations

import re
import subprocess
import sys

import can

from ehs_rt.can import DEFAULT_DBC, load_codecs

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
    for (name, fields), (want_name, sent) in zip(decoded, TRAFFIC.items()):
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
