"""The loop's clock: absolute deadlines, bounded spin, EINTR, fallback, overrun skipping."""

from __future__ import annotations

import signal
import time

import pytest

from ehs_rt.timing import clock
from ehs_rt.timing.clock import monotonic_ns, next_deadline, sleep_until_ns

MS = 1_000_000
#: the clock itself can only be tested on the real clock
pytestmark = pytest.mark.timing


def test_wakes_at_or_after_the_deadline_and_reports_the_lateness() -> None:
    for spin in (0, 100_000):
        deadline = monotonic_ns() + 3 * MS
        late = sleep_until_ns(deadline, spin_ns=spin)
        after = monotonic_ns()
        assert late >= 0
        assert after >= deadline
        assert after - deadline >= late  # lateness was measured at the wake, before now


def test_deadline_in_the_past_returns_at_once_with_its_lateness(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """No sleep and no spin: the clock is read once, the deadline has passed, and that
    reading gives the lateness (counted readings, not a wall-clock bound that a loaded
    machine's preemption can break)."""
    readings = []

    def reading() -> int:
        readings.append(1)
        return time.monotonic_ns()

    def no_sleep(*_a: object) -> None:
        raise AssertionError("slept for a deadline in the past")

    deadline = monotonic_ns() - 5 * MS
    monkeypatch.setattr(clock, "monotonic_ns", reading)
    monkeypatch.setattr(clock, "_sleep_abs_ns", no_sleep)
    late = sleep_until_ns(deadline)
    assert len(readings) == 1  # the deadline had passed at the first reading: no spin
    assert 5 * MS <= late < 500 * MS


def test_sleeps_instead_of_spinning_the_whole_wait() -> None:
    """A 50 ms wait with a 100 us spin must use far less than 50 ms of CPU."""
    cpu0 = time.thread_time_ns()
    sleep_until_ns(monotonic_ns() + 50 * MS, spin_ns=100_000)
    used = time.thread_time_ns() - cpu0
    assert used < 15 * MS, f"used {used / 1e6:.1f} ms of CPU for a 50 ms sleep"


def test_spin_lands_closer_to_the_deadline_than_the_spin_window() -> None:
    """With a 2 ms spin window, the wake is a busy-wait finish: lateness far below the
    window for most cycles (generous bound for a loaded 2-core machine). A machine that
    did not give this process its CPU for the spin (median 2.0 ms late at load 9 with a
    busy loop) is measured again, with its figures as a warning (tests/realclock.py); after
    three, on a machine with more runnable work than CPUs, it skips with them."""
    from realclock import retry_when_spoiled

    def attempt() -> int:
        lates = sorted(sleep_until_ns(monotonic_ns() + 3 * MS, spin_ns=2 * MS)
                       for _ in range(20))
        return lates[len(lates) // 2]

    from realclock import skip_if_oversubscribed

    median = retry_when_spoiled(
        attempt, lambda m: f"median lateness {m / 1e6:.2f} ms" if m >= MS else None)
    if median >= MS:
        skip_if_oversubscribed(f"a spin's median lateness {median / 1e6:.2f} ms")
    assert median < 1 * MS, f"median lateness {median / 1e6:.2f} ms"


def test_absolute_deadlines_do_not_drift_with_work_in_the_cycle() -> None:
    """300 cycles of 1 ms with 0.3 ms of work each: a relative sleep would end ~90 ms late;
    absolute deadlines end within the last wake's lateness of 300 T."""
    n, work_ns = 300, 300_000
    t0 = monotonic_ns() + MS
    late = 0
    for k in range(n):
        late = sleep_until_ns(t0 + k * MS)
        busy_until = monotonic_ns() + work_ns
        while monotonic_ns() < busy_until:
            pass
    end = monotonic_ns()
    expected = t0 + (n - 1) * MS + work_ns
    assert end - expected < 40 * MS + late
    assert end >= expected


def test_eintr_from_signals_does_not_end_the_sleep_early() -> None:
    hits = []
    old = signal.signal(signal.SIGALRM, lambda *_: hits.append(1))
    signal.setitimer(signal.ITIMER_REAL, 0.002, 0.002)
    try:
        deadline = monotonic_ns() + 60 * MS
        late = sleep_until_ns(deadline, spin_ns=0)
        woke = monotonic_ns()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0, 0)
        signal.signal(signal.SIGALRM, old)
    assert len(hits) >= 3, "the timer signal should have interrupted the sleep"
    assert woke >= deadline and late >= 0


def test_a_signal_handler_that_raises_interrupts_the_sleep() -> None:
    def boom(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, 0.01)
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            sleep_until_ns(monotonic_ns() + 2000 * MS, spin_ns=0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert time.monotonic() - t0 < 1.0


def test_time_sleep_fallback_keeps_the_contract(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(clock, "_clock_nanosleep", None)
    deadline = monotonic_ns() + 5 * MS
    late = sleep_until_ns(deadline, spin_ns=0)
    assert late >= 0 and monotonic_ns() >= deadline


def test_backend_is_clock_nanosleep_on_linux() -> None:
    assert clock.SLEEP_BACKEND == "clock_nanosleep" and clock.HAVE_CLOCK_NANOSLEEP


def test_own_timespec_for_another_thread() -> None:
    ts = clock.new_timespec()
    deadline = monotonic_ns() + 2 * MS
    assert sleep_until_ns(deadline, spin_ns=0, ts=ts) >= 0
    assert ts.contents.tv_sec * 1_000_000_000 + ts.contents.tv_nsec == deadline


@pytest.mark.parametrize(
    ("now_offset", "expected"),
    [
        (0.5, (11, 0)),    # finished inside its period: next cycle, nothing missed
        (1.0, (12, 1)),    # exactly on t_11: that deadline has passed -> skip it
        (3.7, (14, 3)),    # t_11..t_13 passed: resume at t_14, never a burst
        (0.999, (11, 0)),
    ],
)
def test_next_deadline_skips_to_the_first_future_deadline(now_offset, expected) -> None:
    t0, P, k = 1_000_000_000, MS, 10
    now = t0 + k * P + int(round(now_offset * P))
    k_next, missed = next_deadline(t0, P, k, now)
    assert (k_next, missed) == expected
    assert t0 + k_next * P > now
    assert t0 + (k_next - 1) * P <= now or missed == 0


def test_each_thread_sleeps_with_its_own_timespec() -> None:
    """The loop and the emulator thread sleep at once in one process: a shared timespec
    could be overwritten between filling it and the call, handing one thread the other's
    deadline. Each thread's timespec holds its own last target."""
    import threading

    seen: dict[int, tuple[object, int, set[int]]] = {}

    def worker(offset_ns: int) -> None:
        targets = set()
        for _ in range(20):
            d = monotonic_ns() + 2 * MS + offset_ns
            targets.add(d - 100_000)
            sleep_until_ns(d, spin_ns=100_000)
        ts = clock._thread_ts()
        seen[offset_ns] = (ts, ts.contents.tv_sec * 1_000_000_000 + ts.contents.tv_nsec, targets)

    threads = [threading.Thread(target=worker, args=(o,)) for o in (0, 300_000)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    (ts_a, got_a, mine_a), (ts_b, got_b, mine_b) = seen[0], seen[300_000]
    assert ts_a is not ts_b and ts_a is not clock._thread_ts()
    assert got_a in mine_a and got_a not in mine_b
    assert got_b in mine_b and got_b not in mine_a
