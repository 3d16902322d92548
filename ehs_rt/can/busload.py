"""Bus load of the DBC's schedule, with worst-case bit stuffing.

A classic CAN data frame with an 11-bit id and ``n`` data bytes has ``47 + 8n`` bits
including the 3-bit interframe space; ``34 + 8n`` of them (SOF to CRC) are subject to bit
stuffing, which at worst inserts one bit after every four:
``bits(n) = 47 + 8n + floor((34 + 8n - 1) / 4)`` (Davis, Burns, Bril, Lukkien 2007), i.e.
135 bits for 8 bytes and 65 bits for 1 byte (29-bit ids: 67 + 8n + floor((54 + 8n - 1)/4)).

Schedule from the DBC: ``GenMsgSendType`` ``OnSync`` messages are sent once per control
cycle (their count per second is the control rate); ``Cyclic`` ones every
``GenMsgCycleTime`` ms; ``Event`` ones (no cycle time) are not periodic load.

Example::

    report = compute_bus_load(load_codecs(), rate_hz=1000, bitrate=1_000_000)
    print(report)                  # the table
    report.fraction                # 0.5266
    check_bus_load(codecs, 1000, 500_000)   # raises BusLoadError with the arithmetic
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from ehs_rt.can.codec import Codec
from ehs_rt.config import ConfigError

#: default refusal limit: a schedule above this fraction of the bit rate is refused
DEFAULT_LIMIT = 0.70


class BusLoadError(ConfigError):
    """The schedule does not fit the bus; the message shows the arithmetic."""


def frame_bits(data_bytes: int, extended: bool = False) -> int:
    """Worst-case length of one classic CAN data frame in bits (stuffing and IFS included)."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"data length {data_bytes} is out of range; valid: 0..8 bytes")
    g = 54 if extended else 34
    return g + 13 + 8 * data_bytes + (g + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class MessageLoad:
    """Load of one message of the schedule."""

    name: str
    frame_id: int
    length: int  #: data bytes
    send_type: str  #: OnSync, Cyclic or Event
    bits: int  #: worst-case bits per frame
    frames_per_s: float

    @property
    def bits_per_s(self) -> float:
        return self.bits * self.frames_per_s


@dataclass(frozen=True)
class BusLoadReport:
    """Bus load of a schedule at a control rate and bit rate."""

    rate_hz: float
    bitrate: int
    per_message: tuple[MessageLoad, ...]

    @property
    def bits_per_s(self) -> float:
        return sum(m.bits_per_s for m in self.per_message)

    @property
    def bits_per_cycle(self) -> float:
        """Average bits per control cycle (all messages)."""
        return self.bits_per_s / self.rate_hz

    @property
    def sync_bits_per_cycle(self) -> int:
        """Bits every cycle carries (the OnSync messages)."""
        return sum(m.bits for m in self.per_message if m.send_type == "OnSync")

    @property
    def cyclic_bits_per_s(self) -> float:
        """Bits per second of the messages with their own cycle time."""
        return sum(m.bits_per_s for m in self.per_message if m.send_type != "OnSync")

    @property
    def fraction(self) -> float:
        """Worst-case bus load as a fraction of the bit rate."""
        return self.bits_per_s / self.bitrate

    def max_rate_hz(self, limit: float = DEFAULT_LIMIT) -> float:
        """Highest control rate whose load stays within ``limit`` at this bit rate."""
        if self.sync_bits_per_cycle == 0:
            return float("inf")
        return max(0.0, (limit * self.bitrate - self.cyclic_bits_per_s)
                   / self.sync_bits_per_cycle)

    def arithmetic(self) -> str:
        """The sum spelled out: per-cycle frames x rate + cyclic frames = load."""
        sync = [m for m in self.per_message if m.send_type == "OnSync"]
        terms = " + ".join(f"{m.name} {m.bits}" for m in sync)
        return (f"({terms}) = {self.sync_bits_per_cycle} bit/cycle x {self.rate_hz:g} Hz "
                f"= {self.sync_bits_per_cycle * self.rate_hz:.0f} bit/s, + "
                f"{self.cyclic_bits_per_s:.0f} bit/s cyclic = {self.bits_per_s:.0f} bit/s; "
                f"/ {self.bitrate} bit/s = {100 * self.fraction:.1f} %")

    def __str__(self) -> str:
        head = (f"{'message':<22} {'id':>5} {'DLC':>3} {'send':<7} {'bits':>4} "
                f"{'frames/s':>9} {'bit/cycle':>9} {'bit/s':>9} {'load':>7}")
        lines = [f"bus load at {self.rate_hz:g} Hz control rate, {self.bitrate} bit/s, "
                 "worst-case bit stuffing", head, "-" * len(head)]
        for m in self.per_message:
            lines.append(
                f"{m.name:<22} 0x{m.frame_id:03X} {m.length:>3} {m.send_type:<7} {m.bits:>4} "
                f"{m.frames_per_s:>9.1f} {m.bits_per_s / self.rate_hz:>9.1f} "
                f"{m.bits_per_s:>9.0f} {100 * m.bits_per_s / self.bitrate:>6.2f}%")
        lines.append("-" * len(head))
        lines.append(f"{'total':<22} {'':>5} {'':>3} {'':<7} {'':>4} "
                     f"{sum(m.frames_per_s for m in self.per_message):>9.1f} "
                     f"{self.bits_per_cycle:>9.1f} {self.bits_per_s:>9.0f} "
                     f"{100 * self.fraction:>6.2f}%")
        return "\n".join(lines)


def compute_bus_load(codecs: Mapping[str, Codec], rate_hz: float = 1000.0,
                     bitrate: int = 1_000_000) -> BusLoadReport:
    """Worst-case load of the DBC schedule at control rate ``rate_hz`` and ``bitrate``.

    :raises ConfigError: for a non-positive rate or bit rate.
    """
    if not rate_hz > 0:
        raise ConfigError(f"rate = {rate_hz!r} Hz is out of range; valid: > 0 Hz")
    if not (isinstance(bitrate, int) and bitrate > 0):
        raise ConfigError(f"bitrate = {bitrate!r} is out of range; valid: an integer > 0 bit/s")
    rows = []
    for c in codecs.values():
        if c.send_type == "OnSync":
            fps = float(rate_hz)
        elif c.cycle_time_ms:
            fps = 1000.0 / c.cycle_time_ms
        else:
            fps = 0.0
        rows.append(MessageLoad(c.name, c.frame_id, c.length, c.send_type,
                                frame_bits(c.length), fps))
    return BusLoadReport(float(rate_hz), bitrate, tuple(rows))


def check_bus_load(codecs: Mapping[str, Codec], rate_hz: float, bitrate: int,
                   limit: float = DEFAULT_LIMIT) -> BusLoadReport:
    """:func:`compute_bus_load`, refusing a schedule above ``limit`` (fraction of the bit
    rate). Nodes call this at start-up.

    :raises BusLoadError: with the arithmetic and the highest rate that would fit.
    """
    if not 0 < limit <= 1:
        raise ConfigError(f"limit = {limit!r} is out of range; valid: > 0 and <= 1")
    report = compute_bus_load(codecs, rate_hz, bitrate)
    if report.fraction > limit:
        raise BusLoadError(
            f"bus load {100 * report.fraction:.1f} % exceeds the {100 * limit:g} % limit: "
            f"{report.arithmetic()}; at {bitrate} bit/s the rate must be <= "
            f"{report.max_rate_hz(limit):.0f} Hz, or raise the bit rate")
    return report
