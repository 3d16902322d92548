"""``ehs-rt tune``'s run: the robust gain search as one call (:func:`run_study`).

The pieces: :mod:`~ehs_rt.commission.objective` scores a candidate (the start gains with
the searched ones set) on the nominal model and every corner of the uncertainty set
(:mod:`~ehs_rt.commission.uncertainty`), smoothness its constraint;
:mod:`~ehs_rt.commission.search` runs one process's trials (structured trials, TPE,
the local refinement, asked and simulated ``[tune] batch`` at a time);
:mod:`~ehs_rt.commission.study` keeps the study in its storage. This module opens the
study (refusing one made for another objective: :meth:`Objective.fingerprint`), fails
the trials a killed process left RUNNING, runs the structured trials of a new study,
shares the rest over ``[tune] workers`` processes, and reports the outcome.

The budget is trials: with one worker process (the default) the sequence of trials,
hence the result, is the same on any machine and under any load; ``timeout_s`` is only a
guard, and a result reached under it says so. Ctrl-C stops it (:class:`Interrupted`);
the trials told so far stay in the study.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from ehs_rt.commission.objective import (INFEASIBLE, SCREEN_LATENCY, SCREEN_LOOP, Objective)
from ehs_rt.commission.search import Runner, sample_trials, worker_main
from ehs_rt.commission.study import (StorageFault, best_trial, best_value, fail_stale,
                                     feasible_trials, open_storage, storage_errors,
                                     storage_fault)
from ehs_rt.config import ConfigError
from ehs_rt.control.gains import ControllerGains


#: default study name in a storage
STUDY = "ehs-rt-tune"


@dataclass
class TuneOutcome:
    """What a ``tune`` run reports."""

    best_gains: ControllerGains | None
    best_value: float
    best_trial: int | None
    trials_total: int             #: trials in the study (every worker's)
    trials_run: int               #: trials this run added
    feasible: int                 #: complete, smooth trials in the study
    sims: int                     #: (candidate, corner, trajectory) runs this run simulated
    seconds: float
    goal: int = 0                 #: trials this run was to add
    guard_hit: bool = False       #: the time guard stopped it before the goal
    stale_failed: int = 0         #: trials left RUNNING by a dead process, failed at start
    table: list[dict[str, Any]] = field(default_factory=list)


class Interrupted(Exception):
    """Ctrl-C (or SIGTERM) during the search: the trials told so far are in the study."""

    def __init__(self, trials_run: int, trials_total: int) -> None:
        super().__init__(f"{trials_run} trials run here, {trials_total} in the study")
        self.trials_run = trials_run
        self.trials_total = trials_total


class Progress:
    """One line on stderr: this process's trials done / its goal (the study's total beside
    it), best score, rate, ETA (rewritten in place on a terminal, once every ``every_s``
    otherwise). :meth:`update` takes this process's trials so far, the study's total and
    the best score."""

    def __init__(self, total: int, timeout_s: float, out: Any = None, every_s: float = 10.0) -> None:
        self.total = total
        self.timeout_s = timeout_s
        self.out = out or sys.stderr
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = -math.inf
        self.done = 0
        self.study = 0
        self.best = math.inf
        self._lock = threading.Lock()

    def update(self, done: int, study: int, best: float, final: bool = False) -> None:
        with self._lock:
            self.done = min(max(self.done, done), self.total)
            self.study = max(self.study, study)
            self.best = min(self.best, best)
            now = time.perf_counter()
            if not (self.tty or final or now - self._last >= self.every_s):
                return
            self._last = now
            el = now - self.t0
            rate = self.done / el if el > 0 else 0.0
            left = (self.total - self.done) / rate if rate > 0 else math.inf
            if self.timeout_s > 0:
                left = min(left, max(self.timeout_s - el, 0.0))
            width = 24
            fill = int(width * self.done / max(self.total, 1))
            best_s = f"{self.best:.3e} m" if self.best < INFEASIBLE else "-"
            eta = f"{int(left) // 60}m{int(left) % 60:02d}s" if math.isfinite(left) else "?"
            line = (f"tune [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} trials"
                    f" (study {self.study})  best {best_s}  {rate:.2f} trials/s  ETA {eta}")
            end = "\n" if (final or not self.tty) else ""
            print(("\r" if self.tty else "") + line, end=end, file=self.out, flush=True)


def run_study(objective: Objective, url: str, study_name: str = STUDY,
              progress: Callable[[int, int, float], None] | None = None,
              log: Callable[[str], None] | None = None) -> TuneOutcome:
    """Run ``[tune] trials`` more trials of the study in the storage at ``url``, over
    ``[tune] workers`` processes of this machine (each its own share, seeded ``seed +
    worker``); a new study first runs the structured trials in this process.
    ``progress(trials done here, trials in the study, best)`` is called after each batch.

    :raises ConfigError: the storage or the study cannot be opened, or the study was made
        for another objective (:meth:`Objective.fingerprint`); :class:`StorageFault` the
        storage failed during the run.
    :raises Interrupted: Ctrl-C; the trials told so far are kept.
    """
    try:
        return _run_study(objective, url, study_name, progress, log)
    except storage_errors() as exc:
        raise storage_fault(url, exc) from None


def _run_study(objective: Objective, url: str, study_name: str,
               progress: Callable[[int, int, float], None] | None,
               log: Callable[[str], None] | None) -> TuneOutcome:
    import multiprocessing

    import optuna

    s = objective.settings
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(url, None)
    try:
        study = optuna.create_study(storage=storage, study_name=study_name, direction="minimize",
                                    load_if_exists=True)
    except storage_errors():
        raise
    except Exception as exc:  # noqa: BLE001 - the storage's own errors
        raise ConfigError(f"study {study_name!r}: cannot be created or loaded: {exc}") from None
    fp = objective.fingerprint()
    known = study.user_attrs.get("fingerprint")
    if known is None:
        study.set_user_attr("fingerprint", fp)
    elif known != fp:
        raise ConfigError(f"study {study_name!r} in this storage was made for another axis or "
                          f"[tune] setting (fingerprint {known}, now {fp}); give --study NAME "
                          f"for a new one or another --storage")
    stale = fail_stale(study)
    if stale and log is not None:
        log(f"tune: {stale} trial(s) left RUNNING by a tune process that is gone: failed")
    t0 = time.perf_counter()
    deadline = time.time() + (s.timeout_s if s.timeout_s > 0 else 1e9)
    ctx: Any = multiprocessing.get_context(
        "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    sims = ctx.Value("d", 0.0)
    told = ctx.Value("i", 0)
    runner = Runner(objective, study, url, sims, s.trials, deadline, s.seed, progress)
    runner.told = told
    workers: list[Any] = []
    try:
        if not study.trials:  # structured trials first, here
            runner.structured()
            if log is not None:
                best = best_trial(study)
                log(f"tune: {runner.done} structured trials (the start gains, the predictor "
                    f"latency x {'/'.join(f'{f:g}' for f in SCREEN_LATENCY)} by the loop gains "
                    f"x {'/'.join(f'{f:g}' for f in SCREEN_LOOP[1])} by tau3, the steps "
                    "round the best): " + (f"best {best.value:.3e} m" if best is not None
                                 else "none smooth everywhere"))
        left = max(s.trials - runner.done, 0)
        shares = [left // s.workers + (1 if w < left % s.workers else 0)
                  for w in range(s.workers)]
        if isinstance(storage, optuna.storages.RDBStorage):
            storage.engine.dispose()  # no open connection may cross a fork
        workers = [ctx.Process(
                       target=worker_main, args=(objective, url, study_name, s.seed + w, shares[w],
                                           deadline, sims, told, os.getpid()), daemon=True)
                   for w in range(1, s.workers) if shares[w] > 0]
        for proc in workers:
            proc.start()
        if shares[0] > 0 and not runner.guard_hit:
            sample_trials(runner, shares[0])
        while any(proc.is_alive() for proc in workers):
            for proc in workers:
                proc.join(timeout=1.0)
            if progress is not None:
                progress(told.value, len(study.trials), best_value(study))
    except KeyboardInterrupt:
        runner.fail_asked()
        _stop(workers)
        fail_stale(study)
        raise Interrupted(told.value, len(study.trials)) from None
    finally:
        _stop(workers)
    failed = [proc.exitcode for proc in workers if proc.exitcode]
    if failed and log is not None:
        log(f"tune: {len(failed)} worker process(es) ended with an error (exit codes {failed})")
    if failed and 2 in failed:
        raise StorageFault(f"study storage {url!r}: a worker process failed on it (its "
                           f"message above)")
    best = best_trial(study)
    run = told.value
    return TuneOutcome(objective.gains(best.params) if best is not None else None,
                       best.value if best else math.inf, best.number if best else None,
                       len(study.trials), run, len(feasible_trials(study)), int(sims.value),
                       time.perf_counter() - t0, goal=s.trials,
                       guard_hit=runner.guard_hit or run < s.trials, stale_failed=stale)


def _stop(workers: Sequence[Any]) -> None:
    for proc in workers:
        if proc.is_alive():
            proc.terminate()
        proc.join()


def compare(objective: Objective, candidates: dict[str, ControllerGains]) -> list[dict[str, Any]]:
    """Each candidate on the nominal model and every corner, to the end (no early stop):
    one row per corner, ``{"corner", label: {"rms": [..per trajectory], "du": [..],
    "smooth": bool, "score"}}``."""
    evs = {label: objective.everywhere(g, stop_dead=False)
           for label, g in candidates.items()}
    rows = []
    for j, c in enumerate(objective.corners):
        row: dict[str, Any] = {"corner": c.name}
        for label, ev in evs.items():
            row[label] = {"rms": [float(v) for v in ev.rms[j]], "du": [float(v) for v in ev.du[j]],
                          "smooth": bool(ev.smooth[j].all()), "score": float(ev.scores()[j])}
        rows.append(row)
    return rows


def table_text(objective: Objective, rows: list[dict[str, Any]], labels: Sequence[str]) -> str:
    """The comparison as text: RMS of e1 per trajectory and smoothness, per corner."""
    names = [s.name for s in objective.scenarios]
    head = ["corner"] + [f"{lab} {n}" for lab in labels for n in names] + [f"{lab} smooth" for lab in labels]
    body = []
    for row in rows:
        cells = [row["corner"]]
        for lab in labels:
            cells += [f"{v:.3e}" if math.isfinite(v) else "-" for v in row[lab]["rms"]]
        for lab in labels:
            cells.append("yes" if row[lab]["smooth"] else "NO (limit cycle)")
        body.append(cells)
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    return "\n".join("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
                     for r in [head] + body)
