"""``ehs-rt plot``: a recording (``--record`` of ``ehs-rt run`` / ``demo``) into PNG figures.

Figures (each only when its columns are in the recording; the rest are listed as skipped):

==================  ===========================================================  ===================
file                content                                                      columns
==================  ===========================================================  ===================
tracking.png        reference x1d, measured y and (emulator) true x1 [mm]        t, x1d, y | x1
e1.png              tracking error y - x1d and x1 - x1d [um], RMS after 3 s      t, x1d, y | e1, x1
estimates.png       x2_hat, xe1_hat, x3_hat (vs measured x3), xe2_hat            t, *_hat
u.png               valve command u [V], +-10 V limits, reported spool position  t, u | spool_pct
timing.png          histograms of wake lateness, rx wait, compute, s2c, cycle    *_us
state.png           supervisor state, latched fault and overruns on the time axis  t, state | fault
==================  ===========================================================  ===================

Examples::

    ehs-rt run -i socketcan -c vcan0 --duration 20 --record run.npz
    ehs-rt plot run.npz                  # PNGs into run_plots/
    ehs-rt plot run.csv --out figs/      # CSV recordings work the same
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ehs_rt.runtime.recorder import Recorder, RecordingError

#: timing series of a recording, in plotting order, with their labels
TIMING = (("wake_late_us", "wake lateness"), ("rx_wait_us", "rx wait (SYNC to samples)"),
          ("compute_us", "compute (samples to command)"), ("s2c_us", "SYNC to command"),
          ("cycle_us", "cycle busy time"))
U_MAX_V = 10.0


def _names(enum_path: str, fallback: dict[int, str]) -> dict[int, str]:
    """Value -> name of the supervisor's State / Fault enums (fallback if unavailable)."""
    try:
        from ehs_rt.runtime import supervisor
        return {int(m): m.name for m in getattr(supervisor, enum_path)}
    except (ImportError, AttributeError):
        return fallback


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _active_mask(d: Mapping[str, np.ndarray]) -> np.ndarray:
    """Cycles in closed loop (state ACTIVE), or all cycles when the state is not recorded."""
    n = len(d["t"])
    if "state" not in d:
        return np.ones(n, bool)
    active = {v for v, name in _names("State", {2: "ACTIVE"}).items() if name == "ACTIVE"}
    return np.isin(d["state"], list(active))


def _shade_active(ax, d: Mapping[str, np.ndarray]) -> None:
    """Grey background where the loop was not ACTIVE (INIT, READY, FAULT)."""
    if "state" not in d or len(d["t"]) < 2:
        return
    t = d["t"]
    inactive = ~_active_mask(d)
    if not inactive.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, inactive.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", lw=0, zorder=0)


def _rms_after(t: np.ndarray, e: np.ndarray, mask: np.ndarray, t_from: float) -> float:
    sel = mask & np.isfinite(e)
    if sel.any():
        t_active0 = t[sel][0]
        sel &= t >= t_active0 + t_from
    return float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else float("nan")


def _rms_label(t: np.ndarray, e: np.ndarray, mask: np.ndarray) -> str:
    """'RMS after 3 s: 4.3 um' (in closed loop), or the whole run's RMS if shorter."""
    rms = _rms_after(t, e, mask, 3.0)
    if np.isfinite(rms):
        return f"RMS after 3 s: {rms * 1e6:.3g} um"
    rms = _rms_after(t, e, mask, 0.0)
    return f"RMS: {rms * 1e6:.3g} um" if np.isfinite(rms) else "no closed-loop samples"


def _fig_tracking(plt, d, out: Path) -> Path:
    t = d["t"]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    _shade_active(ax, d)
    ax.plot(t, d["x1d"] * 1e3, color="k", lw=1.2, label="reference $x_{1d}$")
    ax.plot(t, d["y"] * 1e3, color="tab:blue", lw=1.0, alpha=0.8, label="measured $y$ (LVDT)")
    if "x1" in d:
        ax.plot(t, d["x1"] * 1e3, color="tab:orange", lw=1.0, ls="--",
                label="true $x_1$ (emulator)")
    ax.set(xlabel="t [s]", ylabel="position [mm]",
           title="Position tracking (grey: not in closed loop)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return _save(fig, out / "tracking.png")


def _fig_e1(plt, d, out: Path) -> Path:
    t = d["t"]
    mask = _active_mask(d)
    e_meas = d["e1"] if "e1" in d else d["y"] - d["x1d"]
    e_meas = np.where(mask, e_meas, np.nan)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    _shade_active(ax, d)
    ax.plot(t, e_meas * 1e6, color="tab:blue", lw=0.8,
            label=f"$y - x_{{1d}}$ ({_rms_label(t, e_meas, mask)})")
    if "x1" in d:
        e_true = np.where(mask, d["x1"] - d["x1d"], np.nan)
        ax.plot(t, e_true * 1e6, color="tab:orange", lw=0.8,
                label=f"$x_1 - x_{{1d}}$ true ({_rms_label(t, e_true, mask)})")
    finite = e_meas[np.isfinite(e_meas)]
    if finite.size:  # zoom past the start-up transient: 99.5 % of the samples in view
        lim = float(np.percentile(np.abs(finite), 99.5)) * 1e6 * 1.3
        if lim > 0:
            ax.set_ylim(-lim, lim)
    ax.set(xlabel="t [s]", ylabel="$e_1$ [um]", title="Tracking error (closed loop only)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    return _save(fig, out / "e1.png")


def _fig_estimates(plt, d, out: Path) -> Path:
    t = d["t"]
    panels = [("x2_hat", "x2", r"$\hat{x}_2$ velocity [mm/s]", 1e3),
              ("xe1_hat", "d1", r"$\hat{x}_{e1}$ [m/s$^2$]", 1.0),
              ("x3_hat", "x3", r"$\hat{x}_3$ [m/s$^2$]", 1.0),
              ("xe2_hat", "d2", r"$\hat{x}_{e2}$ [m/s$^3$]", 1.0)]
    panels = [p for p in panels if p[0] in d]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.2 * len(panels) + 0.6),
                             sharex=True, squeeze=False)
    for ax, (est, ref, label, scale) in zip(axes[:, 0], panels):
        _shade_active(ax, d)
        if ref in d:
            name = {"x3": "measured $x_3$"}.get(ref, f"true ${ref[0]}_{ref[1:]}$")
            ax.plot(t, d[ref] * scale, color="0.4", lw=0.8, label=name)
        ax.plot(t, d[est] * scale, color="tab:blue", lw=0.9, label="estimate")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title("Observer estimates")
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, out / "estimates.png")


def _fig_u(plt, d, out: Path) -> Path:
    t = d["t"]
    fig, ax = plt.subplots(figsize=(10, 4))
    _shade_active(ax, d)
    ax.plot(t, d["u"], color="tab:green", lw=0.8, label="u (command)")
    if "spool_pct" in d:  # Valve_Status at 100 Hz: held between reports
        ax.step(t, d["spool_pct"] * U_MAX_V / 100.0, where="post", color="tab:purple",
                lw=0.8, label="spool (Valve_Status)")
        ax.legend(loc="upper right")
    for s in (-U_MAX_V, U_MAX_V):
        ax.axhline(s, color="tab:red", ls="--", lw=0.8)
    sat = np.mean(np.abs(d["u"]) >= U_MAX_V * 0.999) * 100
    ax.set(xlabel="t [s]", ylabel="u, spool [V]",
           title=f"Valve command (saturated {sat:.2f} % of cycles)")
    ax.grid(alpha=0.3)
    return _save(fig, out / "u.png")


def _bins(values: np.ndarray, log: bool, n: int = 120) -> np.ndarray:
    hi = max(float(np.max(values)), 1e-3) * 1.02
    if log:
        lo = min(max(float(np.min(values)), 0.05), hi / 10)
        return np.geomspace(lo, hi, n)
    lo = float(np.min(values))
    return np.linspace(lo - 1e-9, hi, n)


def rebin_log(edges: np.ndarray, counts: np.ndarray, per_decade: int = 25,
              lo: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Fine bins merged into display bins at least 1/per_decade of a decade wide (for a
    log axis); a source bin is never split, so no display bin is empty by construction."""
    edges = np.asarray(edges, float)
    counts = np.asarray(counts, float)
    nz = np.flatnonzero(counts > 0)
    if nz.size == 0:
        return np.array([lo, lo * 10]), np.zeros(1)
    a, b = int(nz[0]), int(nz[-1]) + 1
    left = np.maximum(edges[a:b], lo)
    group = np.floor(np.log10(left / lo) * per_decade).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(group) != 0])
    out_edges = np.r_[left[starts], max(edges[b], left[-1] * 1.0001)]
    if out_edges[0] >= out_edges[1]:
        out_edges[0] = out_edges[1] / 2
    return out_edges, np.add.reduceat(counts[a:b], starts)


def hist_panel(ax, edges: np.ndarray, counts: np.ndarray, label: str, color: str = "tab:blue",
               marks: Mapping[str, float | None] | None = None, log_x: bool | None = None,
               text_y: float = 0.95) -> None:
    """One latency histogram: counts per bin (log counts), percentile marks [us] as dotted
    lines and a text box. ``log_x`` None: log when the tail is long (max > 20 p50); a log
    axis shows the counts summed into 25 bins a decade."""
    from matplotlib.ticker import FuncFormatter

    edges = np.asarray(edges, float)
    counts = np.asarray(counts, float)
    marks = {k: v for k, v in (marks or {}).items() if v is not None and np.isfinite(v)}
    nz = np.flatnonzero(counts > 0)
    if log_x is None and nz.size:
        p50 = marks.get("p50", edges[nz[0] + 1])
        log_x = bool(edges[nz[-1] + 1] > 20 * max(p50, 1e-3))
    if log_x:
        edges, counts = rebin_log(edges, counts)
        nz = np.flatnonzero(counts > 0)
    if nz.size:
        first, last = int(nz[0]), int(nz[-1]) + 1
        ax.stairs(counts[first:last], edges[first:last + 1], color=color, label=label,
                  lw=1.2, baseline=0.5)
        lo, hi = ax.get_ylim() if ax.has_data() and ax.get_yscale() == "log" else (0.5, 1.0)
        ax.set_ylim(0.5, max(hi, float(counts.max()) * 2.0))
    for v in marks.values():
        if v > 0 or not log_x:
            ax.axvline(v, color=color, ls=":", lw=0.9, alpha=0.9)
    if marks:
        txt = "  ".join(f"{k} {v:.3g}" for k, v in marks.items()) + " us"
        ax.text(0.99, text_y, txt, transform=ax.transAxes, ha="right", va="top", fontsize=8,
                color=color, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    if log_x:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")


def _fig_timing(plt, d, out: Path, period_us: float | None) -> Path:
    present = [(c, lab) for c, lab in TIMING if c in d]
    fig, axes = plt.subplots(len(present), 1, figsize=(9, 1.9 * len(present) + 0.8),
                             squeeze=False)
    for ax, (col, label) in zip(axes[:, 0], present):
        v = d[col][np.isfinite(d[col])]
        if v.size == 0:
            ax.set_title(f"{label}: no samples", fontsize=9)
            continue
        p50, p99, p999 = np.percentile(v, [50, 99, 99.9])
        log_x = bool(v.max() > 20 * max(p50, 1e-3))
        edges = _bins(v, log_x)
        counts, _ = np.histogram(np.clip(v, edges[0], edges[-1]), bins=edges)
        hist_panel(ax, edges, counts, label, log_x=log_x,
                   marks={"p50": p50, "p99": p99, "p99.9": p999, "max": float(v.max())})
        if period_us and col in ("cycle_us", "s2c_us") and v.max() > 0.5 * period_us:
            ax.axvline(period_us, color="tab:red", lw=1.0, label=f"period {period_us:g} us")
        ax.set_ylabel("cycles")
        ax.legend(loc="upper left", fontsize=8)
    axes[0, 0].set_title(f"Loop timing ({len(d['t'])} cycles)")
    axes[-1, 0].set_xlabel("us")
    return _save(fig, out / "timing.png")


def _fig_state(plt, d, out: Path) -> Path:
    t = d["t"]
    states = _names("State", {0: "INIT", 1: "READY", 2: "ACTIVE", 3: "FAULT"})
    faults = _names("Fault", {0: "NONE"})
    has_over = "overruns" in d or "rejects" in d
    fig, axes = plt.subplots(2 if has_over else 1, 1, figsize=(10, 4.5 if has_over else 3),
                             sharex=True, squeeze=False)
    ax = axes[0, 0]
    ax.step(t, d["state"], where="post", color="tab:purple", lw=1.2)
    ax.set_yticks(sorted(states), [states[k] for k in sorted(states)])
    ax.set_ylim(min(states) - 0.5, max(states) + 0.5)
    ax.set_title("Supervisor state and faults")
    ax.grid(alpha=0.3)
    if "fault" in d:
        f = d["fault"].astype(int)
        starts = np.flatnonzero((f != 0) & (np.r_[0, f[:-1]] != f))
        for i in starts:
            ax.axvline(t[i], color="tab:red", lw=1.0)
            ax.text(t[i], 0.5, f" {faults.get(int(f[i]), str(f[i]))}", color="tab:red",
                    fontsize=8, rotation=90, va="center",
                    transform=ax.get_xaxis_transform())
    if has_over:
        ax2 = axes[1, 0]
        for col, color in (("overruns", "tab:red"), ("rejects", "tab:gray")):
            if col in d:
                ax2.step(t, d[col], where="post", color=color, label=f"{col} (cumulative)")
        ax2.set_ylabel("count")
        ax2.grid(alpha=0.3)
        ax2.legend(loc="upper left", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, out / "state.png")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_recording(data: Mapping[str, np.ndarray], out_dir: str | Path,
                   period_us: float | None = None) -> tuple[list[Path], list[str]]:
    """Write the PNGs of a recording into ``out_dir`` (created).

    :returns: (files written, one note per figure skipped for missing columns).
    :raises RecordingError: without a ``t`` column or without any rows.
    """
    d = {k: np.asarray(v, float).ravel() for k, v in data.items()}
    if "t" not in d:
        raise RecordingError(f"recording has no 't' column (columns: {', '.join(d) or 'none'})")
    if len(d["t"]) == 0:
        raise RecordingError("recording has no rows")
    n = len(d["t"])
    bad = [k for k, v in d.items() if len(v) != n]
    if bad:
        raise RecordingError(f"recording columns differ in length: {', '.join(bad)}")
    if period_us is None and n > 1:
        dt = np.diff(d["t"])
        period_us = float(np.median(dt)) * 1e6 if np.all(dt > 0) else None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    figures: list[tuple[str, Sequence[str], object]] = [
        ("tracking", ("x1d", "y"), lambda: _fig_tracking(plt, d, out)),
        ("e1", ("x1d", "y"), lambda: _fig_e1(plt, d, out)),
        ("estimates", (), lambda: _fig_estimates(plt, d, out)),
        ("u", ("u",), lambda: _fig_u(plt, d, out)),
        ("timing", (), lambda: _fig_timing(plt, d, out, period_us)),
        ("state", ("state",), lambda: _fig_state(plt, d, out)),
    ]
    written: list[Path] = []
    skipped: list[str] = []
    for name, needs, make in figures:
        missing = [c for c in needs if c not in d]
        if name == "estimates" and not any(c in d for c in
                                           ("x2_hat", "xe1_hat", "x3_hat", "xe2_hat")):
            missing = ["x2_hat/xe1_hat/x3_hat/xe2_hat"]
        if name == "timing" and not any(c in d for c, _ in TIMING):
            missing = ["*_us timing columns"]
        if missing:
            skipped.append(f"{name}.png: no {', '.join(missing)} column")
            continue
        written.append(make())  # type: ignore[operator]
    return written, skipped


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="plot a recording (npz/CSV) into PNGs",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="recording: .npz or .csv (or an unfinished .part)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default: FILE's name without suffix + '_plots')")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    data = Recorder.load(path)
    out = Path(args.out) if args.out else path.with_name(path.name.split(".")[0] + "_plots")
    written, skipped = plot_recording(data, out)
    for f in written:
        print(f"wrote {f}")
    for s in skipped:
        print(f"skipped {s}")
    return 0
