"""``ehs-rt bench jitter``: the control loop's wake lateness and cycle work, side by side
with ``cyclictest`` (Debian/Ubuntu package ``rt-tests``) at the same period and priority.

1. The Python loop: by default the real one (controller + plant emulator on python-can's
   ``virtual`` bus in one process, ``ehs_rt.harness.loopback.run_loopback``); with
   ``--bare`` a loop that only sleeps to its absolute deadlines (the clock alone).
2. Right after it, ``cyclictest -t 1 -i PERIOD -p PRIO -l CYCLES -h HIST`` (C, the
   kernel's own wake-up latency on this machine, the same measure as the loop's wake
   lateness: wake-up time minus the absolute deadline). Skipped with a note when
   cyclictest is not installed (``apt-get install rt-tests``).
3. The ratio Python / cyclictest of the wake-lateness p50 and p99.

The loop sleeps with ``clock_nanosleep`` until 100 us before the deadline and spins the
rest, so when the kernel wakes it within the spin its lateness is a fraction of a
microsecond and its p50 is below cyclictest's (which does not spin); ``--bare --spin-us 0``
compares the bare sleeps.

Percentiles are histogram values (upper bin edges: 0.1 us bins for the loop's wake
lateness, 1 us for its other series up to 2 T, 0.5 % wider each beyond; 1 us bins up to
50 T for cyclictest), at most one bin above the exact ones.

Examples::

    ehs-rt bench jitter --duration 20 --json j.json
    sudo ehs-rt bench jitter --duration 20 --rt-priority 80 --json j.json
    ehs-rt bench jitter --bare --spin-us 0 --rt-priority 80 --rt-best-effort
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehs_rt.config import ConfigError
from ehs_rt.timing.clock import (DEFAULT_SPIN_NS, SLEEP_BACKEND, monotonic_ns, next_deadline,
                                  sleep_until_ns)
from ehs_rt.timing.rt import RtOptions, apply_rt, reset_rt, rt_section, rt_state
from ehs_rt.runtime.stats import LoopStats

HELP = "wake lateness and cycle work of the loop vs cyclictest (p50/p99 ratio)"

#: summary keys of one series in the JSON (from Histogram.summary)
_KEYS = (("min", "min_us"), ("mean", "mean_us"), ("p50", "p50_us"), ("p99", "p99_us"),
         ("p999", "p999_us"), ("max", "max_us"))


# --- the Python side ------------------------------------------------------------------------
def bare_loop(duration_s: float, rate_hz: float, rt: RtOptions, spin_ns: int) -> LoopStats:
    """A loop that sleeps to absolute deadlines and records only its wake lateness (and a
    busy time of ~0), with the same RT settings and overrun rule as the real loop."""
    stats = LoopStats(1.0 / rate_hz)
    P = int(round(1e9 / rate_hz))
    n = int(round(duration_s * rate_hz))
    for line in apply_rt(rt):
        print(f"rt: {line}", file=sys.stderr)
    try:
        with rt_section():
            t0 = monotonic_ns() + P
            k = 0
            while k < n:
                deadline = t0 + k * P
                late = sleep_until_ns(deadline, spin_ns)
                t_wake = monotonic_ns()
                stats.record_cycle(late * 1e-3, 0.0, 0.0, 0.0, (monotonic_ns() - t_wake) * 1e-3)
                k_next, missed = next_deadline(t0, P, k, monotonic_ns())
                if missed:
                    stats.record_overrun(k, k / rate_hz, missed)
                k = k_next
    finally:
        reset_rt()
    return stats


def loopback_loop(duration_s: float, rate_hz: float, rt: RtOptions) -> LoopStats:
    """The real loop (controller + emulator on the virtual bus), its LoopStats."""
    try:
        from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
    except ImportError as exc:
        raise ConfigError(f"the loopback loop is not available ({exc}); use --bare") from None
    result = run_loopback(duration_s, LoopbackOptions(rate_hz=rate_hz, rt=rt))
    return result.stats


def python_figures(stats: LoopStats, bare: bool = False) -> dict[str, Any]:
    """The JSON's "python" object: wake lateness at the top level (the measure compared
    with cyclictest), plus the loop's other series and its overrun record."""
    d = stats.as_dict()
    wake = d["wake_late_us"]
    out: dict[str, Any] = {new: wake[old] for old, new in _KEYS}
    out.update(cycles=d["cycles"], overruns=d["overruns"], missed_cycles=d["missed_cycles"],
               longest_miss_run=d["longest_miss_run"], last_overrun_t_s=d["last_overrun_t_s"])
    for name in (("cycle_us",) if bare else ("rx_wait_us", "compute_us", "s2c_us", "cycle_us")):
        s = d[name]
        if s["count"]:
            out[name] = {new: s[old] for old, new in _KEYS}
    return out


# --- cyclictest -----------------------------------------------------------------------------
def cyclictest_command(duration_s: float, rate_hz: float, rt: RtOptions, hist_us: int) -> list[str]:
    """The cyclictest command matching the loop's period, priority, CPU and mlock."""
    cmd = ["cyclictest", "-q", "-t", "1", "-i", str(int(round(1e6 / rate_hz))),
           "-l", str(int(round(duration_s * rate_hz))), "-h", str(hist_us),
           "--default-system"]
    if rt.priority is not None:
        cmd += ["-p", str(rt.priority), "--policy=fifo"]
    else:
        cmd += ["-p", "0", "--policy=other"]
    if rt.cpu is not None:
        cmd += ["-a", str(rt.cpu)]
    if rt.mlock:
        cmd.append("-m")
    return cmd


_ROW = re.compile(r"^(\d+)\s+(\d+)")


def parse_cyclictest(text: str) -> dict[str, Any]:
    """Figures [us] from cyclictest's ``-h`` output (one thread): the histogram rows
    ``LATENCY COUNT`` and the ``# Total/Min/Avg/Max/Histogram Overflows`` lines.

    Percentiles are upper bin edges (latency + 1 us) capped at the max; one that falls
    in the overflow is the max. :raises ValueError: no histogram in ``text``.
    """
    counts: dict[int, int] = {}
    meta: dict[str, int] = {}
    for line in text.splitlines():
        m = _ROW.match(line)
        if m:
            counts[int(m.group(1))] = int(m.group(2))
            continue
        if line.startswith("#") and ":" in line:
            key, _, val = line[1:].partition(":")
            nums = re.findall(r"-?\d+", val)
            if nums:
                meta[key.strip().lower()] = int(nums[0])
    if not counts or "max latencies" not in meta:
        raise ValueError("no cyclictest histogram in the output")
    overflow = meta.get("histogram overflows", 0)
    total = sum(counts.values()) + overflow
    mx = float(meta["max latencies"])
    lat = sorted(counts)

    def pct(q: float) -> float:
        rank = max(1, math.ceil(q / 100.0 * total - 1e-9))
        acc = 0
        for v in lat:
            acc += counts[v]
            if acc >= rank:
                return min(v + 1.0, mx)
        return mx

    return {"min_us": float(meta.get("min latencies", lat[0])),
            "mean_us": float(meta.get("avg latencies", math.nan)),
            "p50_us": pct(50.0), "p99_us": pct(99.0), "p999_us": pct(99.9), "max_us": mx,
            "cycles": total, "overflow": overflow, "overruns": None,
            "histogram": {str(v): counts[v] for v in lat if counts[v]}}


def run_cyclictest(duration_s: float, rate_hz: float, rt: RtOptions) -> tuple[dict | None, str]:
    """(figures, note): None with the reason when cyclictest is missing or fails."""
    if shutil.which("cyclictest") is None:
        return None, "cyclictest not installed (Debian/Ubuntu: apt-get install rt-tests)"
    hist_us = int(max(50 * 1e6 / rate_hz, 5000))  # the loop's histograms reach 50 T too
    cmd = cyclictest_command(duration_s, rate_hz, rt, hist_us)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              timeout=3 * duration_s + 30)
    except subprocess.TimeoutExpired:
        return None, f"cyclictest timed out: {' '.join(cmd)}"
    if proc.returncode != 0 and rt.priority is not None and rt.best_effort:
        cmd = cyclictest_command(duration_s, rate_hz, RtOptions(cpu=rt.cpu), hist_us)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3 * duration_s + 30)
    if proc.returncode != 0:
        err = (proc.stderr or proc.stdout).strip().splitlines()
        return None, f"cyclictest failed (exit {proc.returncode}): {err[-1] if err else ''}"
    try:
        fig = parse_cyclictest(proc.stdout)
    except ValueError as exc:
        return None, f"cyclictest output not understood: {exc}"
    fig["command"] = " ".join(cmd)
    return fig, ""


# --- report ---------------------------------------------------------------------------------
def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not b > 0:
        return None
    return a / b


def _row(name: str, s: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return "-" if v is None else f"{v:9.1f}"

    return (f"{name:<30}{f(s.get('min_us'))}{f(s.get('p50_us'))}{f(s.get('p99_us'))}"
            f"{f(s.get('p999_us'))}{f(s.get('max_us'))}")


def format_report(report: dict[str, Any]) -> str:
    py = report["python"]
    lines = [f"{'[us]':<30}{'min':>9}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}",
             _row("python wake lateness" + (" (bare)" if report["spin_us"] is not None else ""),
                  py)]
    for name, label in (("rx_wait_us", "python rx wait"), ("compute_us", "python compute"),
                        ("s2c_us", "python SYNC to command"), ("cycle_us", "python cycle busy")):
        if name in py:
            lines.append(_row(label, py[name]))
    ct = report["cyclictest"]
    if ct is not None:
        lines.append(_row("cyclictest latency", ct))
    lines.append(f"python: {py['cycles']} cycles, {py['overruns']} overruns "
                 f"({py['missed_cycles']} deadlines missed, longest run "
                 f"{py['longest_miss_run']})")
    if ct is None:
        lines.append(f"cyclictest: {report['cyclictest_note']}")
    else:
        r50, r99 = report["ratio_p50"], report["ratio_p99"]
        lines.append("ratio python/cyclictest: p50 "
                     + ("-" if r50 is None else f"{r50:.2f}") + ", p99 "
                     + ("-" if r99 is None else f"{r99:.2f}"))
    return "\n".join(lines)


def plot_report(report: dict[str, Any], stats: LoopStats, path: Path) -> Path:
    """Histogram PNG: the loop's wake lateness and cycle busy time, cyclictest's latency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ehs_rt.plotstyle import hist_panel

    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5))
    h = stats.hist["wake_late_us"]
    py = report["python"]
    hist_panel(axes[0], h.edges(), h.counts[: h.nbins], "python wake lateness",
               marks={"p50": py["p50_us"], "p99": py["p99_us"], "max": py["max_us"]},
               log_x=True)
    ct = report["cyclictest"]
    if ct is not None and ct["histogram"]:
        lat = np.array([int(k) for k in ct["histogram"]])
        edges = np.arange(lat.max() + 2, dtype=float)
        counts = np.zeros(lat.max() + 1)
        counts[lat] = list(ct["histogram"].values())
        hist_panel(axes[0], edges, counts, "cyclictest latency", color="tab:orange",
                   marks={"p50": ct["p50_us"], "p99": ct["p99_us"], "max": ct["max_us"]},
                   log_x=True, text_y=0.83)
    axes[0].set_ylabel("cycles per bin")
    axes[0].legend(loc="upper left", fontsize=8)
    title = f"Wake lateness at {report['rate_hz']:g} Hz, {report['rt']['policy']}"
    if report["ratio_p99"] is not None:
        title += f" (python/cyclictest p50 {report['ratio_p50']:.2f}, " \
                 f"p99 {report['ratio_p99']:.2f})"
    axes[0].set_title(title, fontsize=10)
    c = stats.hist["cycle_us"]
    cy = py.get("cycle_us", {})
    hist_panel(axes[1], c.edges(), c.counts[: c.nbins],
               f"python cycle busy ({report['python_loop']})", color="tab:green",
               marks={"p50": cy.get("p50_us"), "p99": cy.get("p99_us"), "max": cy.get("max_us")},
               log_x=True)
    axes[1].axvline(1e6 / report["rate_hz"], color="tab:red", lw=1.0, label="period")
    axes[1].set_ylabel("cycles per bin")
    axes[1].set_xlabel("us")
    axes[1].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def loop_report(stats: LoopStats, rate_hz: float, rt: RtOptions, *, bare: bool = False,
                spin_ns: int | None = None, duration_s: float | None = None,
                cyclictest: dict | None = None, cyclictest_note: str = "") -> dict[str, Any]:
    """The report (the JSON) for a loop's statistics and optional cyclictest figures."""
    py = python_figures(stats, bare)
    return {
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "duration_s": duration_s, "rate_hz": rate_hz,
        "python_loop": "bare clock loop" if bare else "loopback",
        "spin_us": spin_ns / 1000 if bare and spin_ns is not None else None,
        "sleep_backend": SLEEP_BACKEND,
        "rt": {"priority": rt.priority, "cpu": rt.cpu, "mlock": rt.mlock,
               "best_effort": rt.best_effort,
               "policy": "SCHED_FIFO" if rt.priority is not None else "SCHED_OTHER"},
        "python": py, "cyclictest": cyclictest, "cyclictest_note": cyclictest_note or None,
        "ratio_p50": _ratio(py["p50_us"], cyclictest["p50_us"]) if cyclictest else None,
        "ratio_p99": _ratio(py["p99_us"], cyclictest["p99_us"]) if cyclictest else None,
    }


def measure(duration_s: float, rate_hz: float, rt: RtOptions, *, bare: bool = False,
            spin_ns: int = DEFAULT_SPIN_NS, cyclictest: bool = True) -> tuple[dict, LoopStats]:
    """Run the loop, then cyclictest; the report dict (the JSON) and the loop's LoopStats."""
    if bare:
        stats = bare_loop(duration_s, rate_hz, rt, spin_ns)
    else:
        try:
            stats = loopback_loop(duration_s, rate_hz, rt)
        finally:
            reset_rt()  # cyclictest (a child) must not inherit the loop's SCHED_FIFO
    ct, note = (run_cyclictest(duration_s, rate_hz, rt) if cyclictest
                else (None, "not run (--no-cyclictest)"))
    report = loop_report(stats, rate_hz, rt, bare=bare, spin_ns=spin_ns, duration_s=duration_s,
                         cyclictest=ct, cyclictest_note=note)
    report["host"] = {"rt_state_after": rt_state()}
    return report, stats


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench jitter``'s flags; the defaults are theirs)."""

    duration: float = 10.0
    rate: float = 1000.0
    json: str | None = None
    bare: bool = False
    spin_us: float = DEFAULT_SPIN_NS / 1000
    no_cyclictest: bool = False
    plot: str | None = None
    rt: RtOptions = field(default_factory=RtOptions)


def run(opts: Options) -> int:
    if not (opts.duration > 0 and math.isfinite(opts.duration)):
        raise ConfigError(f"--duration {opts.duration} is invalid; valid: > 0 seconds")
    if not 1.0 <= opts.rate <= 20_000.0:
        raise ConfigError(f"--rate {opts.rate} is out of range; valid: 1 .. 20000 Hz")
    if not 0.0 <= opts.spin_us < 1e6 / opts.rate:
        raise ConfigError(f"--spin-us {opts.spin_us} is out of range; valid: 0 .. below the "
                          f"period ({1e6 / opts.rate:g} us)")
    rt = opts.rt
    report, stats = measure(opts.duration, opts.rate, rt, bare=opts.bare,
                            spin_ns=int(opts.spin_us * 1000), cyclictest=not opts.no_cyclictest)
    print(format_report(report))
    if opts.json:
        Path(opts.json).write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {opts.json}")
    if opts.plot:
        print(f"wrote {plot_report(report, stats, Path(opts.plot))}")
    return 0
