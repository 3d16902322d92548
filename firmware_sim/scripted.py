"""A scripted controller for the emulator: sends SYNC, Valve_Command and EStop frames and
collects the answers. Used by the tests, the benchmark and anyone who wants to poke the rig
without the daemon.

Example::

    ctl = ScriptedController(can.Bus(interface="virtual", channel="rig"))
    ctl.sync(0)
    lvdt = ctl.wait_for("LVDT_Position", timeout=1.0)    # dict of physical values
    ctl.command(7, spool_pct=10.0, counter=0)             # ACTIVE, 10 % spool
"""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

import can

from ehs_rt.can import Reject, load_codecs


class ScriptedController:
    """The controller side of the bus, one frame at a time (not real-time)."""

    def __init__(self, bus: can.BusABC, codecs=None) -> None:
        self.bus = bus
        self.codecs = codecs if codecs is not None else load_codecs()
        self._sync = self.codecs["SYNC"]
        self._cmd = self.codecs["Valve_Command"]
        self._estop = self.codecs["EStop"]
        self._estop_counter = 0
        #: every valid frame received, by message name: list of value dicts (plus "_t")
        self.received: dict[str, list[dict[str, Any]]] = defaultdict(list)
        #: frames that failed to decode, by message name: list of Reject names
        self.bad: dict[str, list[str]] = defaultdict(list)

    def sync_message(self, k: int) -> can.Message:
        self._sync.values[0] = k & 0xFF
        self._sync.pack(k & 0xFF)
        return can.Message(arbitration_id=self._sync.frame_id, is_extended_id=False,
                           data=bytes(self._sync.data))

    def command_message(self, control_word: int, spool_pct: float = 0.0,
                        hold_pct: float = 0.0, counter: int = 0,
                        corrupt_crc: bool = False) -> can.Message:
        self._cmd.set(ControlWord=control_word, SpoolSetpoint=spool_pct, HoldSetpoint=hold_pct)
        data = bytearray(self._cmd.pack(counter & 0xFF))
        if corrupt_crc:
            data[7] ^= 0xFF
        return can.Message(arbitration_id=self._cmd.frame_id, is_extended_id=False,
                           data=bytes(data))

    def estop_message(self, command: int) -> can.Message:
        self._estop.set(Command=command)
        self._estop.pack(self._estop_counter)
        self._estop_counter = (self._estop_counter + 1) & 0xFF
        return can.Message(arbitration_id=self._estop.frame_id, is_extended_id=False,
                           data=bytes(self._estop.data))

    def sync(self, k: int) -> None:
        self.bus.send(self.sync_message(k))

    def command(self, control_word: int, spool_pct: float = 0.0, hold_pct: float = 0.0,
                counter: int = 0, corrupt_crc: bool = False) -> None:
        self.bus.send(self.command_message(control_word, spool_pct, hold_pct, counter, corrupt_crc))

    def estop(self, command: int) -> None:
        self.bus.send(self.estop_message(command))

    def decode(self, msg: can.Message) -> tuple[str, dict[str, Any] | None]:
        """(message name, values) of a received frame; values None if it did not decode."""
        codec = self.codecs.by_id.get(msg.arbitration_id)
        if codec is None:
            return f"0x{msg.arbitration_id:03X}", None
        reason = codec.unpack(msg.data)
        if reason != Reject.OK:
            self.bad[codec.name].append(Reject(reason).name)
            return codec.name, None
        values = codec.as_dict()
        values["_t"] = msg.timestamp
        self.received[codec.name].append(values)
        return codec.name, values

    def drain(self, timeout: float = 0.0) -> int:
        """Decode every frame waiting (the first wait up to ``timeout``); returns how many."""
        n = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            self.decode(msg)
            n += 1
            msg = self.bus.recv(0.0)
        return n

    def wait_for(self, name: str, timeout: float = 1.0, **match: Any) -> dict[str, Any] | None:
        """Decode frames until one of message ``name`` (with the given values) arrives."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            msg = self.bus.recv(left)
            if msg is None:
                return None
            got, values = self.decode(msg)
            if got == name and values is not None and all(values.get(k) == v for k, v in match.items()):
                return values
