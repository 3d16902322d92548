"""The paper's section 4 reproduced: three controllers x two cases, Tables 2/3 side by
side with the paper's values, Figs 4-18, and the latency robustness of the shipped gains.

Every run uses the paper's static valve (``spool_model = "ideal"``, true and nominal):
this is the paper's setup, not the default axis."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from ehs_rt.axis.config import AxisConfig, axis_config
from ehs_rt.control import ControllerGains, paper_gains
from ehs_rt.physics.sensor import PAPER_SENSOR
from ehs_rt.sim.run import SimResult, simulate

NAMES = ("cfvftc-adc", "cftc", "cfvftc-dc")  # the paper's table order
#: Table 2 (case 1) and Table 3 (case 2): (mean, median, RMS) in m
PAPER = {
    1: {"cfvftc-adc": (-1.476e-7, -6.721e-7, 4.315e-6), "cftc": (-2.507e-7, -4.551e-7, 3.626e-5),
        "cfvftc-dc": (-1.502e-7, -2.765e-9, 5.943e-6)},
    2: {"cfvftc-adc": (-3.647e-8, -1.190e-7, 8.065e-6), "cftc": (-1.410e-7, -4.963e-7, 3.655e-5),
        "cfvftc-dc": (-3.686e-8, -1.047e-7, 9.223e-6)},
}
LATENCIES_MS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


def paper_axis() -> AxisConfig:
    """The default axis with the paper's static valve (true and nominal) and its sensor
    (the noise signal of section 4 alone, not quantised)."""
    return axis_config({"valve": {"spool_model": "ideal"}, "sensors": dict(PAPER_SENSOR)})


def latency_table(gains: ControllerGains, cases=(1, 2), latencies_ms=LATENCIES_MS,
                  progress: Callable[[str], None] = lambda s: None) -> dict:
    """{case: [(latency_s, rms, du_rms, saturated_fraction)]} for cfvftc-adc at 1 kHz."""
    out: dict[int, list[tuple[float, float, float, float]]] = {}
    for case in cases:
        rows = []
        for d in latencies_ms:
            m = simulate("cfvftc-adc", case=case, latency=d * 1e-3, gains=gains,
                         config=paper_axis()).metrics
            rows.append((d * 1e-3, m["rms"], m["du_rms"], m["saturated_fraction"]))
            progress(f"  latency {d:.1f} ms case {case}: RMS {m['rms']:.3e} m, du_rms {m['du_rms']:.3f} V")
        out[case] = rows
    return out


def _figures(runs: dict[tuple[int, str], SimResult], out: Path) -> list[Path]:
    """The counterparts of the paper's Figs 4-18 (CFVFTC-ADC estimates, u, e1 comparison)."""
    from ehs_rt.sim import plots

    x1 = ([("x1", "true"), ("x1_hat", "AESO x1^")], "x1 [m]", "third-order AESO: x1")
    x2 = ([("x2", "true"), ("x2_hat", "AESO x2^")], "x2 [m/s]", "third-order AESO: x2")
    xe1 = ([("xe1", "true d1"), ("xe1_hat", "AESO xe1^")], "xe1 [m/s^2]", "third-order AESO: xe1")
    x3 = ([("x3", "true"), ("x3_hat", "AESO x3^")], "x3 [m/s^2]", "second-order AESO: x3")
    xe2 = ([("xe2", "true d2"), ("xe2_hat", "AESO xe2^")], "xe2 [m/s^3]", "second-order AESO: xe2")
    u = ([("u", "u")], "u [V]", "control input of CFVFTC-ADC")
    # paper: case 1 Figs 4-11 (tracking, x1, x2, xe1, x3, xe2, u, e1), case 2 Figs 12-17
    layout = {1: (4, (x1, x2, xe1, x3, xe2, u)), 2: (12, (x2, xe1, xe2, u))}
    files = []
    for case, (fig_no, seq) in layout.items():
        r = runs[case, "cfvftc-adc"]
        files.append(plots.plot_tracking(r, out / f"fig{fig_no:02d}_case{case}_tracking.png"))
        fig_no += 1
        for names, ylabel, title in seq:
            files.append(plots.plot_signals(r, names, ylabel, f"case {case}: {title}",
                                            out / f"fig{fig_no:02d}_case{case}_{names[0][0]}.png"))
            fig_no += 1
        files.append(plots.plot_e1_comparison([runs[case, n] for n in NAMES],
                                              out / f"fig{fig_no:02d}_case{case}_e1_comparison.png"))
    files.append(plots.plot_gains([runs[1, "cfvftc-adc"], runs[2, "cfvftc-adc"]],
                                  out / "fig18_aeso_gains.png"))
    return files


def reproduce(out_dir: str | Path, progress: Callable[[str], None] = print,
              with_latency: bool = True, with_figures: bool = True) -> dict:
    """Run everything, write ``results.md``, ``results.json`` and the figures to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[tuple[int, str], SimResult] = {}
    shipped: dict[tuple[int, str], SimResult] = {}
    total = 2 * len(NAMES)
    i = 0
    for case in (1, 2):
        for name in NAMES:
            i += 1
            progress(f"[{i}/{total}] case {case} {name} (paper gains, 1 kHz, no latency)")
            runs[case, name] = simulate(name, case=case, gains=paper_gains(), config=paper_axis())
            shipped[case, name] = simulate(name, case=case, config=paper_axis())
    lines = ["# Reproduction of Zhao et al. 2025, section 4", "",
             "1 kHz controller, RK4 plant behind the paper's static valve (`spool_model = \"ideal\"`), "
             "the paper's sensor noise and disturbances, e1 = x1 - x1d "
             "(true position) over 20 s (case 1) and 10 s (case 2). *ours* uses the paper's gains; "
             "*shipped* the latency-robust defaults (`ControllerGains()`), both without latency.", ""]
    result: dict = {"tables": {}, "latency": {}}
    for case, table in ((1, 2), (2, 3)):
        lines += [f"## Case {case} (paper Table {table})", "",
                  "| controller | Mea ours | Med ours | RMS ours | RMS shipped | Mea paper "
                  "| Med paper | RMS paper | RMS ours / paper |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name in NAMES:
            m, ms = runs[case, name].metrics, shipped[case, name].metrics
            pm = PAPER[case][name]
            lines.append(f"| {name} | {m['mean']:.3e} | {m['median']:.3e} | {m['rms']:.3e} | "
                         f"{ms['rms']:.3e} | {pm[0]:.3e} | {pm[1]:.3e} | {pm[2]:.3e} | "
                         f"{m['rms'] / pm[2]:.2f} |")
            result["tables"][f"case{case}/{name}"] = {"paper_gains": m, "shipped_gains": ms,
                                                      "paper": dict(zip(("mean", "median", "rms"), pm))}
        lines.append("")
    if with_latency:
        progress("latency robustness (cfvftc-adc, 1 kHz)")
        for label, gains in (("shipped", ControllerGains()), ("paper", paper_gains())):
            progress(f" {label} gains")
            tab = latency_table(gains, progress=progress)
            result["latency"][label] = {str(c): rows for c, rows in tab.items()}
        lines += ["## RMS of e1 against bus latency (cfvftc-adc, 1 kHz)", "",
                  "Latency D: the command of the samples at t_k acts from t_k + D. "
                  "Entries: RMS e1 [m] / RMS of the per-sample change of u [V] "
                  "(a limit cycle shows as volts).", "",
                  "| latency [ms] | "
                  + " | ".join(f"{lab} case {c}" for lab in ("shipped", "paper") for c in (1, 2))
                  + " |",
                  "|---|" + "---|" * 4]
        for j, d in enumerate(LATENCIES_MS):
            cells = []
            for lab in ("shipped", "paper"):
                for c in ("1", "2"):
                    _, rms, du, _ = result["latency"][lab][c][j]
                    cells.append(f"{rms:.2e} / {du:.2f}")
            lines.append(f"| {d:.1f} | " + " | ".join(cells) + " |")
        lines.append("")
    if with_figures:
        progress("figures (paper Figs 4-18)")
        files = _figures(runs, out)
        lines += ["## Figures", ""] + [f"- `{f.name}`" for f in files] + [""]
    (out / "results.md").write_text("\n".join(lines))
    (out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    progress(f"wrote {out / 'results.md'}")
    return result
