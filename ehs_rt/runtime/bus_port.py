"""The loop's side of the bus: one port that sends and receives (bus errors counted, never
raised) and the id -> handler table every received frame goes through.

A *peer* (:mod:`ehs_rt.runtime.peers`) registers one handler per frame id it consumes;
the sampling strategy (:mod:`ehs_rt.runtime.sampling`) receives through :meth:`BusPort.recv`
and hands each frame to :meth:`FrameTable.dispatch`. Nothing here allocates per frame but
the python-can message the bus returns.
"""

from __future__ import annotations

from typing import Callable, Protocol

import can

from ehs_rt.can.codec import Codec
from ehs_rt.can.validator import FrameValidator

__all__ = ["BusPort", "FrameTable", "Handler", "NOTHING", "GOT_POSITION", "GOT_PRESSURE"]

#: what a handler returns: the frame was no sample of this cycle / LVDT(k) / Pressure(k)
NOTHING, GOT_POSITION, GOT_PRESSURE = 0, 1, 2


class Bus(Protocol):
    """What the loop needs of a python-can bus."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None: ...

    def recv(self, timeout: float | None = None) -> can.Message | None: ...


#: ``handler(msg, k, n, now_s, before_sync) -> NOTHING | GOT_POSITION | GOT_PRESSURE``: a
#: frame received in cycle ``k`` (supervisor time ``n``) at ``now_s`` [s]; ``before_sync``:
#: it was queued before SYNC(k) went out
Handler = Callable[[can.Message, int, int, float, bool], int]


class BusPort:
    """Send and receive on one bus; a bus error (ENOBUFS, interface down) is counted and
    never raised: the cycle goes on, the valve's watchdog and the sensor timeout take care
    of a dead bus."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.tx_errors = 0             #: sends the bus refused
        self.rx_errors = 0             #: receive errors

    def send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1

    def send_codec(self, codec: Codec, counter: int) -> int:
        """Pack ``codec`` with E2E ``counter`` and send it; returns the next counter."""
        codec.pack(counter)
        self.send(codec.msg)
        return (counter + 1) & 0xFF

    def recv(self, timeout: float) -> can.Message | None:
        """One frame within ``timeout`` [s]; a bus error reads as "nothing received"."""
        try:
            return self.bus.recv(timeout)
        except can.CanError:
            self.rx_errors += 1
            return None


class FrameTable:
    """Frame id -> the handler of the peer that consumes it. A frame no peer registered is
    fed to the validator (which counts it: an unexpected id or a reject).

    ``n`` is the supervisor's time of the running cycle (the loop sets it each cycle)."""

    def __init__(self, validator: FrameValidator) -> None:
        self.validator = validator
        self.handlers: dict[int, Handler] = {}
        self.n = 0

    def register(self, frame_id: int, handler: Handler) -> None:
        if frame_id in self.handlers:
            raise ValueError(f"frame id 0x{frame_id:03X} has a handler already")
        self.handlers[frame_id] = handler

    def dispatch(self, msg: can.Message, k: int, now_ns: int, before_sync: bool = False) -> int:
        """Hand one received frame to its peer; returns what it was (GOT_*)."""
        handler = self.handlers.get(msg.arbitration_id, self._other)
        return handler(msg, k, self.n, now_ns * 1e-9, before_sync)

    def _other(self, msg: can.Message, k: int, n: int, now_s: float, before_sync: bool) -> int:
        self.validator.feed(msg, now_s)
        return NOTHING
