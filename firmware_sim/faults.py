"""Fault injection: what can go wrong with a node, from the command line and from tests.

Syntax of one fault (``ehs-plant --fault SPEC``, :func:`parse_fault`)::

    NODE:KIND[=VALUE][@START[+DURATION]]

``NODE`` is ``lvdt``, ``pressure`` or ``valve`` (its Valve_Status frames and its spool).
``START`` and ``DURATION`` are simulated seconds since the first SYNC (suffixes ``s``,
``ms``, ``us`` allowed); without them the fault is active from the start, for ever.

==================  ====================================================================
KIND[=VALUE]        effect
==================  ====================================================================
drop=P              drop each data frame with probability P (0 < P <= 1)
burst=N             drop N consecutive data frames, from START on
delay=TIME          send each data frame TIME late (wall clock; e.g. ``delay=2ms``)
crc[=P]             corrupt the CRC byte (of each frame, or with probability P)
counter[=OFFSET]    put counter + OFFSET (default 1) in the Counter byte, CRC still valid
freeze              lvdt/pressure: keep sending the value sampled when the fault began
replay[=N]          lvdt/pressure: send the values sampled N SYNCs earlier (default 256: a
                    replay of the genuine frames, whose 8-bit counter has wrapped)
jump=VALUE          lvdt: add VALUE metres to the position (a step, e.g. ``jump=0.001``)
drift=RATE          lvdt: add RATE x (t - START) metres (a ramp, e.g. ``drift=0.01``: 1 mm
                    in 100 ms)
zero                lvdt/pressure: every value of the node reads 0 (a dead transducer
                    behind a live CAN bridge)
stop                the node transmits nothing (data frames and heartbeat)
sensorfault         lvdt: set the SensorFault bit
stuck[=PCT]         valve: the spool stays where it is (or at PCT %) whatever the setpoint
==================  ====================================================================

The value faults (freeze, replay, jump, drift, zero) change the sampled values before the
node packs its frame, so the frame has a fresh counter and a valid CRC: only the
controller's plausibility monitors (docs/safety.md) can tell.

Examples::

    lvdt:drop=0.1            10 % of LVDT_Position frames lost
    pressure:burst=20@3      20 Pressure frames in a row lost from t = 3 s
    lvdt:delay=600us         every LVDT frame 0.6 ms late (after the sample window)
    valve:crc@1+0.05         Valve_Status with a bad CRC for 50 ms from t = 1 s
    lvdt:counter=2           LVDT counter off by two (stale-sample detection)
    lvdt:freeze@2            position frozen from t = 2 s
    lvdt:replay@2+0.3        the positions of 256 SYNCs earlier for 0.3 s from t = 2 s
    lvdt:jump=0.001@2        1 mm added to the position from t = 2 s
    lvdt:drift=0.01@2+0.1    1 mm of drift over 100 ms from t = 2 s, then back
    pressure:zero@2          P_A, P_B, P_S all read 0 from t = 2 s
    lvdt:stop@1.5            LVDT node dead from t = 1.5 s
    valve:stuck=30@2         spool stuck at 30 % from t = 2 s
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ehs_rt.config import ConfigError

TARGETS = ("lvdt", "pressure", "valve")

#: kind -> (targets it applies to, needs a value, default value)
KINDS: dict[str, tuple[tuple[str, ...], bool, float]] = {
    "drop": (TARGETS, True, 0.0),
    "burst": (TARGETS, True, 0.0),
    "delay": (TARGETS, True, 0.0),
    "crc": (TARGETS, False, 1.0),
    "counter": (TARGETS, False, 1.0),
    "freeze": (("lvdt", "pressure"), False, 0.0),
    "stop": (TARGETS, False, 0.0),
    "sensorfault": (("lvdt",), False, 0.0),
    "stuck": (("valve",), False, math.nan),
    "replay": (("lvdt", "pressure"), False, 256.0),
    "jump": (("lvdt",), True, 0.0),
    "drift": (("lvdt",), True, 0.0),
    "zero": (("lvdt", "pressure"), False, 0.0),
}
#: the faults that change a sensor's values (:meth:`NodeFaults.values`)
VALUE_KINDS = ("freeze", "replay", "jump", "drift", "zero")
#: the longest replay (samples kept)
REPLAY_MAX = 4096

_SPEC = re.compile(
    r"^(?P<target>[a-z_]+):(?P<kind>[a-z_]+)(?:=(?P<value>[^@]+))?"
    r"(?:@(?P<start>[^+]+)(?:\+(?P<duration>.+))?)?$"
)
_TIME = re.compile(r"^([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us)?$")
_UNIT = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}
_SLACK = 1e-9  # s


class FaultSyntaxError(ConfigError):
    """A ``--fault`` specification that cannot be parsed (the message shows the syntax)."""


HELP_SYNTAX = "NODE:KIND[=VALUE][@START[+DURATION]], e.g. lvdt:drop=0.1 or valve:stuck@2"


@dataclass(frozen=True)
class Fault:
    """One injected fault on one node, active for ``start <= t < start + duration``."""

    target: str
    kind: str
    value: float = 0.0
    start: float = 0.0
    duration: float = math.inf
    spec: str = ""

    def active(self, t: float) -> bool:
        """Is the fault active at simulated time ``t`` [s]? (1 ns slack: lockstep time is a
        sum of periods, so SYNC k's t may sit an ulp below k T.)"""
        t = t + _SLACK
        return self.start <= t < self.start + self.duration


def _time(text: str, what: str, spec: str) -> float:
    m = _TIME.match(text.strip())
    if not m:
        raise FaultSyntaxError(
            f"fault {spec!r}: {what} {text!r} is not a time; use seconds or a number with "
            "s/ms/us, e.g. 2, 0.5s, 300ms")
    value = float(m.group(1)) * _UNIT[m.group(2)]
    if not math.isfinite(value):  # e.g. 1e400
        raise FaultSyntaxError(f"fault {spec!r}: {what} {text!r} is not a finite time")
    return value


def parse_fault(spec: str) -> Fault:
    """Parse ``NODE:KIND[=VALUE][@START[+DURATION]]`` (see the module docstring).

    :raises FaultSyntaxError: (a ConfigError) naming the bad part and what is valid.
    """
    text = spec.strip().lower()
    m = _SPEC.match(text)
    if not m:
        raise FaultSyntaxError(f"fault {spec!r} is not {HELP_SYNTAX}")
    target, kind, raw = m.group("target"), m.group("kind"), m.group("value")
    if target not in TARGETS:
        raise FaultSyntaxError(f"fault {spec!r}: unknown node {target!r}; valid: {', '.join(TARGETS)}")
    if kind not in KINDS:
        raise FaultSyntaxError(f"fault {spec!r}: unknown kind {kind!r}; valid: {', '.join(KINDS)}")
    targets, needs_value, default = KINDS[kind]
    if target not in targets:
        raise FaultSyntaxError(
            f"fault {spec!r}: {kind!r} does not apply to {target}; it applies to {', '.join(targets)}")
    if raw is None and needs_value:
        raise FaultSyntaxError(f"fault {spec!r}: {kind!r} needs a value ({kind}=...)")
    value = default
    if raw is not None:
        if kind == "delay":
            value = _time(raw, "delay", spec)
            if value <= 0:
                raise FaultSyntaxError(f"fault {spec!r}: delay must be > 0")
        else:
            try:
                value = float(raw)
            except ValueError:
                raise FaultSyntaxError(f"fault {spec!r}: value {raw!r} is not a number") from None
            if not math.isfinite(value):  # nan, inf, 1e400: no kind takes them
                raise FaultSyntaxError(f"fault {spec!r}: value {raw!r} is not a finite number")
            if kind in ("drop", "crc") and not 0.0 < value <= 1.0:
                raise FaultSyntaxError(f"fault {spec!r}: probability {raw} must be in (0, 1]")
            if kind == "burst" and (value < 1 or value != int(value)):
                raise FaultSyntaxError(f"fault {spec!r}: burst {raw} must be a whole number of frames >= 1")
            if kind == "counter" and (value != int(value) or not 1 <= value <= 255):
                raise FaultSyntaxError(f"fault {spec!r}: counter offset {raw} must be 1..255")
            if kind == "stuck" and not -100.0 <= value <= 100.0:
                raise FaultSyntaxError(f"fault {spec!r}: stuck position {raw} must be -100..100 %")
            if kind == "replay" and (value != int(value) or not 1 <= value <= REPLAY_MAX):
                raise FaultSyntaxError(
                    f"fault {spec!r}: replay {raw} must be a whole number of SYNCs 1..{REPLAY_MAX}")
            if kind in ("freeze", "stop", "sensorfault", "zero"):
                raise FaultSyntaxError(f"fault {spec!r}: {kind!r} takes no value")
    start = _time(m.group("start"), "start", spec) if m.group("start") else 0.0
    duration = _time(m.group("duration"), "duration", spec) if m.group("duration") else math.inf
    if duration <= 0:
        raise FaultSyntaxError(f"fault {spec!r}: duration must be > 0")
    return Fault(target, kind, value, start, duration, spec)


class NodeFaults:
    """The faults of one node with their run-time state (burst counters, frozen values).

    The healthy path asks only ``if faults.any``; everything else is the fault path.
    """

    def __init__(self, faults: Iterable[Fault], rng: random.Random) -> None:
        self.faults = tuple(faults)
        self.any = bool(self.faults)
        self.rng = rng
        self._burst_left = [int(f.value) if f.kind == "burst" else 0 for f in self.faults]
        #: value captured when a freeze began (per fault index), None while not frozen
        self._frozen: list[tuple[float, ...] | None] = [None] * len(self.faults)
        replays = [int(f.value) for f in self.faults if f.kind == "replay"]
        #: replay: the last samples (a ring of ``_history_n``), None without a replay fault
        self._history_n = max(replays, default=0) + 1
        self._replays = bool(replays)
        self._history: np.ndarray | None = None
        self._history_i = 0

    def active(self, kind: str, t: float) -> Fault | None:
        """The first fault of ``kind`` active at ``t``, or None."""
        for f in self.faults:
            if f.kind == kind and f.active(t):
                return f
        return None

    def dropped(self, t: float) -> bool:
        """Should this data frame be lost (drop probability or an unfinished burst)?"""
        for i, f in enumerate(self.faults):
            if f.kind == "drop" and f.active(t) and self.rng.random() < f.value:
                return True
            if f.kind == "burst" and t + _SLACK >= f.start and self._burst_left[i] > 0:
                self._burst_left[i] -= 1
                return True
        return False

    def values(self, t: float, live: tuple[float, ...]) -> tuple[float, ...]:
        """The sample's values after the active value faults (the first active one of
        freeze, replay, zero wins; jump and drift add to it); ``live`` if none is active.
        A replay keeps every sample in a ring (allocated on the first sample)."""
        out = live
        if self._replays:
            self._remember(live)
        for i, f in enumerate(self.faults):
            if f.kind not in VALUE_KINDS:
                continue
            if not f.active(t):
                self._frozen[i] = None
                continue
            if f.kind == "freeze":
                if self._frozen[i] is None:
                    self._frozen[i] = live
                out = self._frozen[i]  # type: ignore[assignment]
            elif f.kind == "replay":
                out = self._recalled(int(f.value))
            elif f.kind == "zero":
                out = (0.0,) * len(live)
            elif f.kind == "jump":
                out = (out[0] + f.value,) + out[1:]
            else:  # drift
                out = (out[0] + f.value * max(t - f.start, 0.0),) + out[1:]
        return out

    def _remember(self, live: tuple[float, ...]) -> None:
        h = self._history
        if h is None or h.shape[1] != len(live):
            h = self._history = np.zeros((self._history_n, len(live)))
            h[:] = live  # before the first sample: as the first one
        h[self._history_i % self._history_n] = live
        self._history_i += 1

    def _recalled(self, n: int) -> tuple[float, ...]:
        """The values of ``n`` samples before the current one (the oldest kept before)."""
        h = self._history
        assert h is not None
        i = max(self._history_i - 1 - n, 0)
        return tuple(float(v) for v in h[i % self._history_n])

    def counter_offset(self, t: float) -> int:
        f = self.active("counter", t)
        return int(f.value) if f is not None else 0

    def corrupt_crc(self, t: float) -> bool:
        f = self.active("crc", t)
        return f is not None and (f.value >= 1.0 or self.rng.random() < f.value)

    def delay(self, t: float) -> float:
        f = self.active("delay", t)
        return f.value if f is not None else 0.0


def split_faults(faults: Iterable[Fault]) -> dict[str, list[Fault]]:
    """Faults grouped by node name (every node present, maybe with an empty list)."""
    out: dict[str, list[Fault]] = {t: [] for t in TARGETS}
    for f in faults:
        if not isinstance(f, Fault):
            raise TypeError(f"faults must be Fault objects (use parse_fault), got {f!r}")
        out[f.target].append(f)
    return out
