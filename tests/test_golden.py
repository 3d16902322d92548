"""Golden figures: every RMS figure of the README's tables, recomputed and held as
tests/golden.py pins it (a smooth run to 1e-7 relative, a limit cycle by its swing,
saturated fraction and RMS band), so a change to an equation, a gain or the plant shows up
here first, on any CPU; each one present in the README as it is printed there (three
significant digits), and the ranking the tables show."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from golden import FIGURES, LimitCycle, Smooth, recompute

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


@pytest.mark.parametrize("name", list(FIGURES))
def test_golden_figure(name):
    FIGURES[name].check(recompute(name), name)


#: the golden figures the README prints (the rest are docs/control.md's)
IN_README = [n for n in FIGURES if not (n.startswith("valve") and "latency" in n)
             or n.endswith(("latency 0.0", "latency 0.4", "latency 1.0"))]


@pytest.mark.parametrize("name", IN_README)
def test_readme_prints_the_golden_figure(name):
    printed = f"{FIGURES[name].rms:.2e}"
    assert re.search(re.escape(printed) + r"(?![0-9])", README), (name, printed)


@pytest.mark.parametrize("case", [1, 2])
def test_the_papers_gains_limit_cycle_worse_with_latency_and_the_shipped_stay_smooth(case):
    """The latency table's shape, which holds whatever the CPU: the paper's gains
    limit-cycle from 0.2 ms on, worse with every step of latency, over 2x the shipped
    design's RMS, which stays smooth to 0.7 ms; the static-valve design limit-cycles on
    the real valve, the valve-aware design does not."""
    latencies = ("0.2", "0.4", "0.6", "0.7")
    paper = [FIGURES[f"ideal case{case} latency {d} paper"] for d in latencies]
    shipped = [FIGURES[f"ideal case{case} latency {d} shipped"] for d in latencies]
    assert all(isinstance(f, LimitCycle) for f in paper)
    assert all(isinstance(f, Smooth) for f in shipped)
    rms = [recompute(f"ideal case{case} latency {d} paper")["rms"] for d in latencies]
    assert rms == sorted(rms), rms
    assert min(rms) > 2 * max(f.rms for f in shipped)
    assert isinstance(FIGURES[f"valve case{case} static design"], LimitCycle)
    assert isinstance(FIGURES[f"valve case{case} latency 0.4"], Smooth)
