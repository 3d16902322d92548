"""Receive filters for a bus object that only monitors (the CANopen monitor's EMCYs and
heartbeats): the kernel's ``CAN_RAW_FILTER`` on socketcan, and on python-can's ``virtual``
interface a receive queue that drops other ids as they are put, so the reader's thread
is not woken by every frame of the 1 kHz cycle (what the kernel filter does on socketcan).
"""

from __future__ import annotations

import queue
from collections.abc import Iterable
from typing import Any

import can

_WAKE = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"")


class _IdQueue(queue.Queue[Any]):
    """A virtual bus's receive queue that keeps only frames of the given ids."""

    def __init__(self, ids: Iterable[int]) -> None:
        super().__init__()
        self.ids = frozenset(ids)

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        if item.arbitration_id in self.ids:
            super().put(item, block, timeout)


def receive_only(bus: Any, ids: Iterable[int]) -> None:
    """Let ``bus`` receive the 11-bit ``ids`` only (from now on)."""
    ids = sorted(set(ids))
    bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
    old = getattr(bus, "queue", None)
    channel = getattr(bus, "channel", None)
    if isinstance(old, queue.Queue) and isinstance(channel, list) and old in channel:
        new = _IdQueue(ids)
        while True:  # what is queued already and passes
            try:
                new.put(old.get_nowait())
            except queue.Empty:
                break
        channel[channel.index(old)] = new
        bus.queue = new
        # a reader blocked in the old queue's get() returns with this frame (which the
        # filters drop) and reads the new queue from then on
        old.put(_WAKE)
