"""Figures after a fault and the paper's figures: what a reader sees.

``ehs-rt plot``: the reference has a gap where the loop was not ACTIVE (no fall to 0),
each e1 panel's legend gives the RMS of exactly the samples it draws (and its y range
holds them all), stalls are shaded and the fault label names the stall it follows.
``reproduce``: errors in um, legends outside the axes, the tracking figures' inset.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import ehs_rt.cli.plot as plot_cli
import ehs_rt.sim.plots as sim_plots


@pytest.fixture
def figures(monkeypatch):
    """Keep each figure (by file name) instead of closing it."""
    kept: dict[str, object] = {}

    def save(fig, path):
        kept[path.name] = fig
        return path

    monkeypatch.setattr(plot_cli, "_save", save)
    monkeypatch.setattr(sim_plots, "_save", save)
    yield kept
    import matplotlib.pyplot as plt

    plt.close("all")


def _faulted_recording(n: int = 6000) -> dict[str, np.ndarray]:
    """ACTIVE from 0.05 s, a 22 ms stall at 4.0 s then FAULT (x1d recorded as 0)."""
    t = np.arange(n) * 1e-3
    k = np.arange(n, dtype=float)
    k[4001:] += 21  # 21 deadlines skipped after the cycle at t = 4.0 s
    t = k * 1e-3
    state = np.where(t < 0.05, 1.0, 2.0)
    state[t > 4.0] = 3.0
    x1 = 0.5 * np.sin(0.5 * t)
    e = 3e-6 * np.sin(7 * t) + np.where(t < 0.3, 2e-5, 0.0)
    x1d = np.where(state == 2, x1 - e, 0.0)
    zeros = np.zeros(n)
    return {"t": t, "k": k, "state": state, "fault": np.where(state == 3, 5.0, 0.0),
            "x1d": x1d, "y": x1, "x1": x1, "e1": x1 - x1d, "u": zeros,
            "wake_late_us": zeros + 5.0, "s2c_us": zeros + 100.0}


def test_reference_has_gaps_where_the_loop_was_not_active(tmp_path, figures):
    d = _faulted_recording()
    plot_cli.plot_recording(d, tmp_path)
    ax = figures["tracking.png"].axes[0]
    ref = next(line for line in ax.get_lines() if "reference" in line.get_label())
    y = np.asarray(ref.get_ydata(), float)
    assert np.all(np.isnan(y[d["state"] != 2])) and np.all(np.isfinite(y[d["state"] == 2]))


def test_each_e1_legend_is_the_rms_of_what_its_panel_draws(tmp_path, figures):
    d = _faulted_recording()
    plot_cli.plot_recording(d, tmp_path)
    axes = figures["e1.png"].axes
    assert len(axes) == 2  # the whole run, and from 3 s of closed loop on
    t_active0 = d["t"][d["state"] == 2][0]
    for ax, t_from in zip(axes, (0.0, t_active0 + 3.0)):
        for line in ax.get_lines():
            y = np.asarray(line.get_ydata(), float) * 1e-6
            x = np.asarray(line.get_xdata(), float)
            assert x[0] >= t_from - 1e-9
            shown = y[np.isfinite(y)]
            rms = float(re.search(r"RMS ([0-9.e+-]+) um", line.get_label()).group(1))
            assert rms == pytest.approx(np.sqrt(np.mean(shown ** 2)) * 1e6, rel=1e-2)
            lo, hi = ax.get_ylim()
            assert lo <= shown.min() * 1e6 and shown.max() * 1e6 <= hi  # nothing clipped
    # the late panel leaves out the start-up transient and the fault
    late_rms = float(re.search(r"RMS ([0-9.e+-]+) um", axes[1].get_lines()[0].get_label()).group(1))
    whole_rms = float(re.search(r"RMS ([0-9.e+-]+) um", axes[0].get_lines()[0].get_label()).group(1))
    assert late_rms < whole_rms


def test_stalls_are_shaded_and_the_fault_names_the_stall(tmp_path, figures):
    d = _faulted_recording()
    plot_cli.plot_recording(d, tmp_path)
    ax = figures["state.png"].axes[0]
    labels = [txt.get_text() for txt in ax.texts]
    assert any(lbl.startswith("VALVE_FAULT\nafter a 22.") for lbl in labels), labels
    spans = [p for p in figures["e1.png"].axes[0].patches if p.get_facecolor()[0] > 0.7]
    assert spans  # the stall, red
    # the run's own table wins over the estimate
    plot_cli.plot_recording(d, tmp_path, stalls=[{"t_s": 4.0, "length_ms": 30.0, "skipped": 21}])
    labels = [txt.get_text() for txt in figures["state.png"].axes[0].texts]
    assert any("after a 30.0 ms stall" in lbl for lbl in labels), labels


def _outside(fig, ax) -> bool:
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    return legend.x0 >= ax.get_window_extent().x1


@pytest.fixture(scope="module")
def runs():
    from ehs_rt.sim.run import simulate

    return [simulate(name, case=2, duration=3.0) for name in ("cfvftc-adc", "cftc")]


def test_reproduce_figures_in_um_with_legends_clear_of_the_curves(tmp_path, figures, runs):
    sim_plots.plot_e1_comparison(runs, tmp_path / "e1.png")
    fig = figures["e1.png"]
    ax = fig.axes[0]
    assert ax.get_ylabel() == "e1 [um]" and _outside(fig, ax)
    e_um = np.asarray(ax.get_lines()[0].get_ydata())
    assert np.allclose(e_um, runs[0].e1 * 1e6)
    assert "um)" in ax.get_legend().get_texts()[0].get_text()
    sim_plots.plot_signals(runs[0], [("x2", "true"), ("x2_hat", "AESO x2^")], "x2 [m/s]",
                           "x2", tmp_path / "x2.png")
    assert _outside(figures["x2.png"], figures["x2.png"].axes[0])


def test_the_tracking_figure_has_an_inset_at_the_peak_outside_the_curves(tmp_path, figures,
                                                                       runs):
    res = runs[0]
    sim_plots.plot_tracking(res, tmp_path / "tracking.png")
    fig = figures["tracking.png"]
    ax = fig.axes[0]
    (inset,) = ax.child_axes
    assert _outside(fig, ax)
    x0, x1 = inset.get_xlim()
    assert x1 - x0 == pytest.approx(0.01)
    t_peak = 0.5 * (x0 + x1)
    sel = (res.t >= x0) & (res.t <= x1)
    # the inset shows both curves in um about the peak, true minus desired = e1
    desired, true = (np.asarray(line.get_ydata()) for line in inset.get_lines()[:2])
    assert np.allclose(true - desired, res.e1[sel] * 1e6)
    fig.canvas.draw()
    assert inset.get_window_extent().x0 >= ax.get_window_extent().x1  # covers no curve
    assert abs(res.x1d[sel]).max() == pytest.approx(abs(res.x1d[res.t >= 1.0]).max())
    assert 1.0 <= t_peak <= res.t[-1]
