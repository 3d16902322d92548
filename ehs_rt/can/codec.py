"""Precompiled frame codecs, derived once from the DBC.

cantools reads ``dbc/ehs.dbc`` at start-up; from each message's signals this module derives
a ``struct`` layout (one field per byte-aligned signal, one shared field per group of bit
fields), the scale factors, the raw range limits and the E2E CRC tables, and generates a
specialised ``pack``/``unpack`` pair per message. In the loop nothing else runs: no
cantools, no dictionaries, no per-signal loops; the only objects created per frame are the
ints and floats Python itself creates.

Example::

    codecs = load_codecs()                       # the repo's dbc/ehs.dbc
    cmd = codecs["Valve_Command"]
    cmd.values[cmd.index("ControlWord")] = 7     # ACTIVE
    cmd.values[cmd.index("SpoolSetpoint")] = 12.5  # %
    bus.send(cmd.pack(k & 0xFF) and cmd.msg)     # cmd.msg wraps cmd.data (preallocated)

    pos = codecs.by_id[0x190]
    if pos.unpack(msg.data) == Reject.OK:
        y = pos.values[0]                        # m
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can
import cantools

from ehs_rt.can.crc import PROTECTED_BYTES, e2e_crc, field_table, id_constant
from ehs_rt.config import ConfigError

_REPO_DBC = Path(__file__).resolve().parents[2] / "dbc" / "ehs.dbc"
_PACKAGED_DBC = Path(__file__).resolve().parents[1] / "data" / "ehs.dbc"
#: the CAN contract shipped with ehs-rt (the repo's ``dbc/ehs.dbc``)
DEFAULT_DBC: Path = _REPO_DBC if _REPO_DBC.exists() or not _PACKAGED_DBC.exists() else _PACKAGED_DBC

#: names of the E2E signals every 8-byte frame ends with
COUNTER = "Counter"
CRC = "CRC"

_INT_CODES = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h",
              (4, False): "I", (4, True): "i", (8, False): "Q", (8, True): "q"}
#: what a bad value raises inside the fast pack (then the slow, saturating path runs)
_PACK_ERRORS = (struct.error, TypeError, IndexError, ValueError, OverflowError, AttributeError)


class DbcError(ConfigError):
    """The DBC file is missing, unreadable, or breaks the ehs-rt contract."""


@dataclass(frozen=True)
class SignalSpec:
    """One signal as the fast codec sees it (little-endian scaled integer)."""

    name: str
    start: int  #: bit position of the LSB (DBC little-endian numbering)
    length: int  #: bits
    signed: bool
    scale: float | int
    offset: float | int
    minimum: float | int | None
    maximum: float | int | None
    unit: str
    choices: dict[int, str]
    raw_min: int  #: smallest raw value the field holds
    raw_max: int
    range_lo: int  #: smallest raw value whose physical value is >= minimum
    range_hi: int  #: largest raw value whose physical value is <= maximum

    @property
    def integer(self) -> bool:
        """True when physical == raw (scale 1, offset 0, both ints)."""
        return (type(self.scale) is int and type(self.offset) is int
                and self.scale == 1 and self.offset == 0)

    def to_raw(self, value: Any) -> tuple[int, bool]:
        """Physical value (number, choice name or bool) -> (raw, saturated). Slow path."""
        if isinstance(value, str):
            inverse = {v: k for k, v in self.choices.items()}
            if value not in inverse:
                raise ValueError(f"{self.name} = {value!r}: not one of {sorted(inverse)}")
            return inverse[value], False
        if hasattr(value, "value") and not isinstance(value, (int, float)):
            value = value.value  # cantools NamedSignalValue
        x = float(value)
        if math.isnan(x):
            raise ValueError(f"{self.name} = nan is not a number; valid: "
                             f"{self.minimum}..{self.maximum} {self.unit}".rstrip())
        if math.isinf(x):
            raw = self.raw_max if (x > 0) == (self.scale > 0) else self.raw_min
            return raw, True
        if self.integer and isinstance(value, int):
            raw = value
        else:
            raw = round((x - self.offset) / self.scale)
        if raw < self.raw_min:
            return self.raw_min, True
        if raw > self.raw_max:
            return self.raw_max, True
        return raw, False


@dataclass
class _Slot:
    """A struct field: ``width`` bytes at byte ``offset`` holding one or more signals."""

    offset: int
    width: int
    signed: bool = False
    members: list[int] = field(default_factory=list)  # indices into the signal list
    aligned: bool = True  # one signal filling the whole field
    pad: bool = False

    @property
    def code(self) -> str:
        return _INT_CODES[(self.width, self.signed)]


def _raw_bounds(length: int, signed: bool) -> tuple[int, int]:
    return (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)


def _physical_range(raw_min: int, raw_max: int, scale: float, offset: float,
                    minimum: float | None, maximum: float | None) -> tuple[int, int]:
    """Raw interval whose physical values ``raw * scale + offset`` lie in [minimum, maximum],
    with cantools' tolerance of a millionth of a count (so that a raw limit whose product
    rounds just past a decimal DBC limit, such as 32767 * 0.1 > 3276.7, counts as inside)."""
    def phys(r: int) -> float:
        return r * scale + offset

    tol = abs(scale) * 1e-6
    minimum = None if minimum is None else minimum - tol
    maximum = None if maximum is None else maximum + tol

    lo, hi = raw_min, raw_max
    if minimum is not None:
        c = max(raw_min, min(raw_max, math.ceil((minimum - offset) / scale)))
        while c > raw_min and phys(c - 1) >= minimum:
            c -= 1
        while c <= raw_max and phys(c) < minimum:
            c += 1
        lo = c
    if maximum is not None:
        c = max(raw_min, min(raw_max, math.floor((maximum - offset) / scale)))
        while c < raw_max and phys(c + 1) <= maximum:
            c += 1
        while c >= raw_min and phys(c) > maximum:
            c -= 1
        hi = c
    return lo, hi


def _signal_spec(msg: Any, sig: Any) -> SignalSpec:
    where = f"{msg.name}.{sig.name}"
    if sig.byte_order != "little_endian":
        raise DbcError(f"{where}: big-endian signals are not part of the contract (use @1)")
    if sig.is_float:
        raise DbcError(f"{where}: IEEE float signals are not part of the contract; "
                       "use a scaled integer")
    if not sig.scale > 0:
        raise DbcError(f"{where}: scale {sig.scale} must be > 0")
    raw_min, raw_max = _raw_bounds(sig.length, sig.is_signed)
    lo, hi = _physical_range(raw_min, raw_max, sig.scale, sig.offset, sig.minimum, sig.maximum)
    if lo > hi:
        raise DbcError(f"{where}: no raw value lies in [{sig.minimum}|{sig.maximum}]")
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    return SignalSpec(sig.name, sig.start, sig.length, bool(sig.is_signed), sig.scale,
                      sig.offset, sig.minimum, sig.maximum, sig.unit or "", choices,
                      raw_min, raw_max, lo, hi)


def _layout(name: str, length: int, specs: Sequence[SignalSpec]) -> list[_Slot]:
    """Byte-aligned struct fields covering the whole frame (unused bytes become pads)."""
    owner: list[_Slot | None] = [None] * length
    slots: list[_Slot] = []
    for i in sorted(range(len(specs)), key=lambda j: specs[j].start):
        s = specs[i]
        first, last = s.start // 8, (s.start + s.length - 1) // 8
        if last >= length:
            raise DbcError(f"{name}.{s.name}: bits {s.start}..{s.start + s.length - 1} "
                           f"exceed the {length}-byte frame")
        if s.start % 8 == 0 and s.length in (8, 16, 32, 64):
            if any(owner[b] is not None for b in range(first, last + 1)):
                raise DbcError(f"{name}.{s.name} overlaps another signal's bytes")
            slot = _Slot(first, s.length // 8, s.signed, [i])
            slots.append(slot)
            for b in range(first, last + 1):
                owner[b] = slot
            continue
        # a bit field: share a field with the bit fields in the same bytes
        shared = {id(o): o for o in (owner[b] for b in range(first, last + 1)) if o is not None}
        if any(sl.aligned for sl in shared.values()):
            raise DbcError(f"{name}.{s.name} overlaps a byte-aligned signal")
        if len(shared) > 1:
            raise DbcError(f"{name}.{s.name}: bit fields spanning several groups are not "
                           "supported by the fast codec")
        if shared:
            slot = next(iter(shared.values()))
            first, last = min(first, slot.offset), max(last, slot.offset + slot.width - 1)
        else:
            slot = _Slot(first, 1, False, [], aligned=False)
            slots.append(slot)
        width = last - first + 1
        while width not in (1, 2, 4, 8):
            width += 1
        if first + width > length or any(
                owner[b] is not None and owner[b] is not slot for b in range(first, first + width)):
            raise DbcError(f"{name}.{s.name}: its bit-field group cannot be widened to a "
                           "1, 2, 4 or 8 byte field")
        slot.offset, slot.width = first, width
        slot.members.append(i)
        for b in range(first, first + width):
            owner[b] = slot
    b = 0
    while b < length:
        if owner[b] is None:
            w = 2 if b + 1 < length and owner[b + 1] is None and b + 1 != PROTECTED_BYTES else 1
            pad = _Slot(b, w, False, [], aligned=False, pad=True)
            slots.append(pad)
            owner[b] = pad
            if w == 2:
                owner[b + 1] = pad
            b += w
        else:
            b += 1
    slots.sort(key=lambda sl: sl.offset)
    # a one-byte bit-field group next to a one-byte pad reads both as one 16-bit field:
    # one struct field and one CRC lookup fewer per frame
    merged: list[_Slot] = []
    for sl in slots:
        prev = merged[-1] if merged else None
        if (prev is not None and sl.width == 1 and prev.width == 1
                and {prev.pad, sl.pad} == {True, False}
                and not (prev if sl.pad else sl).aligned):
            bits = sl if prev.pad else prev
            bits.offset, bits.width = prev.offset, 2
            merged[-1] = bits
        else:
            merged.append(sl)
    return merged


def _crc_terms(slot: _Slot, var: str) -> list[str]:
    """Source terms XORed into the CRC for a field value held in ``var``. The Counter
    byte's table ``_TK`` has the data-id constant ``K_id`` folded in."""
    if slot.offset == PROTECTED_BYTES - 1 and slot.width == 1:
        return [f"_TK[{var}]"]
    if slot.offset + slot.width > PROTECTED_BYTES:
        raise DbcError("a field other than Counter/CRC reaches into bytes 6..7")
    if slot.width == 1:
        return [f"_T{slot.offset}_1[{var}]"]
    if slot.width == 2:
        return [f"_T{slot.offset}_2[{var}]"]
    if slot.width == 4:
        return [f"_T{slot.offset}_2[{var} & 65535]", f"_T{slot.offset + 2}_2[{var} >> 16]"]
    raise DbcError("an 8-byte field cannot be CRC protected")


class Codec:
    """Fast codec of one DBC message; buffers are preallocated and reused for every frame.

    Attributes: ``frame_id``, ``name``, ``length`` (bytes), ``signal_names`` (DBC order,
    including Counter and CRC), ``signals`` (:class:`SignalSpec`), ``values`` (physical
    values in DBC order: int for unscaled integer signals, float otherwise), ``data``
    (the frame bytes), ``msg`` (a ``can.Message`` around ``data``), ``counter`` (Counter of
    the last frame unpacked; -1 before that and for messages without one), ``e2e`` (frame carries
    Counter and CRC), ``cycle_time_ms`` and ``send_type`` (``Cyclic``, ``OnSync``,
    ``Event``), ``saturated`` (frames packed with a value saturated to its raw field).
    """

    pack: Callable[[int], bytearray]
    unpack: Callable[..., int]

    def __init__(self, message: Any) -> None:
        m = message
        if m.is_extended_frame:
            raise DbcError(f"{m.name}: extended (29-bit) ids are not part of the contract")
        if m.is_fd or m.length > 8:
            raise DbcError(f"{m.name}: CAN FD / length {m.length} > 8 is not part of the contract")
        if m.is_multiplexed() or getattr(m, "is_container", False):
            raise DbcError(f"{m.name}: multiplexed messages are not used in the control path")
        self.frame_id: int = m.frame_id
        self.name: str = m.name
        self.length: int = m.length
        self.signals: tuple[SignalSpec, ...] = tuple(_signal_spec(m, s) for s in m.signals)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in self.signals)
        self._index = {n: i for i, n in enumerate(self.signal_names)}
        self.cycle_time_ms: int | None = m.cycle_time
        self.send_type: str = str(m.send_type or "Cyclic")
        self.senders: tuple[str, ...] = tuple(m.senders or ())
        self.comment: str = m.comment or ""
        self.e2e: bool = self._check_e2e()
        self.values: list[float | int] = [0 for _ in self.signals]
        for i, s in enumerate(self.signals):
            if not s.integer:
                self.values[i] = 0.0
        self.data = bytearray(self.length)
        self.msg = can.Message(arbitration_id=self.frame_id, is_extended_id=False,
                               data=self.data)
        self.counter: int = -1
        #: Counter of the last frame rejected for its counter (for resynchronisation)
        self.seen_counter: int = -1
        self.saturated: int = 0
        self._slots = _layout(self.name, self.length, self.signals)
        self._pack_struct = struct.Struct(
            "<" + "".join("x" * sl.width if sl.pad else sl.code for sl in self._slots))
        self._unpack_struct = struct.Struct("<" + "".join(sl.code for sl in self._slots))
        self._compile()

    # -- contract -------------------------------------------------------------------------
    def _check_e2e(self) -> bool:
        has_counter = COUNTER in self._index
        has_crc = CRC in self._index
        if self.length == 8:
            c = self.signals[self._index[COUNTER]] if has_counter else None
            r = self.signals[self._index[CRC]] if has_crc else None
            if not (c and r and (c.start, c.length, c.signed) == (48, 8, False)
                    and (r.start, r.length, r.signed) == (56, 8, False)):
                raise DbcError(f"{self.name}: every 8-byte frame ends with unsigned 8-bit "
                               "Counter (bit 48) and CRC (bit 56)")
            for s in (c, r):
                if not s.integer:
                    raise DbcError(f"{self.name}.{s.name} must have scale 1 and offset 0")
            return True
        if has_crc:
            raise DbcError(f"{self.name}: a CRC signal needs an 8-byte frame (Counter byte 6, "
                           "CRC byte 7)")
        return False

    # -- code generation ------------------------------------------------------------------
    def _raw_expr(self, i: int) -> str:
        s = self.signals[i]
        if s.name == COUNTER:
            return "_c" if s.length == 8 else f"(_c & {(1 << s.length) - 1})"
        if s.integer:
            return f"_v[{i}]"
        # float(): arithmetic on a numpy scalar goes through numpy's dispatch, many times
        # slower than on a Python float
        num = f"_f(_v[{i}])" if s.offset == 0 else f"(_f(_v[{i}]) - {s.offset!r})"
        return f"({num} / {s.scale!r}).__round__()"

    def _phys_expr(self, i: int, raw: str) -> str:
        s = self.signals[i]
        if s.integer:
            return raw
        return f"{raw} * {s.scale!r}" + ("" if s.offset == 0 else f" + {s.offset!r}")

    def _compile(self) -> None:
        ns: dict[str, Any] = {
            "_v": self.values, "_d": self.data, "_self": self,
            "_pi": self._pack_struct.pack_into, "_uf": self._unpack_struct.unpack_from,
            "_E": _PACK_ERRORS, "_slow": self._pack_slow, "_f": float,
        }
        if self.e2e:
            k_id = id_constant(self.frame_id)
            ns["_TK"] = bytes(k_id ^ b for b in field_table(PROTECTED_BYTES - 1, 1))
        crc_slot = next((sl for sl in self._slots
                         if sl.members and self.signal_names[sl.members[0]] == CRC), None)
        # ---- pack
        body = ["def pack(counter):", "    try:"]
        if COUNTER in self._index:
            body.append("        _c = counter & 255")
        args, crc_terms = [], []
        for n, sl in enumerate(self._slots):
            if sl.pad or sl is crc_slot:
                continue
            var = f"f{n}"
            if sl.aligned and self._raw_expr(sl.members[0]) == "_c":
                var = "_c"  # the Counter field: no copy
            elif sl.aligned:
                expr = self._raw_expr(sl.members[0])
            else:
                parts = []
                for i in sl.members:
                    s = self.signals[i]
                    shift = s.start - 8 * sl.offset
                    mask = (1 << s.length) - 1
                    term = f"({self._raw_expr(i)} & {mask})"
                    parts.append(term if shift == 0 else f"({term} << {shift})")
                expr = " | ".join(parts)
            if var != "_c":
                body.append(f"        {var} = {expr}")
            args.append(var)
            if self.e2e and sl.offset < PROTECTED_BYTES:
                crc_terms += _crc_terms(sl, var)
        if crc_slot is not None:
            args.append(" ^ ".join(crc_terms))
        body.append(f"        _pi(_d, 0, {', '.join(args)})" if args else "        pass")
        body += ["    except _E:", "        return _slow(counter)", "    return _d"]
        # ---- unpack
        ub = ["def unpack(data, base=0, span=255):",
              f"    if len(data) != {self.length}:", "        return 1"]
        fvars = [f"f{n}" for n in range(len(self._slots))]
        if fvars:
            ub.append(f"    {', '.join(fvars)}{',' if len(fvars) == 1 else ''} = _uf(data)")
        if self.e2e:
            terms = []
            for n, sl in enumerate(self._slots):
                if sl is not crc_slot and sl.offset < PROTECTED_BYTES:
                    terms += _crc_terms(sl, f"f{n}")
            assert crc_slot is not None  # e2e: the DBC has a CRC signal
            ub += [f"    if {' ^ '.join(terms)} != f{self._slots.index(crc_slot)}:",
                   "        return 2"]
        raws: dict[int, str] = {}
        for n, sl in enumerate(self._slots):
            for i in sl.members:
                s = self.signals[i]
                if sl.aligned:
                    raws[i] = f"f{n}"
                    continue
                shift = s.start - 8 * sl.offset
                mask = (1 << s.length) - 1
                x = f"f{n}" if shift == 0 else f"(f{n} >> {shift})"
                ub.append(f"    r{i} = {x} & {mask}")
                if s.signed:
                    half = 1 << (s.length - 1)
                    ub.append(f"    r{i} = (r{i} ^ {half}) - {half}")
                raws[i] = f"r{i}"
        if COUNTER in self._index:
            ci = self._index[COUNTER]
            ub += [f"    if ({raws[ci]} - base) & 255 > span:",
                   f"        _self.seen_counter = {raws[ci]}", "        return 3"]
        checks = []
        for i, s in enumerate(self.signals):
            if s.name in (COUNTER, CRC):
                continue
            if s.range_lo > s.raw_min and s.range_hi < s.raw_max:
                checks.append(f"{s.range_lo} <= {raws[i]} <= {s.range_hi}")
            elif s.range_lo > s.raw_min:
                checks.append(f"{raws[i]} >= {s.range_lo}")
            elif s.range_hi < s.raw_max:
                checks.append(f"{raws[i]} <= {s.range_hi}")
        if checks:
            ub += [f"    if not ({' and '.join(checks)}):", "        return 4"]
        for i in range(len(self.signals)):
            ub.append(f"    _v[{i}] = {self._phys_expr(i, raws[i])}")
        if COUNTER in self._index:
            ub.append(f"    _self.counter = {raws[self._index[COUNTER]]}")
        ub.append("    return 0")
        tables = {}
        for sl in self._slots:
            if self.e2e and sl.offset < PROTECTED_BYTES:
                if sl.width == 4:
                    tables[f"_T{sl.offset}_2"] = field_table(sl.offset, 2)
                    tables[f"_T{sl.offset + 2}_2"] = field_table(sl.offset + 2, 2)
                else:
                    tables[f"_T{sl.offset}_{sl.width}"] = field_table(sl.offset, sl.width)
        ns.update(tables)
        self.source = "\n".join(body) + "\n\n" + "\n".join(ub) + "\n"
        exec(compile(self.source, f"<codec {self.name}>", "exec"), ns)  # noqa: S102
        self.pack = ns["pack"]
        self.unpack = ns["unpack"]

    # -- slow, general paths (not in the loop) --------------------------------------------
    def _pack_slow(self, counter: int) -> bytearray:
        """Pack with saturation: values outside a field's raw range saturate to it (and
        ``saturated`` counts the frame); choice names and bools are accepted.

        :raises ValueError: for NaN or an unknown choice name, naming the signal.
        """
        raws = []
        clipped = False
        for i, s in enumerate(self.signals):
            if s.name == COUNTER:
                raws.append(int(counter) & ((1 << s.length) - 1))
            elif s.name == CRC and self.e2e:
                raws.append(0)
            else:
                try:
                    raw, sat = s.to_raw(self.values[i])
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{self.name}.{exc}" if str(exc).startswith(s.name)
                                     else f"{self.name}.{s.name} = {self.values[i]!r}: {exc}"
                                     ) from None
                raws.append(raw)
                clipped |= sat
        fields = []
        for sl in self._slots:
            if sl.pad:
                continue
            if sl.aligned:
                fields.append(raws[sl.members[0]])
            else:
                v = 0
                for i in sl.members:
                    s = self.signals[i]
                    v |= (raws[i] & ((1 << s.length) - 1)) << (s.start - 8 * sl.offset)
                fields.append(v)
        self._pack_struct.pack_into(self.data, 0, *fields)
        if self.e2e:
            self.data[7] = e2e_crc(self.frame_id, self.data)
        if clipped:
            self.saturated += 1
        return self.data

    # -- conveniences (tools and tests; not for the loop) ----------------------------------
    def index(self, name: str) -> int:
        """Position of signal ``name`` in :attr:`values`.

        :raises KeyError: naming the message and its signals.
        """
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"{self.name} has no signal {name!r}; signals: "
                           + ", ".join(self.signal_names)) from None

    def set(self, **values: Any) -> Codec:
        """Set physical values by signal name (a choice name is translated); returns self."""
        for name, value in values.items():
            i = self.index(name)
            if isinstance(value, str):
                value, _ = self.signals[i].to_raw(value)
                value = self.signals[i].scale * value + self.signals[i].offset
            self.values[i] = value
        return self

    def as_dict(self) -> dict[str, float | int]:
        """The current values by signal name."""
        return dict(zip(self.signal_names, self.values))

    def choice(self, name: str) -> str | None:
        """Name of the current value of signal ``name`` in its VAL_ table (None if none)."""
        i = self.index(name)
        v = self.values[i]
        s = self.signals[i]
        raw = round((v - s.offset) / s.scale)
        return s.choices.get(raw)

    def __repr__(self) -> str:
        return f"<Codec {self.name} 0x{self.frame_id:03X} [{self.length}] e2e={self.e2e}>"


class Codecs(Mapping[str, Codec]):
    """All codecs of one DBC: ``codecs[name]``, ``codecs.by_id[frame_id]``, ``codecs.db``
    (the cantools database, for tools and tests), ``codecs.path``."""

    def __init__(self, db: Any, path: Path) -> None:
        self.db = db
        self.path = path
        self._by_name: dict[str, Codec] = {}
        self.by_id: dict[int, Codec] = {}
        for m in db.messages:
            c = Codec(m)
            other = self.by_id.get(c.frame_id)
            if other is not None:  # cantools keeps both and warns; a receiver cannot tell
                raise DbcError(f"DBC file {str(path)!r}: messages {other.name} and {c.name} "
                               f"share the id 0x{c.frame_id:03X}; every id carries one message")
            if c.name in self._by_name:
                raise DbcError(f"DBC file {str(path)!r}: two messages are named {c.name}")
            self._by_name[c.name] = c
            self.by_id[c.frame_id] = c

    def __getitem__(self, name: str) -> Codec:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.path.name}; messages: "
                           + ", ".join(self._by_name)) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._by_name)

    def __len__(self) -> int:
        return len(self._by_name)

    def require(self, needs: Mapping[str, Sequence[str]], who: str) -> None:
        """Check that every message of ``needs`` is here with every signal listed for it.

        :param needs: message name -> the signals the program reads or writes.
        :param who: the program, for the message (e.g. ``"the controller"``).
        :raises DbcError: naming the first missing message or signal and what the DBC has.
        """
        where = f"DBC file {str(self.path)!r}"
        for name, signals in needs.items():
            codec = self._by_name.get(name)
            if codec is None:
                raise DbcError(f"{where} has no message {name}, which {who} needs; it has: "
                               + ", ".join(self._by_name))
            missing = [s for s in signals if s not in codec.signal_names]
            if missing:
                raise DbcError(f"{where}: {name} has no signal {missing[0]}, which {who} "
                               f"needs; it has: {', '.join(codec.signal_names)}")

    def ids(self, names: Sequence[str]) -> list[int]:
        """Frame ids of the named messages (e.g. for kernel receive filters)."""
        return [self[n].frame_id for n in names]


def load_dbc(path: str | Path | None = None) -> Any:
    """The cantools database of ``path`` (default :data:`DEFAULT_DBC`), loaded strictly.

    :raises DbcError: if the file is missing or not a valid DBC.
    """
    p = Path(path) if path is not None else DEFAULT_DBC
    if not p.is_file():
        raise DbcError(f"DBC file {str(p)!r} not found" if not p.exists()
                       else f"DBC path {str(p)!r} is not a file")
    quiet = logging.getLogger("cantools")  # its warnings (e.g. two messages on one id)
    level = quiet.level                    # become our one-line errors in Codecs
    quiet.setLevel(logging.ERROR)
    try:
        return cantools.database.load_file(str(p), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises a variety of parse errors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbcError(f"DBC file {str(p)!r} is invalid: {first}") from None
    finally:
        quiet.setLevel(level)


def load_codecs(path: str | Path | None = None,
                needs: Mapping[str, Sequence[str]] | None = None, who: str = "this program"
                ) -> Codecs:
    """Build a fresh set of fast codecs (own buffers) from the DBC at ``path``.

    Each call returns new codecs, so two nodes in one process never share buffers.

    :param needs: message name -> signals the caller uses (:meth:`Codecs.require`).
    :raises DbcError: missing or invalid file, two messages on one id, a message that
        breaks the contract, or a message or signal of ``needs`` that is missing.
    """
    p = Path(path) if path is not None else DEFAULT_DBC
    codecs = Codecs(load_dbc(p), p)
    if needs:
        codecs.require(needs, who)
    return codecs
