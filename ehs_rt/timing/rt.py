"""Opt-in real-time settings for the loop thread: SCHED_FIFO, CPU affinity, mlockall,
timer slack, and a gc-free section.

Each setting is off unless asked for (timer slack: 1 ns by default, which needs no
privilege). A setting that needs a privilege the process lacks raises :class:`RtError`
naming the capability and how to grant it, unless ``best_effort`` is set, in which case
the setting is skipped and a warning is returned in the list of what was applied.

================  ============================================  ===========================
option            what it does                                  needs
================  ============================================  ===========================
priority=N        ``sched_setscheduler(SCHED_FIFO, N)``: the    CAP_SYS_NICE, or
                  thread preempts every normal task             RLIMIT_RTPRIO >= N
cpu=N             ``sched_setaffinity({N})``: pin the thread    N in the allowed CPU set
mlock=True        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no    CAP_IPC_LOCK, or
                  page faults to disk in the loop               RLIMIT_MEMLOCK >= the RSS
timer_slack_ns=1  ``prctl(PR_SET_TIMERSLACK)``: the kernel may  nothing
                  not delay wake-ups by its default 50 us
================  ============================================  ===========================

Scheduling policy, affinity and timer slack are per thread on Linux: call :func:`apply_rt`
from the thread that runs the loop. ``mlockall`` covers the whole process.

Example::

    opts = RtOptions(priority=80, cpu=1, mlock=True)
    for line in apply_rt(opts):       # e.g. "SCHED_FIFO priority 80"
        log.info("rt: %s", line)
    with rt_section():
        loop.run()
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_rt.config import ConfigError, param, validate

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2


class RtError(ConfigError):
    """A real-time setting cannot be applied; the message names the missing capability or
    the bad value and what would be valid."""


@dataclass(frozen=True)
class RtOptions:
    """Real-time settings for the loop thread (all opt-in; see the module docstring).

    ``priority`` None keeps the normal scheduler (SCHED_OTHER); ``cpu`` None keeps the
    affinity; ``timer_slack_ns`` None keeps the thread's slack (default 50 us).
    """

    priority: int | None = param(None, "", ge=1, le=99, doc="SCHED_FIFO priority")
    cpu: int | None = param(None, "", ge=0, doc="CPU to pin the loop thread to")
    mlock: bool = param(False, doc="mlockall(MCL_CURRENT | MCL_FUTURE)")
    best_effort: bool = param(False, doc="skip settings that lack a privilege, warn")
    timer_slack_ns: int | None = param(1, "ns", ge=1, doc="prctl(PR_SET_TIMERSLACK)")

    def __post_init__(self) -> None:
        for name in ("priority", "cpu", "timer_slack_ns"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
                raise RtError(f"[rt] {name} = {v!r} must be an integer or unset")
        try:
            validate(self, "rt")
        except RtError:
            raise
        except ConfigError as exc:
            raise RtError(str(exc)) from None

    @property
    def any_privileged(self) -> bool:
        """True when a setting that may need a capability is requested."""
        return self.priority is not None or self.mlock


class RtApplied(list):
    """What :func:`apply_rt` did, one line each; skipped settings (best effort) are in
    the list as lines starting with ``"warning: "`` and also in :attr:`warnings`."""

    def __init__(self) -> None:
        super().__init__()
        self.warnings: list[str] = []

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        self.append("warning: " + text)


def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def _fail(opts: RtOptions, applied: RtApplied, text: str) -> None:
    if opts.best_effort:
        applied.warn(text + " (skipped: --rt-best-effort)")
        return
    raise RtError(text + "; or pass --rt-best-effort to run without it")


def _rlimit_text(which: int) -> str:
    soft, _hard = resource.getrlimit(which)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def _apply_priority(opts: RtOptions, applied: RtApplied) -> None:
    prio = opts.priority
    assert prio is not None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except PermissionError:
        _fail(opts, applied,
              f"SCHED_FIFO priority {prio} needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {prio}, and "
              f"this process has neither (RLIMIT_RTPRIO is "
              f"{_rlimit_text(resource.RLIMIT_RTPRIO)}); grant one with the systemd unit "
              f"tools/ehs-rt.service, 'setcap cap_sys_nice+ep' on the interpreter, or an "
              f"rtprio line as in tools/rt-limits.conf")
        return
    except OSError as exc:
        _fail(opts, applied, f"SCHED_FIFO priority {prio} failed: {exc.strerror}")
        return
    applied.append(f"SCHED_FIFO priority {prio}")
    runtime = _read_int("/proc/sys/kernel/sched_rt_runtime_us")
    if runtime is not None and runtime >= 0:
        period = _read_int("/proc/sys/kernel/sched_rt_period_us") or 1_000_000
        applied.append(f"RT throttling: at most {runtime} us of every {period} us "
                       f"(kernel.sched_rt_runtime_us)")


def _apply_cpu(opts: RtOptions, applied: RtApplied) -> None:
    cpu = opts.cpu
    assert cpu is not None
    allowed = sorted(os.sched_getaffinity(0))
    if cpu not in allowed:
        _fail(opts, applied, f"cpu {cpu} is not available to this process; valid: "
                             f"{', '.join(map(str, allowed))}")
        return
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        _fail(opts, applied, f"CPU affinity {cpu} failed: {exc.strerror}")
        return
    applied.append(f"CPU affinity {{{cpu}}}")


def _apply_mlock(opts: RtOptions, applied: RtApplied) -> None:
    if _LIBC is None:
        _fail(opts, applied, "mlockall unavailable (no libc)")
        return
    if _LIBC.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        applied.append("mlockall(MCL_CURRENT | MCL_FUTURE)")
        return
    err = ctypes.get_errno()
    _fail(opts, applied,
          f"mlockall needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK above the process's size, and "
          f"this process has neither (errno {errno.errorcode.get(err, err)}; RLIMIT_MEMLOCK "
          f"is {_rlimit_text(resource.RLIMIT_MEMLOCK)} bytes, resident {_rss_text()}); grant "
          f"one with the systemd unit tools/ehs-rt.service, 'setcap cap_ipc_lock+ep' on the "
          f"interpreter, or a memlock line as in tools/rt-limits.conf")


def _apply_slack(opts: RtOptions, applied: RtApplied) -> None:
    ns = opts.timer_slack_ns
    assert ns is not None
    if _LIBC is None or _LIBC.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
        applied.warn(f"timer slack {ns} ns not set (prctl unavailable)")
        return
    applied.append(f"timer slack {ns} ns")


def apply_rt(opts: RtOptions) -> RtApplied:
    """Apply ``opts`` to the calling thread (and mlockall to the process).

    Order: timer slack, CPU affinity, mlockall, SCHED_FIFO last (so a failure leaves the
    thread at normal priority).
    :returns: one line per setting applied, warnings (``"warning: ..."``) for skipped ones.
    :raises RtError: a setting lacks its privilege or is invalid and not ``best_effort``.
    """
    applied = RtApplied()
    if opts.timer_slack_ns is not None:
        _apply_slack(opts, applied)
    if opts.cpu is not None:
        _apply_cpu(opts, applied)
    if opts.mlock:
        _apply_mlock(opts, applied)
    if opts.priority is not None:
        _apply_priority(opts, applied)
    return applied


def reset_rt() -> None:
    """Return the calling thread to SCHED_OTHER (e.g. after a benchmark section)."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def rt_state() -> dict[str, Any]:
    """The calling thread's current real-time state (for logs and benchmark reports)."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
             os.SCHED_RR: "SCHED_RR"}
    slack = _LIBC.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0) if _LIBC is not None else -1
    return {
        "policy": names.get(policy, str(policy)),
        "priority": os.sched_getparam(0).sched_priority,
        "cpus": sorted(os.sched_getaffinity(0)),
        "timer_slack_ns": slack,
        "rlimit_rtprio": _rlimit_text(resource.RLIMIT_RTPRIO),
        "rlimit_memlock": _rlimit_text(resource.RLIMIT_MEMLOCK),
        "sched_rt_runtime_us": _read_int("/proc/sys/kernel/sched_rt_runtime_us"),
    }


@contextlib.contextmanager
def rt_section(switch_interval_s: float | None = None) -> Iterator[None]:
    """Run the loop with the garbage collector frozen and disabled; restored afterwards.

    ``gc.freeze()`` moves every object alive now out of the collector's reach, so even an
    explicit collection later has nothing old to scan; ``gc.disable()`` stops automatic
    collections (the loop allocates nothing per cycle, so nothing piles up).
    :param switch_interval_s: optionally lower ``sys.setswitchinterval`` (default 5 ms)
        so the loop thread gets the GIL back sooner from other Python threads.
    """
    was_enabled = gc.isenabled()
    old_interval = sys.getswitchinterval()
    gc.collect()
    gc.freeze()
    gc.disable()
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(old_interval)
        gc.unfreeze()
        if was_enabled:
            gc.enable()


def _read_int(path: str) -> int | None:
    try:
        return int(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None


def _rss_text() -> str:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"
