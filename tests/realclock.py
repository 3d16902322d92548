"""Retry with figures: a real-clock test whose run a stalled machine can spoil.

A test on the real clock (``@pytest.mark.timing``) cannot keep a loaded machine from
stopping its process for longer than a timeout of the loop; when the run it checks was
spoiled that way (the test's ``spoiled`` says so from the run's own figures), it is run
again, at most ``attempts`` times, and each spoiled attempt is reported as a warning with
its figures and the load, so ``pytest`` says what happened; the last attempt's outcome is
what the test asserts on, so a run that fails for another reason fails at once.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class MachineStalled(UserWarning):
    """A real-clock attempt spoiled by the machine, retried."""


def retry_when_spoiled(attempt: Callable[[], T], spoiled: Callable[[T], str | None],
                       attempts: int = 3) -> T:
    """``attempt()`` until ``spoiled(outcome)`` is None or ``attempts`` ran; the last outcome."""
    for i in range(1, attempts + 1):
        outcome = attempt()
        why = spoiled(outcome)
        if why is None or i == attempts:
            return outcome
        warnings.warn(MachineStalled(
            f"attempt {i} of {attempts} spoiled by the machine ({why}) at load average "
            f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs: run again"), stacklevel=2)
    raise AssertionError("unreachable")


def skip_if_oversubscribed(why: str) -> None:
    """Skip, with ``why`` and the load, when more runnable work than CPUs could explain a
    spoiled real-clock run (the 1-minute load average above the CPU count); return when
    the machine had room, so that the caller's assertion fails for its own reason."""
    import pytest

    load, cpus = os.getloadavg()[0], os.cpu_count() or 1
    if load > cpus:
        pytest.skip(f"not checkable on this machine now: {why} at load average {load:.2f} "
                    f"on {cpus} CPUs (more runnable work than CPUs)")


def wait_until(condition: Callable[[], object], timeout_s: float = 10.0,
               poll_s: float = 0.005) -> bool:
    """Poll ``condition()`` every ``poll_s`` until it holds (True) or ``timeout_s`` of wall
    clock passed (False): a test that waits for a thread of its own waits for what it
    needs, not for a fixed time, so a loaded machine makes it slower, not different."""
    import time

    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(poll_s)
    return True
