"""Off the loop, after the CANopen start-up: the devices' EMCYs (the ``canopen``
library's consumer, in the network's thread) and the heartbeat-timeout check the library
lacks; the loop reads the result after each cycle (its ``on_cycle`` hook), as it reads a
reset request. docs/canopen.md, "Each cycle"."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Mapping

from ehs_rt.can.canopen import objects as co
from ehs_rt.runtime.supervisor import Fault

__all__ = ["CanopenMonitor", "Heartbeats", "ROLES", "node_name", "state_name"]

log = logging.getLogger("ehs_rt.canopen")

#: the devices of the axis
ROLES = ("valve", "lvdt", "pressure")
_NAMES = {"valve": "the valve", "lvdt": "the position transducer",
          "pressure": "the pressure node"}


def node_name(role: str, node_id: int) -> str:
    """A device as the log names it, e.g. "the valve (node 0x20)"."""
    return f"{_NAMES[role]} (node 0x{node_id:02X})"


class Heartbeats:
    """Boot-ups and NMT states by role, from the library's heartbeat callbacks."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.booted: set[str] = set()
        self.state: dict[str, int] = {}
        self.last: dict[str, float] = {}

    def callback(self, role: str) -> Callable[[int], None]:
        def on_heartbeat(state: int) -> None:
            with self.cond:
                if state == co.HB_BOOTUP:
                    self.booted.add(role)
                self.state[role] = state
                self.last[role] = time.monotonic()
                self.cond.notify_all()
        return on_heartbeat

    def wait(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self.cond:
            while not done():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
        return True


class CanopenMonitor:
    """Off the loop: EMCYs (the library's consumer) and the heartbeat-timeout check (the
    library has none: ``heartbeat_factor`` x the producer time, or a state other than
    OPERATIONAL). The loop calls :meth:`on_cycle` after each cycle (its ``on_cycle`` hook),
    which trips the supervisor: VALVE_FAULT for the valve, SENSOR_TIMEOUT for a sensor;
    the next cycle's command is the safe one. ``events`` names each (node, cause)."""

    def __init__(self, nodes: Mapping[str, Any], hb: Heartbeats, node_ids: Mapping[str, int],
                 limit_s: float) -> None:
        """:param nodes: the library's RemoteNode of each role; :param hb: their heartbeats
        as the start-up saw them; :param limit_s: the heartbeat timeout (0: none)."""
        self.hb = hb
        self._pending: list[tuple[str, str]] = []
        self._lock = threading.Lock()
        self.events: list[tuple[str, str]] = []
        self._limit = limit_s
        self._next_check = 0.0
        self._lost: set[str] = set()
        self._names = {r: node_name(r, node_ids[r]) for r in ROLES}
        for role, node in nodes.items():
            node.emcy.add_callback(self._on_emcy(role))

    def name(self, role: str) -> str:
        """The node of ``role`` as the log names it (e.g. "the valve (node 0x20)")."""
        return self._names[role]

    def _on_emcy(self, role: str) -> Callable[[Any], None]:
        def cb(err: Any) -> None:
            if err.code & 0xFF00 == 0:
                return  # error reset
            self._raise(role, f"EMCY 0x{err.code:04X} ({co.emcy_meaning(err.code)}), error "
                              f"register 0x{err.register:02X}")
        return cb

    def _raise(self, role: str, cause: str) -> None:
        log.warning("%s: %s", self._names[role], cause)
        with self._lock:
            self._pending.append((role, cause))

    def check(self, now: float | None = None) -> None:
        """The heartbeat check (in the loop's thread, at most every 10 ms)."""
        if self._limit <= 0:
            return
        now = time.monotonic() if now is None else now
        if now < self._next_check:
            return
        self._next_check = now + 0.01
        hb = self.hb
        for role in ROLES:
            last = hb.last.get(role, -1e30)
            state = hb.state.get(role)
            if role in self._lost:
                if now - last <= self._limit and state == co.HB_OPERATIONAL:
                    self._lost.discard(role)
                continue
            if now - last > self._limit:
                self._lost.add(role)
                self._raise(role, f"no heartbeat for {now - last:.3f} s (limit {self._limit:g} s)")
            elif state != co.HB_OPERATIONAL:
                self._lost.add(role)
                self._raise(role, f"NMT state {state_name(state)}, not OPERATIONAL")

    def on_cycle(self, loop: Any) -> None:
        """Trip the supervisor for what came since the last cycle (the loop's thread)."""
        self.check()
        if not self._pending:
            return
        with self._lock:
            pending, self._pending = self._pending, []
        for role, cause in pending:
            self.events.append((role, cause))
            loop.sv.trip(Fault.VALVE_FAULT if role == "valve" else Fault.SENSOR_TIMEOUT, loop.k)

    def close(self) -> None:
        pass


def state_name(state: int | None) -> str:
    return {None: "no heartbeat", co.HB_BOOTUP: "boot-up", co.HB_STOPPED: "STOPPED",
            co.HB_OPERATIONAL: "OPERATIONAL", co.HB_PRE_OPERATIONAL: "PRE-OPERATIONAL"
            }.get(state, f"state {state}")
