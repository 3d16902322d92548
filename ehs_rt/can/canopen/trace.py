"""A CANopen start-up as readable lines (docs/canopen.md's start-up log, a test's check
that the doc is what the code sends): NMT commands, boot-ups, expedited SDO transfers
(request and response on one line), EMCYs. Periodic heartbeats are left out (their
timing interleaves them differently run to run)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ehs_rt.can.canopen import objects as co

_NMT = {co.NMT_START: "start", co.NMT_STOP: "stop", co.NMT_PRE_OPERATIONAL: "enter pre-operational",
        co.NMT_RESET_NODE: "reset node", co.NMT_RESET_COMMUNICATION: "reset communication"}


def _obj(data: bytes) -> str:
    return f"0x{data[1] | data[2] << 8:04X}:{data[3]:02X}"


def _value(data: bytes, cmd: int) -> int:
    n = 4 - ((cmd >> 2) & 3) if cmd & 1 else 4
    return int.from_bytes(data[4:4 + n], "little")


def describe(frames: Iterable[Any]) -> list[str]:
    """Lines of ``frames`` (python-can messages in bus order)."""
    lines: list[str] = []
    pending: dict[int, str] = {}
    for m in frames:
        fid, data = m.arbitration_id, bytes(m.data)
        if fid == co.NMT_ID and len(data) == 2:
            who = "all nodes" if data[1] == 0 else f"node 0x{data[1]:02X}"
            lines.append(f"NMT {_NMT.get(data[0], hex(data[0]))}, {who}")
        elif co.HEARTBEAT_BASE < fid <= co.HEARTBEAT_BASE + 127 and data[:1] == b"\x00":
            lines.append(f"0x{fid - co.HEARTBEAT_BASE:02X} boot-up")
        elif co.SDO_RX_BASE < fid <= co.SDO_RX_BASE + 127 and len(data) == 8:
            node = fid - co.SDO_RX_BASE
            cmd = data[0]
            if cmd >> 5 == 1:
                pending[node] = f"0x{node:02X} SDO write {_obj(data)} = 0x{_value(data, cmd):X}"
            elif cmd >> 5 == 2:
                pending[node] = f"0x{node:02X} SDO read {_obj(data)}"
            else:
                lines.append(f"0x{node:02X} SDO request 0x{cmd:02X} {_obj(data)}")
        elif co.SDO_TX_BASE < fid <= co.SDO_TX_BASE + 127 and len(data) == 8:
            node = fid - co.SDO_TX_BASE
            req = pending.pop(node, f"0x{node:02X} SDO ?")
            cmd = data[0]
            if cmd == 0x80:
                lines.append(f"{req} -> abort 0x{int.from_bytes(data[4:8], 'little'):08X}")
            elif cmd == 0x60:
                lines.append(f"{req} -> ok")
            elif cmd >> 5 == 2 and cmd & 2:
                lines.append(f"{req} -> 0x{_value(data, cmd):X}")
            else:
                lines.append(f"{req} -> response 0x{cmd:02X}")
        elif co.EMCY_BASE < fid <= co.EMCY_BASE + 127 and len(data) == 8:
            code = data[0] | data[1] << 8
            lines.append(f"0x{fid - co.EMCY_BASE:02X} EMCY 0x{code:04X} ({co.emcy_meaning(code)})")
    return lines
