"""ehs-rt plot: a recording (--record of ehs-rt run / demo) into PNG figures.

Figures (each only when its columns are in the recording; the rest are listed as skipped):

==================  ===========================================================  ===================
file                content                                                      columns
==================  ===========================================================  ===================
tracking.png        reference x1d, measured y and (emulator) true x1 [mm]        t, x1d, y | x1
e1.png              tracking error y - x1d and x1 - x1d [um], the whole run and  t, x1d, y | e1, x1
                    from 3 s of closed loop on, RMS over the cycles each shows
estimates.png       x2_hat, xe1_hat, x3_hat (vs measured x3), xe2_hat            t, *_hat
u.png               valve command u [V], +-10 V limits, reported spool position  t, u | spool_pct
timing.png          histograms of wake lateness, rx wait, compute, s2c, cycle    *_us
state.png           supervisor state, latched fault and overruns on the time axis  t, state | fault
==================  ===========================================================  ===================

The reference and the tracking error are drawn only where the loop was ACTIVE (gaps after
a fault, not a fall to 0). Stalls of the process (gaps between valve commands longer than
5 ms) are shaded red in e1.png and state.png, and a fault that follows one says so; the
stalls come from the run's own table (``ehs-rt demo --plot``) or, for a file, are
estimated from its k and timing columns.

Examples:

    ehs-rt run -i socketcan -c vcan0 --duration 20 --record run.npz
    ehs-rt plot run.npz                  # PNGs into run_plots/
    ehs-rt plot run.csv --out figs/      # CSV recordings work the same
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ehs_rt.config import ConfigError
from ehs_rt.plotstyle import hist_panel, legend_outside
from ehs_rt.runtime.events import STALL_BLAME_S, stalls_from_recording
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


def _closed_loop(d: Mapping[str, np.ndarray], values: np.ndarray) -> np.ndarray:
    """``values`` where the loop was ACTIVE, NaN elsewhere (a gap in the line)."""
    return np.where(_active_mask(d), values, np.nan)


def _mark_stalls(ax, stalls: Sequence[Mapping[str, float]], label: bool = True,
                 most: int = 4) -> None:
    """Stalls as red spans (t_s to t_s + length); the ``most`` longest of those inside the
    axes' time range (call it after set_xlim) labelled in ms. A label outside the range
    would be drawn beside the axes, and the tight bounding box would then squeeze the
    figure to make room for it."""
    for s in stalls:
        ax.axvspan(s["t_s"], s["t_s"] + s["length_ms"] * 1e-3, color="tab:red", alpha=0.3,
                   lw=0, zorder=0.5)
    if not label:
        return
    lo, hi = ax.get_xlim()
    shown = [s for s in stalls if lo <= s["t_s"] <= hi]
    for s in sorted(shown, key=lambda s: -s["length_ms"])[:most]:
        ax.text(s["t_s"], 0.02, f" {s['length_ms']:.0f} ms stall", color="tab:red",
                fontsize=7, rotation=90, va="bottom", transform=ax.get_xaxis_transform(),
                clip_on=True)


def _stall_before(stalls: Sequence[Mapping[str, float]], t: float) -> Mapping[str, float] | None:
    """The stall a fault at ``t`` follows (ended at most STALL_BLAME_S before it)."""
    before = [s for s in stalls
              if s["t_s"] <= t <= s["t_s"] + s["length_ms"] * 1e-3 + STALL_BLAME_S]
    return before[-1] if before else None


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


def _rms_shown(e: np.ndarray) -> str:
    """'RMS 4.3 um' over the finite samples of ``e`` [m] (what the panel draws)."""
    ok = e[np.isfinite(e)]
    return f"RMS {np.sqrt(np.mean(ok * ok)) * 1e6:.3g} um" if ok.size else "no closed-loop samples"


def _fig_tracking(plt, d, out: Path) -> Path:
    t = d["t"]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    _shade_active(ax, d)
    ax.plot(t, _closed_loop(d, d["x1d"]) * 1e3, color="k", lw=1.2,
            label="reference $x_{1d}$ (in closed loop)")
    ax.plot(t, d["y"] * 1e3, color="tab:blue", lw=1.0, alpha=0.8, label="measured $y$ (LVDT)")
    if "x1" in d:
        ax.plot(t, d["x1"] * 1e3, color="tab:orange", lw=1.0, ls="--",
                label="true $x_1$ (emulator)")
    ax.set(xlabel="t [s]", ylabel="position [mm]",
           title="Position tracking (grey: not in closed loop)")
    ax.grid(alpha=0.3)
    legend_outside(ax)
    return _save(fig, out / "tracking.png")


def _fig_e1(plt, d, out: Path, stalls: Sequence[Mapping[str, float]]) -> Path:
    """The tracking error in closed loop: the whole run, and from 3 s after the first
    ACTIVE cycle on (the window of the summary's rms_after_3s) when the run has it. Each
    panel's y range holds every sample it draws, and its legend's RMS is over them."""
    t = d["t"]
    mask = _active_mask(d)
    series = [("$y - x_{1d}$", _closed_loop(d, d["e1"] if "e1" in d else d["y"] - d["x1d"]),
               "tab:blue")]
    if "x1" in d:
        series.append(("$x_1 - x_{1d}$ true", _closed_loop(d, d["x1"] - d["x1d"]), "tab:orange"))
    panels = [("whole run", np.ones(len(t), bool))]
    if mask.any():
        late = t >= t[mask][0] + 3.0
        if (late & mask).any():
            panels.append(("from 3 s of closed loop on", late))
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 3.4 * len(panels) + 0.8),
                             squeeze=False)
    for ax, (title, sel) in zip(axes[:, 0], panels):
        _shade_active(ax, d)
        lim = 0.0
        for label, e, color in series:
            shown = np.where(sel, e, np.nan)
            ax.plot(t[sel], shown[sel] * 1e6, color=color, lw=0.8,
                    label=f"{label} ({_rms_shown(shown)})")
            if np.isfinite(shown).any():
                lim = max(lim, float(np.nanmax(np.abs(shown))) * 1e6 * 1.05)
        if lim > 0:
            ax.set_ylim(-lim, lim)
        ax.set_xlim(t[sel][0], t[sel][-1])
        _mark_stalls(ax, stalls)
        ax.set(ylabel="$e_1$ [um]", title=f"Tracking error in closed loop: {title}")
        ax.grid(alpha=0.3)
        legend_outside(ax)
    axes[-1, 0].set_xlabel("t [s]")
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
        legend_outside(ax)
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
        legend_outside(ax)
    axes[0, 0].set_title(f"Loop timing ({len(d['t'])} cycles)")
    axes[-1, 0].set_xlabel("us")
    return _save(fig, out / "timing.png")


def _fig_state(plt, d, out: Path, stalls: Sequence[Mapping[str, float]]) -> Path:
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
    ax.set_title("Supervisor state and faults (red spans: stalls of the process)")
    ax.grid(alpha=0.3)
    _mark_stalls(ax, stalls, label=False)
    if "fault" in d:
        f = d["fault"].astype(int)
        starts = np.flatnonzero((f != 0) & (np.r_[0, f[:-1]] != f))
        for i in starts:
            stall = _stall_before(stalls, float(t[i]))
            after = "" if stall is None else f"\nafter a {stall['length_ms']:.1f} ms stall"
            ax.axvline(t[i], color="tab:red", lw=1.0)
            ax.text(t[i], 0.04, f"{faults.get(int(f[i]), str(f[i]))}{after}", color="tab:red",
                    fontsize=7, rotation=90, va="bottom", ha="right",
                    transform=ax.get_xaxis_transform())
    if has_over:
        ax2 = axes[1, 0]
        for col, color in (("overruns", "tab:red"), ("rejects", "tab:gray")):
            if col in d:
                ax2.step(t, d[col], where="post", color=color, label=f"{col} (cumulative)")
        ax2.set_ylabel("count")
        ax2.grid(alpha=0.3)
        legend_outside(ax2)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, out / "state.png")


def _save(fig, path: Path) -> Path:
    import warnings

    with warnings.catch_warnings():  # a wide legend right of the axes: bbox_inches keeps it
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_recording(data: Mapping[str, np.ndarray], out_dir: str | Path,
                   period_us: float | None = None,
                   stalls: Sequence[Mapping[str, float]] | None = None,
                   ) -> tuple[list[Path], list[str]]:
    """Write the PNGs of a recording into ``out_dir`` (created).

    :param stalls: the run's stalls (``{"t_s", "length_ms", "skipped"}``, as in the
        demo's JSON); None estimates them from the recording.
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
    if stalls is None:
        stalls = stalls_from_recording(d)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    figures: list[tuple[str, Sequence[str], object]] = [
        ("tracking", ("x1d", "y"), lambda: _fig_tracking(plt, d, out)),
        ("e1", ("x1d", "y"), lambda: _fig_e1(plt, d, out, stalls)),
        ("estimates", (), lambda: _fig_estimates(plt, d, out)),
        ("u", ("u",), lambda: _fig_u(plt, d, out)),
        ("timing", (), lambda: _fig_timing(plt, d, out, period_us)),
        ("state", ("state",), lambda: _fig_state(plt, d, out, stalls)),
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


def writable_folder(out: Path, what: str = "--out") -> Path:
    """``out``, created, once a file can be written into it.

    :raises ConfigError: one line naming the folder and why it cannot take the figures.
    """
    import tempfile

    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ConfigError(f"{what} {str(out)!r} cannot take the figures: "
                          f"{exc.strerror or exc}; valid: a folder you can write to") from None
    return out


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    data = Recorder.load(path)
    out = Path(args.out) if args.out else path.with_name(path.name.split(".")[0] + "_plots")
    writable_folder(out, "--out" if args.out else "the output folder")
    try:
        written, skipped = plot_recording(data, out)
    except OSError as exc:  # the folder filled up or changed under us
        raise ConfigError(f"writing the figures into {str(out)!r} failed: "
                          f"{exc.strerror or exc}") from None
    for f in written:
        print(f"wrote {f}")
    for s in skipped:
        print(f"skipped {s}")
    return 0
