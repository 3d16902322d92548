"""Timing-jitter test: the real loop (controller + emulator on the virtual bus) at 1 kHz.

Correctness, not speed (this runs on loaded 2-core CI machines): absolute deadlines do
not drift, an injected stall is counted as an overrun and skipped (no catch-up burst),
the histogram percentiles agree with the raw per-cycle samples, and the statistics are
reported. The jitter report (JSON + histogram PNG) is written under artifacts/jitter/.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ehs_rt.bench.jitter import loop_report, plot_report
from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.runtime.stats import SERIES
from ehs_rt.timing.clock import monotonic_ns
from ehs_rt.timing.rt import RtOptions

DURATION_S = 4.0
RATE_HZ = 1000.0
T = 1.0 / RATE_HZ
STALL_AT = 2500          # cycle index at which the test stalls the loop thread
STALL_S = 0.006          # below the valve's 10 ms command watchdog


@pytest.fixture(scope="module")
def run():
    """One 4 s run with a stall at cycle STALL_AT; also the wall-clock end of every cycle
    relative to its own deadline t0 + k T (the loop's t0), taken by a per-cycle hook."""
    stalled: dict[str, int] = {}
    n_max = int(DURATION_S * RATE_HZ) + 16
    ends = np.zeros(n_max, np.int64)      # monotonic ns at the end of each cycle run
    ks = np.zeros(n_max, np.int64)
    count = [0]

    def on_cycle(loop, _emu) -> None:
        i = count[0]
        ends[i] = monotonic_ns()
        ks[i] = loop.k
        count[0] = i + 1
        if "k" not in stalled and loop.k >= STALL_AT:
            stalled["k"] = loop.k
            until = monotonic_ns() + int(STALL_S * 1e9)
            while monotonic_ns() < until:
                pass

    res = run_loopback(DURATION_S, LoopbackOptions(rate_hz=RATE_HZ, rt=RtOptions(),
                                                   on_cycle=on_cycle))
    n = count[0]
    res.extra["end_offset_s"] = (ends[:n] - res.loop.t0_ns - ks[:n] * int(1e9 * T)) * 1e-9
    res.extra["hook_k"] = ks[:n].copy()
    return res, stalled["k"]


def _exact(xs: np.ndarray, q: float) -> float:
    s = np.sort(xs)
    return float(s[max(1, math.ceil(q / 100.0 * len(s) - 1e-9)) - 1])


@pytest.mark.slow
@pytest.mark.timing
def test_no_drift_cycles_match_elapsed_time(run) -> None:
    res, _ = run
    stats, k = res.stats, res.data["k"]
    n = int(round(DURATION_S * RATE_HZ))
    offset = res.extra["end_offset_s"]  # end of cycle k minus its deadline t0 + k T [s]
    assert np.array_equal(res.extra["hook_k"], k)
    # every deadline was either run or counted as missed
    assert stats.cycles == len(k) == res.result.cycles
    assert stats.cycles + stats.missed_cycles >= n
    # no cycle ran before its deadline, and the typical cycle ends within T of it at the
    # start as at the end of the run: deadlines are absolute, nothing accumulates
    assert offset.min() >= 0.0
    first, last = np.median(offset[:500]), np.median(offset[-500:])
    assert first < T and last < T, (first, last)
    assert abs(last - first) < 0.5 * T, (first, last)
    # cycles = elapsed / T +- 1: the run lasted its N periods (plus the last cycle's work)
    assert abs(res.result.elapsed_s / T - n) <= 1.0 + offset[-1] / T + 1.0


@pytest.mark.slow
def test_overruns_are_counted_and_skipped_without_a_burst(run) -> None:
    res, k_stall = run
    stats, d = res.stats, res.data
    k = d["k"].astype(np.int64)
    gaps = np.diff(k) - 1
    # every overrun is a gap in the cycle indices and the gaps add up to the missed cycles
    trailing = stats.missed_cycles - int(gaps.sum())
    assert trailing >= 0
    assert int((gaps > 0).sum()) == stats.overruns - (1 if trailing else 0)
    if trailing:
        assert stats.last_overrun_cycle == k[-1]
    # the stall: at least 5 deadlines skipped right after it, resumed at a future deadline
    i = int(np.flatnonzero(k == k_stall)[0])
    skipped = int(k[i + 1] - k[i] - 1)
    assert skipped >= int(STALL_S / T) - 1
    assert stats.longest_miss_run >= skipped
    # no catch-up burst: every cycle run had a deadline later than the end of the cycle
    # before it (a burst runs cycles whose deadlines passed while the previous one worked)
    end_prev = k[:-1] * T + (d["wake_late_us"][:-1] + d["cycle_us"][:-1]) * 1e-6
    assert np.all(k[1:] * T > end_prev), np.flatnonzero(k[1:] * T <= end_prev)[:5]


@pytest.mark.slow
def test_histogram_percentiles_agree_with_the_raw_samples(run) -> None:
    res, _ = run
    stats, d = res.stats, res.data
    for name in SERIES:
        h = stats.hist[name]
        raw = d[name]
        assert h.count == len(raw)
        assert h.max == pytest.approx(raw.max()) and h.min == pytest.approx(raw.min())
        for q in (50.0, 99.0, 99.9):
            exact = _exact(raw, q)
            got = h.percentile(q)
            i = h.bin_of(exact)
            upper = h.bin_edges[i + 1] if i < h.nbins else h.max
            assert exact - 1e-9 <= got <= upper + 1e-9, (name, q, got, exact)


@pytest.mark.slow
def test_stats_are_reported_and_the_report_is_written(run, artifacts_dir) -> None:
    res, _ = run
    stats = res.stats
    line = stats.summary_line()
    assert f"cycles {stats.cycles}" in line and f"overruns {stats.overruns}" in line
    d = json.loads(json.dumps(stats.as_dict(), allow_nan=False))
    assert d["overruns"] == res.summary["overruns"] == stats.overruns >= 1
    report = loop_report(stats, RATE_HZ, RtOptions(), duration_s=DURATION_S,
                         cyclictest_note="not run in the test (see ehs-rt bench jitter)")
    report["summary_line"] = line
    report["loop_summary"] = {k: v for k, v in res.summary.items()
                              if isinstance(v, (int, float, str, type(None)))}
    out = artifacts_dir / "jitter"
    out.mkdir(parents=True, exist_ok=True)
    (out / "jitter.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    png = plot_report(report, stats, out / "jitter.png")
    assert png.stat().st_size > 10_000
    assert json.loads((out / "jitter.json").read_text())["python"]["cycles"] == stats.cycles


# --- ehs-rt bench jitter: parsing, cyclictest command, bad input ---------------------------
CT_OUTPUT = """# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000000
000002 000050
000003 000040
000004 000009
000005 000000
# Total: 000000099
# Min Latencies: 00002
# Avg Latencies: 00004
# Max Latencies: 00250
# Histogram Overflows: 00001
# Histogram Overflow at cycle number:
# Thread 0: 00042
"""


def test_parse_cyclictest_histogram() -> None:
    from ehs_rt.bench.jitter import parse_cyclictest

    f = parse_cyclictest(CT_OUTPUT)
    assert f["cycles"] == 100 and f["overflow"] == 1
    assert (f["min_us"], f["mean_us"], f["max_us"]) == (2.0, 4.0, 250.0)
    assert f["p50_us"] == 3.0            # rank 50 in the 2 us bin: upper edge 3 us
    assert f["p99_us"] == 5.0            # rank 99 in the 4 us bin
    assert f["p999_us"] == 250.0         # rank 100 is the overflow: the max
    assert f["histogram"] == {"2": 50, "3": 40, "4": 9}
    with pytest.raises(ValueError, match="no cyclictest histogram"):
        parse_cyclictest("cyclictest: unrecognized option\n")


def test_cyclictest_runs_with_the_loops_period_and_priority(tmp_path, monkeypatch) -> None:
    """A stand-in cyclictest on PATH records its arguments and prints a histogram."""
    from ehs_rt.bench.jitter import run_cyclictest

    args_file = tmp_path / "args"
    fake = tmp_path / "cyclictest"
    fake.write_text(f"#!/bin/sh\necho \"$@\" > {args_file}\ncat <<'EOT'\n{CT_OUTPUT}EOT\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}:/usr/bin:/bin")
    fig, note = run_cyclictest(2.0, 500.0, RtOptions(priority=80, cpu=1, mlock=True))
    assert note == "" and fig is not None and fig["p99_us"] == 5.0
    args = args_file.read_text().split()
    assert args[args.index("-i") + 1] == "2000"        # 500 Hz -> 2000 us
    assert args[args.index("-l") + 1] == "1000"        # 2 s at 500 Hz
    assert args[args.index("-p") + 1] == "80" and "--policy=fifo" in args
    assert args[args.index("-a") + 1] == "1" and "-m" in args
    assert int(args[args.index("-h") + 1]) >= 50 * 2000
    fig, note = run_cyclictest(1.0, 1000.0, RtOptions())
    assert "--policy=other" in args_file.read_text()
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    fig, note = run_cyclictest(1.0, 1000.0, RtOptions())
    assert fig is None and "apt-get install rt-tests" in note


def test_bench_jitter_bare_json(tmp_path, capsys) -> None:
    from ehs_rt.cli import main

    out = tmp_path / "j.json"
    assert main(["bench", "jitter", "--bare", "--duration", "0.5", "--no-cyclictest",
                 "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    py = d["python"]
    assert {"p50_us", "p99_us", "p999_us", "max_us", "overruns"} <= set(py)
    assert py["cycles"] + py["missed_cycles"] >= 500
    assert d["cyclictest"] is None and d["ratio_p50"] is None and d["ratio_p99"] is None
    assert "ratio" not in capsys.readouterr().out.splitlines()[-2]


@pytest.mark.parametrize(("argv", "message"), [
    (["--duration", "0"], "--duration 0.0 is invalid; valid: > 0 seconds"),
    (["--rate", "50000"], "--rate 50000.0 is out of range; valid: 1 .. 20000 Hz"),
    (["--spin-us", "2000"], "--spin-us 2000.0 is out of range"),
    (["--rt-priority", "0"], "--rt-priority 0 is out of range; valid: >= 1 and <= 99"),
])
def test_bench_jitter_bad_input_exits_2(capsys, argv, message) -> None:
    from ehs_rt.cli import main

    assert main(["bench", "jitter", "--bare", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ehs-rt bench: error: ") and message in err
