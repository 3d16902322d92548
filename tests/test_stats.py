"""Loop statistics: histogram percentiles vs the raw samples, overrun runs, no allocation."""

from __future__ import annotations

import json
import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ehs_rt.runtime.stats import SERIES, LoopStats
from ehs_rt.timing.histogram import Histogram, bin_edges


def exact_percentile(xs: np.ndarray, q: float) -> float:
    """The sample of rank ceil(q/100 n) (1 = smallest), the histogram's definition."""
    s = np.sort(xs)
    rank = max(1, math.ceil(q / 100.0 * len(s) - 1e-9))
    return float(s[rank - 1])


def assert_within_one_bin(h: Histogram, xs: np.ndarray, q: float) -> None:
    exact = exact_percentile(xs, q)
    got = h.percentile(q)
    assert got >= exact - 1e-9, (q, got, exact)
    i = h.bin_of(exact)
    upper = h.bin_edges[i + 1] if i < h.nbins else h.max
    assert got <= upper + 1e-9, (q, got, exact, upper)


samples = st.lists(st.floats(min_value=0.0, max_value=3e4, allow_nan=False), min_size=1,
                   max_size=400)


@settings(max_examples=150, deadline=None)
@given(samples, st.sampled_from([(20_000.0, 1.0, None), (5_000.0, 0.1, 200.0),
                                 (50_000.0, 1.0, 2000.0)]))
@example([2.0, 1.9], (5_000.0, 0.1, 200.0))  # 1.9 * 10 = 18.999...: the edges decide
def test_percentiles_within_one_bin_of_the_exact_ones(xs, layout) -> None:
    hi, b, lin = layout
    h = Histogram(hi, b, lin)
    for x in xs:
        h.add(x)
    arr = np.array(xs)
    assert h.count == len(xs)
    assert h.min == pytest.approx(arr.min()) and h.max == pytest.approx(arr.max())
    assert h.mean == pytest.approx(arr.mean(), rel=1e-9, abs=1e-9)
    for q in (0.0, 1.0, 50.0, 90.0, 99.0, 99.9, 100.0):
        assert_within_one_bin(h, arr, q)
    assert h.overflow == int(np.sum(arr >= h.hi_us))


def test_add_and_add_many_fill_the_same_bins() -> None:
    rng = np.random.default_rng(7)
    xs = np.r_[rng.lognormal(2.0, 2.0, 20_000), [0.0, 199.99999, 200.0, 1e9, -3.0]]
    a, b = Histogram(5_000.0, 0.1, 200.0), Histogram(5_000.0, 0.1, 200.0)
    for x in xs:
        a.add(float(x))
    b.add_many(xs)
    assert np.array_equal(a.counts, b.counts)
    assert a.count == b.count == xs.size


@pytest.mark.parametrize("layout", [(50_000.0, 1.0, 2000.0), (5_000.0, 0.1, 200.0)])
def test_every_sample_lands_in_the_bin_whose_edges_hold_it(layout) -> None:
    h = Histogram(*layout)
    e = h.bin_edges
    rng = np.random.default_rng(3)
    inner = e[1:h.nbins - 1]
    for x in np.r_[rng.uniform(0, 0.98 * h.hi_us, 2000), inner, np.nextafter(inner, 0)]:
        h.reset()
        h.add(float(x))
        i = int(np.flatnonzero(h.counts)[0])
        assert e[i] <= x < e[i + 1], (x, i, e[i], e[i + 1])


def test_bin_layout_linear_then_geometric() -> None:
    e = bin_edges(50_000.0, 1.0, 2000.0, rel=0.005)
    assert np.allclose(np.diff(e[:2001]), 1.0)
    ratios = e[2002:] / e[2001:-1]
    assert np.allclose(ratios, 1.005)
    assert e[-1] >= 50_000.0 and len(e) < 3000


def test_overflow_percentile_is_the_exact_max_and_negative_goes_to_bin_0() -> None:
    h = Histogram(100.0, 1.0)
    for x in [1.5] * 10 + [5e6] * 2:
        h.add(x)
    h.add(-4.0)
    assert h.overflow == 2 and h.counts[0] == 1
    assert h.percentile(100.0) == 5e6
    assert h.percentile(50.0) == 2.0
    assert h.min == -4.0


def test_nan_is_counted_but_kept_out_of_min_max_mean() -> None:
    h = Histogram()
    h.add(float("nan"))
    h.add(10.0)
    assert h.count == 2 and h.nan_count == 1 and h.overflow == 1
    assert h.mean == 10.0 and h.max == 10.0
    s = Histogram().summary()
    assert s["p50"] is None and s["count"] == 0


def test_loopstats_records_all_five_series_in_their_order() -> None:
    st_ = LoopStats(1e-3)
    rng = np.random.default_rng(1)
    raw = {name: rng.exponential(scale, 5000) for name, scale in
           zip(SERIES, (2.0, 250.0, 40.0, 290.0, 320.0))}
    for i in range(5000):
        st_.record_cycle(*(float(raw[n][i]) for n in SERIES))
    assert st_.cycles == 5000
    d = st_.as_dict()
    for name in SERIES:
        h = st_.hist[name]
        assert h.count == 5000
        assert d[name]["max"] == pytest.approx(raw[name].max())
        for q in (50.0, 99.0, 99.9):
            assert_within_one_bin(h, raw[name], q)
    # the wake-lateness series resolves 0.1 us, the others 1 us
    assert st_.hist["wake_late_us"].bin_us == 0.1 and st_.hist["cycle_us"].bin_us == 1.0


def test_overrun_record_counts_runs_of_consecutive_misses() -> None:
    s = LoopStats(1e-3)
    s.record_overrun(10, 0.010, 2)    # cycles 11, 12 skipped; next cycle is 13
    s.record_overrun(13, 0.013, 1)    # contiguous: run 3
    s.record_overrun(20, 0.020, 1)    # a new run
    assert s.overruns == 3 and s.missed_cycles == 4
    assert s.longest_miss_run == 3 and s.current_miss_run == 1
    assert s.last_overrun_cycle == 20 and s.last_overrun_t_s == pytest.approx(0.020)
    d = s.as_dict()
    assert (d["overruns"], d["missed_cycles"], d["longest_miss_run"]) == (3, 4, 3)
    assert d["last_overrun_t_s"] == pytest.approx(0.020)


def test_as_dict_is_strict_json_and_summary_line_is_one_line() -> None:
    s = LoopStats(1e-3)
    assert json.loads(json.dumps(s.as_dict(), allow_nan=False))["cycles"] == 0
    for i in range(100):
        s.record_cycle(0.3, 200.0, 30.0 + i % 7, 250.0, 300.0)
    s.record_overrun(50, 0.05, 1)
    text = json.dumps(s.as_dict(), allow_nan=False)
    assert json.loads(text)["compute_us"]["p50"] == 34.0
    line = s.summary_line()
    assert "\n" not in line and "cycles 100" in line and "overruns 1 (+1" in line
    assert "overruns 1 (+0" in s.summary_line()  # "+N" is new since the previous line


def test_reset_forgets_everything() -> None:
    s = LoopStats(1e-3)
    s.record_cycle(1, 2, 3, 4, 5)
    s.record_overrun(1, 0.001, 3)
    s.reset()
    assert s.cycles == 0 and s.overruns == 0 and s.longest_miss_run == 0
    assert s.as_dict()["cycle_us"]["max"] is None


def test_record_cycle_allocates_nothing() -> None:
    s = LoopStats(1e-3)
    s.record_cycle(0.5, 200.0, 30.0, 250.0, 300.0)  # compile / warm up
    vals = [(0.1 * i, 200.0 + i, 30.0, 250.0, 300.0 + i) for i in range(64)]
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for _ in range(200):
            for v in vals:
                s.record_cycle(*v)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(d.size_diff for d in after.compare_to(before, "filename") if d.size_diff > 0)
    assert grown < 4096, f"record_cycle grew memory by {grown} bytes"
    assert s.cycles == 1 + 200 * 64


def test_a_late_wake_widens_the_gap_of_the_overrun_before_it():
    """A wake-up periods late after an overrun's skip is the same gap in the cycle
    indices (one overrun event); after a cycle that ran on time it is a new one."""
    ls = LoopStats(1e-3)
    ls.record_overrun(10, 0.010, 2)              # 11, 12 missed; the loop resumes at 13
    assert not ls.record_late_wake(13, 0.013, 3)  # 13 woke 3 periods late: runs as 16
    assert (ls.overruns, ls.missed_cycles, ls.longest_miss_run) == (1, 5, 5)
    assert ls.last_overrun_cycle == 10
    assert ls.record_late_wake(20, 0.020, 1)     # 16..19 ran, 20 late: runs as 21
    assert (ls.overruns, ls.missed_cycles, ls.longest_miss_run) == (2, 6, 5)
    assert ls.last_overrun_cycle == 19 and ls.current_miss_run == 1
