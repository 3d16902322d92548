"""Hand-written per-cycle codecs of the CANopen profile: SYNC per CiA 301, the valve's RPDO
and TPDO (CiA 408), the position (CiA 406) and pressure (CiA 404) TPDOs.

They are compiled once, at start-up, from the PDO mappings read back from the devices
(:class:`PdoLayout`), and then offer the DBC codecs' interface to the loop (``values``,
``index(name)``, ``pack(counter)``, ``unpack(data, base, span)``, ``msg``, ``frame_id``)
under the DBC's message and signal names, so the cycle is the same for both profiles.
Nothing here imports ``canopen`` and nothing allocates per frame beyond the ints and
floats Python creates and the one tuple ``struct`` returns (as the DBC codecs).

A PDO carries no counter and no CRC: ``unpack`` checks the length against the mapping
(``Reject.DLC``) and the ranges the loop relies on; ``counter`` stays -1, so the
validator's counter rules do not apply and freshness is "the first frame of that id
after SYNC k, before the window closes" (the loop's sync sampling).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can

from ehs_rt.can.canopen import cia408
from ehs_rt.can.cia408 import DeviceState, ValveFaultCode
from ehs_rt.can.canopen.objects import (OD_POSITION_VALUE, OD_SPOOL_ACTUAL, OD_SPOOL_SETPOINT,
                                        OD_VALVE_CONTROL_WORD, OD_VALVE_STATUS_WORD,
                                        SPOOL_FULL_SCALE, SYNC_COUNTER_MAX, SYNC_COUNTER_MIN,
                                        SYNC_ID)
from ehs_rt.can.reject import Reject
from ehs_rt.config import ConfigError

_OK, _DLC, _RANGE = int(Reject.OK), int(Reject.DLC), int(Reject.RANGE)
_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
            (32, False): "I", (32, True): "i"}


@dataclass(frozen=True)
class MappedObject:
    """One entry of a PDO mapping: object ``index:subindex``, ``bits`` long."""

    index: int
    subindex: int
    bits: int
    signed: bool = False

    @property
    def key(self) -> tuple[int, int]:
        return (self.index, self.subindex)

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X} ({self.bits} bits)"


class PdoLayout:
    """The byte layout of one PDO from its mapping (byte-aligned 8/16/32-bit objects).

    :raises ConfigError: an entry of another size, or more than 8 bytes in all.
    """

    def __init__(self, entries: Sequence[MappedObject]) -> None:
        fmt = "<"
        offsets: dict[tuple[int, int], int] = {}
        off = 0
        for e in entries:
            f = _FORMATS.get((e.bits, e.signed))
            if f is None:
                raise ConfigError(f"PDO mapping entry {e}: only 8, 16 and 32-bit objects "
                                  "are supported")
            offsets[e.key] = off
            fmt += f
            off += e.bits // 8
        if off > 8:
            raise ConfigError(f"PDO mapping of {off} bytes exceeds a classic CAN frame's 8")
        self.entries = tuple(entries)
        self.struct = struct.Struct(fmt)
        self.length = off
        self.offsets = offsets
        #: position of each object in ``struct.unpack`` order
        self.position = {e.key: i for i, e in enumerate(self.entries)}

    def has(self, index: int, subindex: int = 0) -> bool:
        return (index, subindex) in self.position

    def field(self, index: int, subindex: int = 0) -> tuple[int, struct.Struct]:
        """(byte offset, a one-field Struct) of a mapped object."""
        key = (index, subindex)
        if key not in self.position:
            raise ConfigError(f"object 0x{index:04X}:{subindex:02X} is not mapped; the PDO "
                              "maps " + (", ".join(map(str, self.entries)) or "nothing"))
        e = self.entries[self.position[key]]
        return self.offsets[key], struct.Struct("<" + _FORMATS[(e.bits, e.signed)])

    def encode(self, raws: Mapping[tuple[int, int], int]) -> bytes:
        """The frame's bytes for raw values by (index, subindex) (0 where absent; for the
        emulator and tests, not the cycle)."""
        return self.struct.pack(*(int(raws.get(e.key, 0)) for e in self.entries))

    def decode(self, data: bytes | bytearray) -> dict[tuple[int, int], int]:
        """Raw values by (index, subindex); ``ValueError`` if the length is not the mapping's."""
        if len(data) != self.length:
            raise ValueError(f"{len(data)} bytes, the mapping has {self.length}")
        return dict(zip((e.key for e in self.entries), self.struct.unpack(bytes(data))))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PdoLayout) and self.entries == other.entries

    def __hash__(self) -> int:
        return hash(self.entries)

    def __repr__(self) -> str:
        return "PdoLayout(" + ", ".join(map(str, self.entries)) + ")"


#: CiA 301 data types INTEGER8, INTEGER16, INTEGER32 (the signed ones a PDO maps here)
SIGNED_TYPES = (0x2, 0x3, 0x4)


def layout_of(od: Any, entries: Sequence[tuple[int, int, int]]) -> PdoLayout:
    """A PDO's layout from its mapping entries (index, subindex, bits), each object's
    signedness from the device's object dictionary ``od`` (a ``canopen``
    ObjectDictionary: ``od[index]`` a variable with ``data_type``, or a record / array
    whose ``[subindex]`` is one)."""
    mapped = []
    for index, sub, bits in entries:
        obj = od[index]
        var = obj if hasattr(obj, "data_type") else obj[sub]
        mapped.append(MappedObject(index, sub, bits, var.data_type in SIGNED_TYPES))
    return PdoLayout(mapped)


@dataclass(frozen=True)
class PdoSignal:
    """A signal's name and value names (the DBC codec's ``signals[i]`` for tools)."""

    name: str
    choices: Mapping[int, str]


class _FrameCodec:
    """The DBC codec's interface over a CANopen frame (see the module's docstring)."""

    name = ""
    signal_names: tuple[str, ...] = ()
    choices: Mapping[str, Mapping[int, str]] = {}
    #: no counter in the frame (the loop's sync sampling reads none)
    has_counter = False

    def __init__(self, frame_id: int, length: int) -> None:
        self.frame_id = frame_id
        self.length = length
        self.values: list[float | int] = [0.0] * len(self.signal_names)
        self.data = bytearray(length)
        self.msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=self.data)
        self.signals = [PdoSignal(n, self.choices.get(n, {})) for n in self.signal_names]
        self.counter = -1        #: PDOs carry no counter
        self.seen_counter = -1
        self.saturated = 0

    def index(self, name: str) -> int:
        try:
            return self.signal_names.index(name)
        except ValueError:
            raise KeyError(f"{self.name} has no signal {name!r}; it has: "
                           + ", ".join(self.signal_names)) from None

    def as_dict(self) -> dict[str, float | int]:
        return dict(zip(self.signal_names, self.values))

    def pack(self, counter: int = 0) -> bytearray:
        return self.data

    def unpack(self, data: bytes | bytearray, base: int = 0, span: int = 255) -> int:
        return _OK if len(data) == self.length else _DLC


class SyncCodec(_FrameCodec):
    """SYNC per CiA 301: DLC 0 when ``overflow`` (0x1019) is 0, else DLC 1 with a counter
    that runs 1..overflow and wraps to 1 (its own count of SYNCs sent: a skipped deadline
    sends none). ``pack``'s argument (the loop's k) is ignored."""

    name = "SYNC"
    signal_names = ("Counter",)

    def __init__(self, overflow: int = 0) -> None:
        if overflow != 0 and not SYNC_COUNTER_MIN <= overflow <= SYNC_COUNTER_MAX:
            raise ConfigError(f"SYNC counter overflow value {overflow!r} is invalid; valid: 0 "
                              f"(no counter) or {SYNC_COUNTER_MIN}..{SYNC_COUNTER_MAX} (CiA 301 "
                              "0x1019)")
        super().__init__(SYNC_ID, 1 if overflow else 0)
        self.overflow = overflow
        self._next = 1
        self.values = [0]

    def pack(self, counter: int = 0) -> bytearray:
        if self.overflow:
            c = self._next
            self.data[0] = c
            self.values[0] = c
            self._next = 1 if c >= self.overflow else c + 1
        return self.data

    def unpack(self, data: bytes | bytearray, base: int = 0, span: int = 255) -> int:
        """A consumer's check: the length the overflow value implies, the counter 1..N."""
        if len(data) != self.length:
            return _DLC
        if self.overflow:
            c = data[0]
            if not 1 <= c <= self.overflow:
                return _RANGE
            self.values[0] = c
        return _OK


class ValveCommandPdo(_FrameCodec):
    """The valve's RPDO: control word 0x6040 and spool set-point 0x6300:1 (``SpoolSetpoint``
    in %, ``full_scale`` counts = 100 %, saturated to the field). ``HoldSetpoint`` has no
    place in it: the valve's hold set-point (0x6314) is written by SDO at start-up."""

    name = "Valve_Command"
    signal_names = ("ControlWord", "SpoolSetpoint", "HoldSetpoint")

    def __init__(self, frame_id: int, layout: PdoLayout, full_scale: int = SPOOL_FULL_SCALE) -> None:
        super().__init__(frame_id, layout.length)
        self.layout = layout
        self._o_word, self._s_word = layout.field(OD_VALVE_CONTROL_WORD, 0)
        self._o_sp, self._s_sp = layout.field(OD_SPOOL_SETPOINT, 1)
        self._counts_per_pct = full_scale / 100.0
        self.values = [0, 0.0, 0.0]

    def pack(self, counter: int = 0) -> bytearray:
        v = self.values
        raw = v[1] * self._counts_per_pct
        if raw != raw:
            raise ValueError("Valve_Command.SpoolSetpoint is NaN")
        raw = round(raw) if -32768.0 <= raw <= 32767.0 else (32767 if raw > 0 else -32768)
        self._s_word.pack_into(self.data, self._o_word, int(v[0]) & 0xFFFF)
        self._s_sp.pack_into(self.data, self._o_sp, raw)
        return self.data


class ValveStatusPdo(_FrameCodec):
    """The valve's TPDO: status word 0x6041 decoded to ``DeviceState`` (CiA 408 DSM, R = 0
    is a fault state), spool actual value 0x6301:1 in % when mapped (else NaN).
    ``FaultCode`` and ``CommandRejects`` are 0: the status word has no fault code (an EMCY
    names the fault)."""

    name = "Valve_Status"
    signal_names = ("DeviceState", "SpoolActual", "FaultCode", "CommandRejects")
    choices = {"DeviceState": {int(s): s.name for s in DeviceState},
               "FaultCode": {int(c): c.name for c in ValveFaultCode}}

    def __init__(self, frame_id: int, layout: PdoLayout, full_scale: int = SPOOL_FULL_SCALE) -> None:
        super().__init__(frame_id, layout.length)
        self.layout = layout
        self._st = layout.struct
        layout.field(OD_VALVE_STATUS_WORD, 0)  # raises, naming the mapping, if not mapped
        self._i_sw = layout.position[(OD_VALVE_STATUS_WORD, 0)]
        self._i_act = layout.position.get((OD_SPOOL_ACTUAL, 1), -1)
        self._pct_per_count = 100.0 / full_scale
        self.values = [0, math.nan, 0, 0]
        self.status_word = 0

    def unpack(self, data: bytes | bytearray, base: int = 0, span: int = 255) -> int:
        if len(data) != self.length:
            return _DLC
        raw = self._st.unpack_from(data)
        sw = raw[self._i_sw]
        self.status_word = sw
        v = self.values
        v[0] = cia408.STATE_BY_BITS[sw & 15]
        if self._i_act >= 0:
            v[1] = raw[self._i_act] * self._pct_per_count
        return _OK


class PositionPdo(_FrameCodec):
    """The position transducer's TPDO (CiA 406): position value 0x6004 x ``step_m``
    (``Position`` [m]); ``SensorFault`` and ``OutOfRange`` are 0 (a CiA 406 device reports
    those by EMCY and its alarm objects)."""

    name = "LVDT_Position"
    signal_names = ("Position", "SensorFault", "OutOfRange")

    def __init__(self, frame_id: int, layout: PdoLayout, step_m: float) -> None:
        super().__init__(frame_id, layout.length)
        if not step_m > 0:
            raise ConfigError(f"position step {step_m!r} m is invalid; valid: > 0")
        self.layout = layout
        self._o, self._s = layout.field(OD_POSITION_VALUE, 0)
        self.step_m = step_m
        self.values = [0.0, 0, 0]

    def unpack(self, data: bytes | bytearray, base: int = 0, span: int = 255) -> int:
        if len(data) != self.length:
            return _DLC
        self.values[0] = self._s.unpack_from(data, self._o)[0] * self.step_m
        return _OK

    def pack(self, counter: int = 0) -> bytearray:  # for tests and tools
        self._s.pack_into(self.data, self._o, round(self.values[0] / self.step_m))
        return self.data


class PressurePdo(_FrameCodec):
    """The pressure node's TPDO (CiA 404): the analogue inputs' process values of the
    channels mapped for P_A, P_B and P_S (P_S NaN when only two are given: the supply
    plausibility check then has nothing to check), x ``pa_per_count`` [Pa]. A negative
    pressure is a ``Reject.RANGE`` (a broken transducer)."""

    name = "Pressure"
    signal_names = ("P_A", "P_B", "P_S")

    def __init__(self, frame_id: int, layout: PdoLayout, channels: Sequence[tuple[int, int]],
                 pa_per_count: float) -> None:
        super().__init__(frame_id, layout.length)
        if not pa_per_count > 0:
            raise ConfigError(f"pressure scale {pa_per_count!r} Pa per count is invalid; valid: > 0")
        if len(channels) not in (2, 3):
            raise ConfigError("the pressure PDO needs the objects of P_A, P_B (and P_S)")
        self.layout = layout
        self._st = layout.struct
        for ch in channels:
            layout.field(*ch)  # raises, naming the mapping, if one is not mapped
        self._i_a = layout.position[channels[0]]
        self._i_b = layout.position[channels[1]]
        self._i_s = layout.position[channels[2]] if len(channels) == 3 else -1
        self.scale = pa_per_count
        self.values = [0.0, 0.0, math.nan]

    def unpack(self, data: bytes | bytearray, base: int = 0, span: int = 255) -> int:
        if len(data) != self.length:
            return _DLC
        raw = self._st.unpack_from(data)
        a, b = raw[self._i_a], raw[self._i_b]
        ps = raw[self._i_s] if self._i_s >= 0 else 0
        if a < 0 or b < 0 or ps < 0:
            return _RANGE
        v = self.values
        v[0] = a * self.scale
        v[1] = b * self.scale
        if self._i_s >= 0:
            v[2] = ps * self.scale
        return _OK

    def pack(self, counter: int = 0) -> bytearray:  # for tests and tools
        v = self.values
        raws = {self.layout.entries[self._i_a].key: round(v[0] / self.scale),
                self.layout.entries[self._i_b].key: round(v[1] / self.scale)}
        if self._i_s >= 0 and v[2] == v[2]:
            raws[self.layout.entries[self._i_s].key] = round(v[2] / self.scale)
        self.data[:] = self.layout.encode(raws)
        return self.data


class ProfileCodecs(Mapping[str, Any]):
    """The loop's codecs under the CANopen profile: the PDO codecs above for SYNC, the
    sensors and the valve, the DBC's own for the controller's frames (Controller_Status =
    its TPDO1 0x181, Controller_Estimates = TPDO2 0x281, the heartbeat 0x701) and the
    supervisor's (EStop, Setpoint)."""

    def __init__(self, dbc_codecs: Mapping[str, Any], pdo_codecs: Sequence[_FrameCodec]) -> None:
        self._by_name: dict[str, Any] = dict(dbc_codecs)
        for c in pdo_codecs:
            self._by_name[c.name] = c
        self.by_id = {c.frame_id: c for c in self._by_name.values()}
        self.path = getattr(dbc_codecs, "path", None)
        self.db = getattr(dbc_codecs, "db", None)

    def __getitem__(self, name: str) -> Any:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in the CANopen profile; messages: "
                           + ", ".join(self._by_name)) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._by_name)

    def __len__(self) -> int:
        return len(self._by_name)

    def ids(self, names: Sequence[str]) -> list[int]:
        return [self[n].frame_id for n in names]
