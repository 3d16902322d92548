"""The loop's SYNC producer (CiA 301): SYNC(k mod 256), stamped with its send instant."""

from __future__ import annotations

from typing import Callable

from ehs_rt.can.codec import Codecs
from ehs_rt.runtime.bus_port import BusPort

__all__ = ["SYNC_NEEDS", "SyncProducer"]

SYNC_NEEDS = {"SYNC": ("Counter",)}


class SyncProducer:
    """Sends SYNC(k); remembers how late after its deadline it went out."""

    def __init__(self, codecs: Codecs, port: BusPort, now: Callable[[], int]) -> None:
        self.sync = codecs["SYNC"]
        self.port = port
        self.now = now
        self.late_ns = 0               #: SYNC(k) handed to the bus at t_k + this

    def send(self, k: int, deadline_ns: int) -> int:
        """Send SYNC(k); returns its send instant [ns], the sensors' sample instant."""
        self.sync.pack(k & 0xFF)
        t_sample = self.now()
        self.late_ns = t_sample - deadline_ns
        # stamped with it (a bus ignores a sent frame's timestamp): an in-process node
        # samples at this very instant (SynchronousEmulatorBus), not at a second clock
        # read a few us later that would be sample-time jitter no rig has
        self.sync.msg.timestamp = t_sample * 1e-9
        self.port.send(self.sync.msg)
        return t_sample

    def warm_up(self) -> None:
        self.sync.pack(0)
