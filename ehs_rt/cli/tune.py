"""``ehs-rt tune``: search controller gains that track well and stay smooth on an
uncertainty set around the axis file's nominal model ([model], e.g. from ehs-rt identify).

The uncertainty set: each side (spool frequency, latency, mass, leakage, bulk modulus) is
the fit's range ([model_ranges], written by ehs-rt identify: the 95 % intervals widened
by a safety factor) times the drift no experiment can know ([tune] drift_mass,
drift_leakage, drift_beta_e, drift_latency, drift_spool_frequency); without
[model_ranges] the envelope of a datasheet's spread (spool x0.8-1.2, latency x0.6-1.3)
and the drift; or [tune] <side> = [lo, hi] as given. tune prints the set and where each
side came from.

Each candidate runs the paper's two trajectories (or the file's [trajectory]) in the
batched offline simulation, on the nominal model and on every corner of that set; its
score is sqrt(RMS1 RMS2) of e1 on the nominal model ([tune] objective = "worst": of the
worst corner), and it counts only if it is smooth in every corner (no saturation after
0.5 s, RMS of the command's change after 1 s <= 0.01 V on the nominal model and 0.02 V in
the corners, or 0.06 V and 0.07 V on a sensor with white noise above one LSB; [tune]
du_rms_max sets one limit for all). The search: structured trials
from the start gains, multivariate TPE with smoothness as its constraint, then a local
refinement round the best, asked and simulated [tune] batch trials at a time. The budget
is [tune] trials (600): with one worker process (the default) the same command gives the
same gains on any machine and under any load; [tune] timeout_s (600 s) is only a guard
(a result it cut short says so). The study lives in FILE.optuna.db next to --out (a
second run continues it) or in --storage (an RDB URL or journal:FILE shared by workers
on several machines). At the end: the best gains against the file's own on the nominal
model and every corner, and --out, a complete axis file ([controller] = the tuned gains)
that ehs-rt run, sim and demo take as it is. Ctrl-C stops it (exit 130); the study keeps
the trials so far and the same command continues it.

examples:
  ehs-rt tune --config identified.toml --out tuned.toml
  ehs-rt tune --config identified.toml --out tuned.toml --json tune.json --plot out/tune
  ehs-rt tune --config axis.toml --out tuned.toml --storage journal:study.log   # on each machine
  ehs-rt tune --config axis.toml --out tuned.toml --storage postgresql://user@host/ehs

exit codes: 0 tuned, 1 no candidate was smooth in every corner (nothing written), 2 bad input
(or a storage that failed), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="robust gain search over an uncertainty set (commissioning)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="axis TOML: [model] (nominal), [valve], "
                   "[disturbance], [controller] (the start), [tune], [trajectory]")
    p.add_argument("--out", metavar="FILE", required=True, help="the tuned axis file to write")
    p.add_argument("--storage", metavar="URL", help="Optuna storage: journal:FILE or an RDB URL "
                   "(default: sqlite next to --out)")
    p.add_argument("--study", default="ehs-rt-tune", metavar="NAME", help="study name in the "
                   "storage (default ehs-rt-tune)")
    p.add_argument("--trials", type=int, metavar="N", help="trials this run (overrides [tune] trials)")
    p.add_argument("--timeout", type=float, metavar="S", help="no new trial after S seconds "
                   "(overrides [tune] timeout_s; 0: none)")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes sharing the "
                   "study (overrides [tune] workers)")
    p.add_argument("--json", metavar="FILE", help='write {"best", "trials", "sims", "seconds", ...}')
    p.add_argument("--plot", metavar="DIR", help="write the tracking error of both gain sets")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=_run)


def _settings(raw: dict, args: argparse.Namespace):
    """``[tune]`` with the command line's --trials, --timeout, --workers on top (a bad one
    is named by its flag)."""
    from ehs_rt.commission.uncertainty import tune_settings
    from ehs_rt.config import ConfigError

    table = dict(raw.get("tune") or {})
    flags = {"trials": ("--trials", args.trials), "timeout_s": ("--timeout", args.timeout),
             "workers": ("--workers", args.workers)}
    for key, (_, value) in flags.items():
        if value is not None:
            table[key] = value
    try:
        return tune_settings({**raw, "tune": table})
    except ConfigError as exc:
        for key, (flag, value) in flags.items():
            if value is not None and str(exc).startswith(f"[tune] {key} ="):
                raise ConfigError(str(exc).replace(f"[tune] {key}", flag, 1)) from None
        raise


def _run(args: argparse.Namespace) -> int:
    from ehs_rt.commission.axisfile import check_writable, write_axis_file, write_json
    from ehs_rt.commission.objective import Objective
    from ehs_rt.commission.study import open_storage, storage_url
    from ehs_rt.commission.tune import (STUDY, Interrupted, Progress, compare, run_study,
                                        table_text)
    from ehs_rt.commission.uncertainty import model_ranges
    from ehs_rt.axis.config import axis_config
    from ehs_rt.config import load_toml
    from ehs_rt.runtime.settings import settings_from_dict

    t0 = time.perf_counter()
    raw = load_toml(args.config)
    settings_from_dict(raw, args.config or "defaults")  # every table checked first
    base = Path(args.config).parent if args.config else None
    axis = axis_config(raw, base)
    settings, ranges = _settings(raw, args)
    fitted = model_ranges(raw)
    out = Path(args.out)
    check_writable(out, "--out")
    check_writable(args.json, "--json")
    check_writable(args.plot, "--plot", folder=True)
    where = storage_url(args.storage, out.with_name(out.stem + ".optuna.db"))
    open_storage(where, None)  # a storage that cannot be opened: exit 2 before any work
    objective = Objective(axis, settings, ranges, fitted)
    print("ehs-rt tune: the uncertainty set (x nominal; fit: [model_ranges], drift: [tune]):")
    for side in objective.box:
        print(f"  {side.text()}")
    print(f"ehs-rt tune: {len(objective.corners)} plants (nominal + corners) x "
          f"{len(objective.scenarios)} trajectories, {len(objective.space)} gains "
          f"({', '.join(objective.space)}), {settings.trials} trials ({settings.sampler}, "
          f"then refinement) in batches of {settings.batch} over {settings.workers} worker "
          f"process(es) x {settings.threads} thread(s), study {args.study!r} in {where}; "
          f"smooth: du <= {objective.du_nominal:g} V on the nominal model, "
          f"{objective.du_max:g} V in the corners",
          flush=True)
    progress = None if args.quiet else Progress(settings.trials, settings.timeout_s)
    try:
        outcome = run_study(objective, where, args.study or STUDY,
                            progress=progress.update if progress else None,
                            log=lambda line: print(line, file=sys.stderr, flush=True))
    except Interrupted as stop:
        print(f"\nehs-rt tune: interrupted; {stop.trials_run} trials run here are kept in the "
              f"study ({stop.trials_total} in all, {where}): the same command continues it",
              file=sys.stderr)
        return 130
    if progress is not None:
        progress.update(outcome.trials_run, outcome.trials_total, outcome.best_value, final=True)
    print(f"ehs-rt tune: {outcome.trials_run} trials run here in {outcome.seconds:.1f} s "
          f"({outcome.sims} simulations, {outcome.sims / max(outcome.seconds, 1e-9):.1f}/s); "
          f"the study has {outcome.trials_total} trials, {outcome.feasible} smooth everywhere")
    guard = ""
    if outcome.guard_hit:
        guard = (f"the time guard (timeout_s = {settings.timeout_s:g} s) stopped the search "
                 f"after {outcome.trials_run} of {outcome.goal} trials: the result depends on "
                 f"this machine's speed and load")
        print(f"ehs-rt tune: warning: {guard}", file=sys.stderr)
    if outcome.best_gains is None:
        print("ehs-rt tune: no candidate was smooth in every corner; nothing written (widen "
              "the search, more --trials, or a smaller uncertainty set in [tune])",
              file=sys.stderr)
        return 1
    labels = {"start": axis.gains, "tuned": outcome.best_gains}
    rows = compare(objective, labels)
    print(f"ehs-rt tune: best trial {outcome.best_trial}, score {outcome.best_value:.3e} m "
          f"({settings.objective}); RMS of e1 [m] and smoothness, start gains vs tuned:")
    print(table_text(objective, rows, list(labels)))
    tables = {k: dict(v) for k, v in raw.items() if isinstance(v, dict)}
    tables["controller"] = dataclasses.asdict(outcome.best_gains)
    tables["tune"] = {**tables.get("tune", {}), "latency_s": objective.latency}
    header = (f"ehs-rt tune: [controller] tuned on {args.config or 'the default axis'} "
              f"(score {outcome.best_value:.3e} m, {settings.objective} of "
              f"{len(objective.corners)} plants);\nthe other tables as in the input"
              + (f"\nNOT the full budget: {guard}" if guard else ""))
    print(f"wrote {write_axis_file(out, tables, header)}")
    nominal = rows[0]["tuned"]["rms"]
    if args.json:
        doc = {"best": {"score": outcome.best_value,
                        **{f"rms_{s.name.replace(' ', '')}": v
                           for s, v in zip(objective.scenarios, nominal)}},
               "trials": outcome.trials_total, "trials_run": outcome.trials_run,
               "feasible": outcome.feasible, "sims": outcome.sims, "seconds": outcome.seconds,
               "gains": dataclasses.asdict(outcome.best_gains), "corners": rows,
               "objective": settings.objective, "study": args.study, "storage": where,
               "time_guard": {"hit": outcome.guard_hit, "timeout_s": settings.timeout_s,
                              "trials_goal": outcome.goal},
               "uncertainty": [{"side": b.name, "lo": b.lo, "hi": b.hi, "source": b.source}
                               for b in objective.box],
               "smoothness": {"du_rms_nominal_v": objective.du_nominal,
                              "du_rms_corners_v": objective.du_max,
                              "saturation_after_s": settings.saturation_after_s}}
        print(f"wrote {write_json(args.json, doc)}")
    if args.plot:
        from ehs_rt.commission.plots import plot_tracking
        from ehs_rt.sim import simulate

        runs = []
        for label, g in labels.items():
            for sc in objective.scenarios:
                res = simulate("cfvftc-adc", case=sc.case, duration=sc.duration,
                               latency=objective.latency, config=dataclasses.replace(
                                   axis, plant=axis.model, valve=axis.model_valve),
                               gains=g, reference=sc.reference)
                runs.append((label, sc.case, res.t, res.e1))
        for path in plot_tracking(runs, args.plot):
            print(f"wrote {path}")
    print(f"ehs-rt tune: done in {time.perf_counter() - t0:.1f} s")
    return 0
