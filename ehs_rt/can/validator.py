"""Receive validation of the frames a node consumes (in the spirit of opendbc's CANParser).

For every expected message the validator checks, in this order: frame type (a remote,
error or FD frame with our id is rejected), length (DLC), E2E CRC, counter, signal ranges;
and it tracks freshness (age of the last accepted frame against the message's period).
Every reject is counted by reason (:class:`Reject`), globally and per message. Frames
with ids it does not expect (including 29-bit ids) are ignored and counted in
``unknown_ids``; nothing a frame contains can make :meth:`FrameValidator.feed` raise.

Counter rules (AUTOSAR E2E profile 1 semantics):

- ``feed(msg, now, expected_counter=k)`` (SYNC mode: the sensor answers SYNC(k)): the
  counter must equal ``k mod 256``; anything else is a sample of another cycle.
- ``feed(msg, now)`` (cyclic mode): the counter must advance by 1..``max_delta`` against
  the last accepted frame. A repeat (delta 0) or a jump past ``max_delta`` is rejected (a
  jump resynchronises, so the next frame of the new sequence passes); a jump of 2..
  ``max_delta`` is accepted and counts its lost frames.

Error budget (leaky bucket, per message): every reject and every accepted jump adds 1;
every cleanly accepted frame drains ``leak``. Above ``budget`` the message is invalid
(``over_budget``); it becomes valid again only after ``valid_after`` consecutive good frames
*and* the bucket has drained to half the budget (hysteresis). The defaults (budget 5,
leak 0.1) tolerate bursts of 5 errors and a sustained error rate below 1 in 11 frames.

Freshness: a message is valid only while ``age <= max_age`` (``stale_factor`` times its
period unless given). A message that went stale needs ``valid_after`` frames again.

Example::

    v = FrameValidator(codecs, expected={"LVDT_Position": 1e-3, "Pressure": 1e-3,
                                         "Valve_Status": 1e-2})
    codec = v.feed(msg, now, expected_counter=k)
    if codec is not None:
        y = codec.values[0]
    if not v.valid("LVDT_Position", now): ...
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import can

from ehs_rt.can.codec import Codec, Codecs
from ehs_rt.can.reject import REASONS, Reject
from ehs_rt.config import ConfigError

_FRAME = Reject.FRAME
_COUNTER = int(Reject.COUNTER)


class _Track:
    """Receive state of one expected message."""

    __slots__ = ("codec", "name", "period", "max_age", "last_time", "last_counter",
                 "good_run", "bucket", "ok", "accepted", "lost", "rejects", "span")

    def __init__(self, codec: Codec, period: float | None, max_age: float | None,
                 max_delta: int) -> None:
        self.codec = codec
        self.name = codec.name
        self.period = period
        self.max_age = math.inf if max_age is None else max_age
        self.last_time = -math.inf
        self.last_counter = -1
        self.good_run = 0
        self.bucket = 0.0
        self.ok = False
        self.accepted = 0
        self.lost = 0
        self.rejects = dict.fromkeys(REASONS, 0)
        self.span = max_delta - 1


class FrameValidator:
    """Validates received frames of the ``expected`` messages.

    :param codecs: from :func:`ehs_rt.can.load_codecs` (the validator decodes into them).
    :param expected: message name -> nominal period in s (``None`` for event messages,
        which never go stale).
    :param max_age: per-message age limit in s, overriding ``stale_factor * period``.
    :param stale_factor: age limit in periods (default 3).
    :param max_delta: largest accepted counter jump in cyclic mode (default 3).
    :param budget: error budget (leaky bucket level) above which a message is invalid.
    :param leak: bucket drain per good frame.
    :param valid_after: consecutive good frames needed to become valid.
    :raises ConfigError: unknown message names or out-of-range parameters.
    """

    def __init__(self, codecs: Codecs, expected: Mapping[str, float | None], *,
                 max_age: Mapping[str, float] | None = None, stale_factor: float = 3.0,
                 max_delta: int = 3, budget: float = 5.0, leak: float = 0.1,
                 valid_after: int = 2) -> None:
        if not expected:
            raise ConfigError("FrameValidator: expected must name at least one message")
        if not (isinstance(max_delta, int) and 1 <= max_delta <= 255):
            raise ConfigError(f"max_delta = {max_delta!r} is out of range; valid: 1..255")
        if not budget > 0:
            raise ConfigError(f"budget = {budget!r} is out of range; valid: > 0")
        if not 0 < leak <= budget:
            raise ConfigError(f"leak = {leak!r} is out of range; valid: > 0 and <= budget")
        if not (isinstance(valid_after, int) and valid_after >= 1):
            raise ConfigError(f"valid_after = {valid_after!r} is out of range; valid: >= 1")
        if not stale_factor > 0:
            raise ConfigError(f"stale_factor = {stale_factor!r} is out of range; valid: > 0")
        max_age = dict(max_age or {})
        for name in list(expected) + list(max_age):
            if name not in codecs:
                raise ConfigError(f"FrameValidator: no message {name!r} in the DBC; "
                                  "messages: " + ", ".join(codecs))
        self.budget = float(budget)
        self.leak = float(leak)
        self.valid_after = valid_after
        self._tracks: dict[int, _Track] = {}
        self._by_name: dict[str, _Track] = {}
        for name, period in expected.items():
            if period is not None and not period > 0:
                raise ConfigError(f"expected[{name!r}] = {period!r}: period must be > 0 s "
                                  "or None for an event message")
            age = max_age.get(name, None if period is None else stale_factor * period)
            t = _Track(codecs[name], period, age, max_delta)
            self._tracks[t.codec.frame_id] = t
            self._by_name[name] = t
        #: rejected frames by reason (all expected messages)
        self.rejects: dict[Reject, int] = dict.fromkeys(REASONS, 0)
        #: frames rejected (sum of ``rejects``)
        self.rejected_total = 0
        #: frames accepted
        self.accepted = 0
        #: intact frames of an earlier cycle (:meth:`feed_late`), neither accepted nor rejected
        self.late = 0
        #: frames ignored because their id is not expected (or is a 29-bit id)
        self.unknown_ids = 0
        #: id of the last ignored frame (-1 if none)
        self.last_unknown_id = -1

    # -- the per-frame path ---------------------------------------------------------------
    def _data_track(self, msg: can.Message):
        """The track of a classic data frame with an expected 11-bit id, else None (an
        unknown id or a wrong frame type, counted as such)."""
        t = self._tracks.get(msg.arbitration_id)
        if t is None or msg.is_extended_id:
            self.unknown_ids += 1
            self.last_unknown_id = msg.arbitration_id
            return None
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self._reject(t, _FRAME)
            return None
        return t

    def feed(self, msg: can.Message, now: float, expected_counter: int | None = None
             ) -> Codec | None:
        """Validate and decode one received frame at time ``now`` (s, the caller's clock).

        :returns: the codec (its ``values`` hold the frame) if accepted, else ``None``.
        """
        t = self._data_track(msg)
        if t is None:
            return None
        c = t.codec
        if expected_counter is not None:
            r = c.unpack(msg.data, expected_counter & 255, 0)
        elif t.last_counter < 0:
            r = c.unpack(msg.data)
        else:
            r = c.unpack(msg.data, (t.last_counter + 1) & 255, t.span)
        if r:
            if r == _COUNTER and expected_counter is None and t.last_counter != c.seen_counter:
                t.last_counter = c.seen_counter  # wrong sequence: resynchronise
            self._reject(t, r)
            return None
        cnt = c.counter
        if now - t.last_time > t.max_age:  # was stale: start over
            t.good_run = 0
            t.ok = False
        if expected_counter is None and t.last_counter >= 0 and cnt >= 0 \
                and (cnt - t.last_counter) & 255 != 1:
            t.lost += ((cnt - t.last_counter) & 255) - 1
            t.bucket += 1.0
            t.good_run = 0
            if t.bucket > self.budget:
                t.ok = False
        else:
            t.good_run += 1
            b = t.bucket - self.leak
            t.bucket = b if b > 0.0 else 0.0
        t.last_counter = cnt
        t.last_time = now
        t.accepted += 1
        self.accepted += 1
        if not t.ok and t.good_run >= self.valid_after and t.bucket <= 0.5 * self.budget:
            t.ok = True
        return c

    def feed_late(self, msg: can.Message) -> bool:
        """Check a frame that answers an earlier cycle (the caller knows: it was queued
        before this cycle's SYNC, or carries a recent SYNC's counter) like any frame
        except for its counter: frame type, DLC, CRC, signal ranges.

        :returns: True if the frame is intact (a late answer: counted in ``late``, neither
            accepted nor rejected; the caller uses none of it), False if it was rejected
            (counted by reason, as :meth:`feed` does) or its id is not expected.
        """
        t = self._data_track(msg)
        if t is None:
            return False
        r = t.codec.unpack(msg.data)  # any counter (base 0, span 255)
        if r:
            self._reject(t, r)
            return False
        self.late += 1
        return True

    def _reject(self, t: _Track, reason: int) -> None:
        reason = Reject(reason)
        t.rejects[reason] += 1
        self.rejects[reason] += 1
        self.rejected_total += 1
        t.good_run = 0
        t.bucket += 1.0
        if t.bucket > self.budget:
            t.ok = False

    # -- queries --------------------------------------------------------------------------
    def _track(self, name: str) -> _Track:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{name!r} is not an expected message; expected: "
                           + ", ".join(self._by_name)) from None

    def valid(self, name: str, now: float) -> bool:
        """Message ``name`` is fresh, within its error budget, and has been good for
        ``valid_after`` frames (with hysteresis)."""
        t = self._track(name)
        return t.ok and now - t.last_time <= t.max_age

    def age(self, name: str, now: float) -> float:
        """Seconds since the last accepted frame of ``name`` (``inf`` if none yet)."""
        return now - self._track(name).last_time

    def over_budget(self, name: str) -> bool:
        """The error bucket of ``name`` is above the budget."""
        return self._track(name).bucket > self.budget

    def codec(self, name: str) -> Codec:
        """The codec the validator decodes ``name`` into."""
        return self._track(name).codec

    def stats(self, name: str) -> dict[str, Any]:
        """Counters of one message: accepted, lost, rejects by reason name, bucket, valid."""
        t = self._track(name)
        return {"accepted": t.accepted, "lost": t.lost,
                "rejects": {r.name: n for r, n in t.rejects.items()},
                "bucket": t.bucket, "ok": t.ok, "last_counter": t.last_counter}

    def summary(self) -> dict[str, Any]:
        """All counters (JSON-ready)."""
        return {"accepted": self.accepted, "rejected": self.rejected_total,
                "late": self.late, "unknown_ids": self.unknown_ids,
                "rejects": {r.name: n for r, n in self.rejects.items()},
                "messages": {n: self.stats(n) for n in self._by_name}}
