"""The retry-with-figures helper of the real-clock tests (tests/realclock.py)."""

from __future__ import annotations

import pytest
from realclock import MachineStalled, retry_when_spoiled


def test_a_spoiled_attempt_is_retried_with_a_warning_and_another_failure_is_not():
    outcomes = iter(["stalled 5.6 ms", "stalled 7 ms", "ok"])
    with pytest.warns(MachineStalled) as seen:
        got = retry_when_spoiled(lambda: next(outcomes),
                                 lambda o: o if o.startswith("stalled") else None)
    assert got == "ok"
    texts = [str(w.message) for w in seen]
    assert len(texts) == 2 and texts[0].startswith(
        "attempt 1 of 3 spoiled by the machine (stalled 5.6 ms) at load average"), texts
    calls = []
    assert retry_when_spoiled(lambda: calls.append(1) or "wrong fit", lambda o: None) == "wrong fit"
    assert calls == [1]  # a failure of another kind is asserted on at once
    with pytest.warns(MachineStalled):
        assert retry_when_spoiled(lambda: "stalled", lambda o: o, attempts=2) == "stalled"


def test_skip_if_oversubscribed_skips_only_above_the_cpu_count(monkeypatch):
    import os

    from realclock import skip_if_oversubscribed

    monkeypatch.setattr(os, "getloadavg", lambda: (1.0, 1.0, 1.0))
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    skip_if_oversubscribed("late")  # room to spare: the caller asserts
    monkeypatch.setattr(os, "getloadavg", lambda: (8.8, 7.0, 6.0))
    with pytest.raises(pytest.skip.Exception, match=r"late at load average 8.80 on 2 CPUs"):
        skip_if_oversubscribed("late")
