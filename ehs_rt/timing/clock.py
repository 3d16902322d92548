"""The loop's clock: CLOCK_MONOTONIC and an absolute-deadline sleep that wakes on time.

``sleep_until_ns(deadline)`` sleeps with ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)``
(called through ctypes, which releases the GIL while the thread sleeps) until ``spin_ns``
before the deadline and then busy-waits the rest, so the wake-up lands on the deadline to a
fraction of a microsecond instead of the kernel's wake-up latency plus timer slack.
An absolute deadline never accumulates drift: cycle k wakes at ``t0 + k T`` however long
cycle k-1 took.

The spin is bounded by ``spin_ns`` (the caller's choice, default 100 us) and never covers a
whole period: under SCHED_FIFO a thread that never sleeps is throttled by the kernel
(``sched_rt_runtime_us``) and then stalls for the rest of ``sched_rt_period_us``
(docs/realtime.md).

If libc has no ``clock_nanosleep`` (not Linux/glibc/musl), the sleep falls back to
``time.sleep`` of the remaining time; :data:`SLEEP_BACKEND` says which one is in use.

Example::

    period_ns = 1_000_000
    deadline = monotonic_ns() + period_ns
    for k in range(1000):
        late_ns = sleep_until_ns(deadline)      # >= 0
        ...                                      # the cycle's work
        deadline += period_ns
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import logging
import threading
import time
from typing import Callable, Protocol

log = logging.getLogger("ehs_rt.timing.clock")

#: nanoseconds on CLOCK_MONOTONIC (``time.monotonic_ns`` is CLOCK_MONOTONIC on Linux)
monotonic_ns = time.monotonic_ns

CLOCK_MONOTONIC = getattr(time, "CLOCK_MONOTONIC", 1)
TIMER_ABSTIME = 1  # <time.h> on Linux
NS_PER_S = 1_000_000_000

#: default spin before a deadline [ns]: the sleep wakes this early and busy-waits the rest
DEFAULT_SPIN_NS = 100_000


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_clock_nanosleep():
    """libc's ``clock_nanosleep`` as a ctypes function, or None (with the reason logged)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError) as exc:
        log.warning("clock_nanosleep unavailable (%s): falling back to time.sleep", exc)
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                   ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int  # returns the error number itself (not via errno)
    return fn


_clock_nanosleep = _load_clock_nanosleep()
#: "clock_nanosleep" (absolute deadline, TIMER_ABSTIME) or "time.sleep" (fallback)
SLEEP_BACKEND = "clock_nanosleep" if _clock_nanosleep is not None else "time.sleep"
HAVE_CLOCK_NANOSLEEP = _clock_nanosleep is not None

# One preallocated timespec per thread (the loop's and, in one process, the emulator's):
# a shared one could be overwritten by the other thread between filling it and the call.
_local = threading.local()


def _thread_ts():
    try:
        return _local.ts
    except AttributeError:
        _local.ts = ctypes.pointer(_Timespec())
        return _local.ts


def _sleep_abs_ns(target_ns: int, ts_ptr) -> None:
    """Sleep until ``target_ns`` on CLOCK_MONOTONIC; retried after EINTR (signal handlers,
    which Python runs between the retries, may raise, e.g. KeyboardInterrupt)."""
    if _clock_nanosleep is None:
        remaining = target_ns - monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / NS_PER_S)
        return
    ts = ts_ptr.contents
    ts.tv_sec = target_ns // NS_PER_S
    ts.tv_nsec = target_ns % NS_PER_S
    while True:
        rc = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ts_ptr, None)
        if rc != errno.EINTR:
            return  # 0, or EINVAL for an impossible timespec (cannot happen: target >= 0)


def sleep_until_ns(deadline_ns: int, spin_ns: int = DEFAULT_SPIN_NS, ts=None) -> int:
    """Sleep until ``deadline_ns`` (CLOCK_MONOTONIC, ns); return the wake lateness in ns (>= 0).

    :param spin_ns: wake this much before the deadline and busy-wait the rest (0 = pure
        sleep; lateness is then the kernel's wake-up latency plus the thread's timer slack).
        The spin never starts earlier than ``spin_ns`` before the deadline.
    :param ts: a preallocated timespec pointer (:func:`new_timespec`); None uses the
        calling thread's own (created at its first sleep).
    A deadline already in the past returns at once with its lateness (no sleep, no spin).
    """
    now = monotonic_ns()
    if now >= deadline_ns:
        return now - deadline_ns
    wake = deadline_ns - spin_ns
    if now < wake:
        _sleep_abs_ns(wake, _thread_ts() if ts is None else ts)
    now = monotonic_ns()
    while now < deadline_ns:
        now = monotonic_ns()
    return now - deadline_ns


def new_timespec():
    """A preallocated timespec pointer for :func:`sleep_until_ns` (``ts=``)."""
    return ctypes.pointer(_Timespec())


class Clock(Protocol):
    """What the loop needs of a clock: the time [ns] and an absolute-deadline sleep on it
    that returns how late it woke [ns]. :data:`SYSTEM_CLOCK` is CLOCK_MONOTONIC;
    :class:`VirtualClock` is a test's."""

    def monotonic_ns(self) -> int: ...

    def sleep_until_ns(self, deadline_ns: int, spin_ns: int = DEFAULT_SPIN_NS) -> int: ...


class SystemClock:
    """CLOCK_MONOTONIC and :func:`sleep_until_ns`: the loop's clock on a rig."""

    monotonic_ns = staticmethod(monotonic_ns)
    sleep_until_ns = staticmethod(sleep_until_ns)


#: the real clock (the default of every loop)
SYSTEM_CLOCK = SystemClock()


class VirtualClock:
    """A clock that moves only when read or slept on, for deterministic timing tests: the
    loop takes it as its clock (``ControlLoop(..., clock=c)``, a :class:`Clock`).

    :param read_ns: every reading advances the clock this much (work takes time).
    :param lateness_ns: ``n -> ns``: how late the n-th sleep (from 1) wakes after its
        deadline (None: on time).
    :meth:`advance` moves it by hand, e.g. from an ``on_cycle`` hook to stall a cycle.
    """

    def __init__(self, start_ns: int = 10**12, read_ns: int = 1000,
                 lateness_ns: Callable[[int], int] | None = None) -> None:
        self.now_ns = start_ns
        self.read_ns = read_ns
        self.lateness_ns = lateness_ns
        self.sleeps = 0

    def monotonic_ns(self) -> int:
        self.now_ns += self.read_ns
        return self.now_ns

    def sleep_until_ns(self, deadline_ns: int, spin_ns: int = 0, ts=None) -> int:  # noqa: ARG002
        self.sleeps += 1
        late = 0 if self.lateness_ns is None else int(self.lateness_ns(self.sleeps))
        self.now_ns = max(self.now_ns, deadline_ns + late)
        return self.now_ns - deadline_ns

    def advance(self, ns: int) -> None:
        """Move the clock forward by ``ns`` (a stall)."""
        self.now_ns += int(ns)


def next_deadline(t0_ns: int, period_ns: int, k: int, now_ns: int) -> tuple[int, int]:
    """The next cycle index whose deadline ``t0 + k' T`` is still in the future.

    Called after cycle ``k`` finished at ``now_ns``: returns ``(k', missed)`` where ``k' = k+1``
    when on time, else the first future cycle (never a catch-up burst), and ``missed`` the
    number of deadlines skipped (``k' - k - 1``, 0 when on time).
    """
    k_next = k + 1
    if t0_ns + k_next * period_ns <= now_ns:
        k_next = (now_ns - t0_ns) // period_ns + 1
    return k_next, k_next - k - 1
