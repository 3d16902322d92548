"""The robust gain search of ``ehs-rt tune``: an Optuna study over the batched simulation.

A candidate (the start gains with the searched ones set) is simulated on the paper's two
trajectories (or the file's ``[trajectory]``) with their sensor noise, on the nominal
model and on every corner of the uncertainty set (:mod:`~ehs_rt.commission.uncertainty`),
by :class:`ehs_rt.sim.batch.BatchSim`. Its score is sqrt(RMS1 RMS2) of e1 (one RMS with a
``[trajectory]``) on the nominal model (``objective = "worst"``: of the worst corner). It
counts only if it is smooth everywhere (ran to the end, no saturated command after
``saturation_after_s``, RMS of u[k] - u[k-1] after 1 s at most ``du_rms_max``), which
Optuna sees as a constraint, graded by how far from smooth it was. The nominal model and
the hardest corner run first: a candidate that is not smooth there fails at once, one
whose score is already no better than the best so far is pruned (the other corners can
only make it worse); the other corners run after that.

A new study starts with structured trials in this process (a screen of the predictor
latency and the loop gains, then a step either side of the best of them in every searched
gain); the sampler then runs the rest over ``[tune] workers`` processes sharing the study.

The study lives in Optuna's storage: an SQLite file next to the output by default, so a
second ``tune`` continues it; any RDB URL or ``journal:FILE`` (Optuna's journal storage)
lets workers on several machines share one study. The study records a fingerprint of
the objective (model, corners, search space, start gains) and refuses to continue a study
made for another one.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ehs_rt.commission.uncertainty import (GROUPS, TuneSettings, apply, corners,
                                           nominal_latency, search_space)
from ehs_rt.axis.config import AxisConfig
from ehs_rt.config import ConfigError
from ehs_rt.control.gains import ControllerGains
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.sim.tracking import DEFAULT_DURATION, Tracking

#: default study name in a storage
STUDY = "ehs-rt-tune"
#: plants a candidate runs on first: the nominal model and the hardest corner (a candidate
#: smooth there is usually smooth everywhere; one that is not fails at once)
FIRST_PLANTS = 2
#: the value of a trial that is not smooth everywhere [m]: this plus its violation, far
#: above any score (the constraint tells TPE; CMA-ES ranks by the value)
INFEASIBLE = 1.0
#: CMA-ES's initial spread, a share of each normalised range
CMA_SIGMA0 = 0.1
#: the screening trials of a new study: the predictor's latency x SCREEN_LATENCY (of the
#: nominal latency), k1 x SCREEN_LOOP[0], k2, k3, k4 x SCREEN_LOOP[1]
SCREEN_LATENCY = (1.0, 2.0, 3.0, 4.5)
SCREEN_LOOP = ((1.0, 0.6), (1.0, 0.6, 0.36, 0.22))
#: then the trials round the best of them: each gain x / DESIGN_STEP (log ranges) or
#: -/+ DESIGN_STEP_ABS of its range (linear ranges)
DESIGN_STEP = 1.5
DESIGN_STEP_ABS = 0.15


@dataclass(frozen=True)
class Scenario:
    """One trajectory of the score: its paper case (sensor noise) and reference."""

    name: str
    case: int
    reference: Any = None
    duration: float | None = None


def scenarios(axis: AxisConfig) -> list[Scenario]:
    """The paper's two cases, or the file's ``[trajectory]`` (with case 1's noise)."""
    if axis.trajectory is not None:
        return [Scenario(f"[trajectory] {axis.trajectory.kind}", 1, axis.trajectory, 20.0)]
    return [Scenario("case 1", 1), Scenario("case 2", 2)]


@dataclass
class Evaluation:
    """A candidate on the nominal model (``corner 0``) and the corners it reached."""

    rms: np.ndarray            #: (corners, scenarios) [m], NaN where not simulated
    du: np.ndarray             #: (corners, scenarios) RMS of u[k] - u[k-1] after 1 s [V]
    smooth: np.ndarray         #: (corners, scenarios) bool
    progress: np.ndarray       #: (corners, scenarios) share of the run simulated
    sims: int
    error: str = ""            #: why the controller refused the gains

    def violation(self, du_max: float) -> float:
        """How far from smooth, averaged over the runs (0: smooth everywhere), for the
        sampler to steer by: a run stopped early counts 1 + 9 x the share it did not
        reach, a complete one that is not smooth its command change's excess over
        ``du_max`` (relative, 1 at least, 10 at most), a run not simulated 10."""
        if self.error:
            return 100.0
        with np.errstate(invalid="ignore"):
            excess = np.clip(np.nan_to_num(self.du / du_max - 1.0, nan=10.0), 1.0, 10.0)
        v = np.where(self.progress < 1.0, 1.0 + 9.0 * (1.0 - self.progress), excess)
        return float(np.mean(np.where(self.smooth, 0.0, v)))

    def scores(self) -> np.ndarray:
        """sqrt(RMS1 RMS2) (geometric mean over the scenarios) per corner [m]."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.exp(np.mean(np.log(self.rms), axis=1))


class Objective:
    """The candidates' figures: gains -> :class:`Evaluation` (thread-safe: each call
    builds its own arrays)."""

    def __init__(self, axis: AxisConfig, settings: TuneSettings,
                 ranges: dict[str, tuple[float, float]], controller: str = "cfvftc-adc") -> None:
        self.axis = axis
        self.settings = settings
        self.start = axis.gains
        self.latency = nominal_latency(settings, axis.gains)
        self.corners: list[Corner] = corners(settings, axis.model, axis.model_valve,
                                             self.latency, axis.disturbance)
        self.space = search_space(settings, ranges, self.start)
        self.scenarios = scenarios(axis)
        # the shortest trajectory first: a candidate that is not smooth fails soonest
        self._order = sorted(range(len(self.scenarios)),
                             key=lambda j: self.scenarios[j].duration or DEFAULT_DURATION[
                                 self.scenarios[j].case])
        kw = dict(saturation_after_s=settings.saturation_after_s,
                  max_substep=settings.plant_substep_s)
        # today's search sensor: the paper's signal and [tune] white_noise_m alone, not
        # quantised (scoring on the axis file's [sensors] is issue 19's item 4)
        sensors = SensorParams(position_noise_m=settings.white_noise_m, pressure_noise_pa=0.0,
                               position_lsb_m=0.0, pressure_lsb_pa=0.0)
        tracks = [Tracking(sc.case, duration=sc.duration, reference=sc.reference,
                           sensors=sensors)
                  for sc in self.scenarios]
        first = self.corners[:FIRST_PLANTS]
        self._nominal = [BatchSim(controller, axis.model, axis.model_valve, first, tr, **kw)
                         for tr in tracks]
        rest = self.corners[FIRST_PLANTS:]
        self._rest = [BatchSim(controller, axis.model, axis.model_valve, rest, tr, **kw)
                      for tr in tracks] if rest else []

    def fingerprint(self) -> str:
        """What the scores mean: nominal model and valve, corners, scenarios, search space,
        start gains, smoothness rule, sensor noise, plant sub-step (a hash)."""
        doc = {"model": asdict(self.axis.model), "valve": self.axis.model_valve.as_dict(),
               "corners": [(c.name, asdict(c.plant), c.valve.as_dict(), c.latency,
                            asdict(c.disturbance)) for c in self.corners],
               "scenarios": [(s.name, s.case, s.duration) for s in self.scenarios],
               "space": self.space, "start": asdict(self.start),
               "smooth": (self.settings.du_rms_max, self.settings.saturation_after_s),
               "objective": self.settings.objective,
               "sensor": (self.settings.white_noise_m, self.settings.plant_substep_s)}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def gains(self, values: dict[str, float]) -> ControllerGains:
        """The start gains with the searched ``values`` set."""
        return apply(self.start, values)

    def start_values(self, gains: ControllerGains) -> dict[str, float]:
        """``gains``' values of the searched names (within their ranges)."""
        out = {}
        for name, (lo, hi, _) in self.space.items():
            if name == "sigma_max":
                v = gains.delta31 / self.start.delta31
            else:
                v = getattr(gains, GROUPS.get(name, (name,))[0])
            out[name] = min(max(v, lo), hi)
        return out

    def design(self, base: dict[str, float]) -> list[dict[str, float]]:
        """Trials around ``base`` (searched values): each gain one step down and one up
        (x / DESIGN_STEP on a log range, DESIGN_STEP_ABS of the range on a linear one),
        within the ranges: the slopes round the best screening trial."""
        out = []
        for name, (lo, hi, log) in self.space.items():
            v = base[name]
            steps = ((v / DESIGN_STEP, v * DESIGN_STEP) if log else
                     (v - DESIGN_STEP_ABS * (hi - lo), v + DESIGN_STEP_ABS * (hi - lo)))
            for w in steps:
                w = min(max(w, lo), hi)
                if w != v:
                    out.append({**base, name: w})
        return out

    def screen(self) -> list[dict[str, float]]:
        """The first trials of a new study: the start gains with the predictor's latency
        (and the reference's look-ahead, the same) x SCREEN_LATENCY of the nominal latency
        and the loop gains (k1; k2, k3, k4 together) x SCREEN_LOOP, those of them that are
        searched (within their ranges): a slow valve wants more latency and look-ahead and
        less loop gain than a start designed for a fast one, and the search should know
        where the smooth region lies before it models it."""
        out = []
        for fd, f1, f2 in itertools.product(SCREEN_LATENCY, *SCREEN_LOOP):
            kw = {"latency": self.latency * fd, "lookahead": self.latency * fd,
                  "k1": self.start.k1 * f1}
            kw.update({k: getattr(self.start, k) * f2 for k in ("k2", "k3", "k4")})
            values = self.start_values(apply(self.start, {k: v for k, v in kw.items()
                                                          if k in self.space}))
            if values not in out:
                out.append(values)
        return out

    def _run(self, sims: Sequence[BatchSim], gains: ControllerGains, stop_dead: bool,
             threads: int) -> Evaluation:
        """Each trajectory's batch in turn (the shortest first); with ``stop_dead`` the next
        is not run once the candidate is not smooth (its figures stay NaN, not smooth)."""
        du_max = self.settings.du_rms_max
        shape = (len(sims), len(sims[0].corners))
        rms, du, prog = np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape)
        smooth = np.zeros(shape, bool)
        n, err = 0, ""
        for j in self._order:
            r = sims[j].run([gains], stop_dead=stop_dead, threads=threads, du_max=du_max)
            n += r.sims
            err = err or r.errors[0]
            rms[j], du[j], smooth[j] = r.rms[0], r.du_rms_after_1s[0], r.smooth(du_max)[0]
            prog[j] = r.progress[0]
            if stop_dead and not smooth[j].all():
                break
        return Evaluation(rms.T, du.T, smooth.T, prog.T, n, err)

    def nominal(self, gains: ControllerGains, stop_dead: bool = True) -> Evaluation:
        """The candidate on the nominal model and the hardest corner (:data:`FIRST_PLANTS`;
        row 0 is the nominal model)."""
        return self._run(self._nominal, gains, stop_dead, 1)

    def everywhere(self, gains: ControllerGains, first: Evaluation | None = None,
                   stop_dead: bool = True, threads: int = 1) -> Evaluation:
        """The candidate on the nominal model (``first`` if already run) and every corner."""
        first = first or self.nominal(gains, stop_dead)
        if not self._rest:
            return first
        rest = self._run(self._rest, gains, stop_dead, threads)
        rms, du, smooth, progress = (np.vstack((getattr(first, k), getattr(rest, k)))
                                     for k in ("rms", "du", "smooth", "progress"))
        return Evaluation(rms, du, smooth, progress, first.sims + rest.sims,
                          first.error or rest.error)

    def score(self, ev: Evaluation) -> float:
        """The objective's value of a complete evaluation (:data:`INFEASIBLE` if it is not
        smooth everywhere)."""
        if ev.error or not ev.smooth.all():
            return INFEASIBLE
        s = ev.scores()
        return float(s[0] if self.settings.objective == "nominal" else np.max(s))


def storage_url(url: str | None, default_path: Path) -> str:
    """The storage URL: ``url`` as given, or the SQLite file ``default_path``."""
    return url or f"sqlite:///{default_path}"


def open_storage(url: str | None, default_path: Path | None) -> Any:
    """Optuna storage: ``journal:FILE`` (journal storage on a file), an RDB URL
    (``sqlite:///...``, ``postgresql://...``), or the SQLite file ``default_path``.

    :raises ConfigError: the storage cannot be opened (names the URL and why).
    """
    import optuna

    url = storage_url(url, default_path)  # type: ignore[arg-type]
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            path = url[len("journal:"):]
            if not path:
                raise ValueError("journal: needs a file name, e.g. journal:study.log")
            return optuna.storages.JournalStorage(JournalFileBackend(path))
        storage = optuna.storages.RDBStorage(url, engine_kwargs=(
            {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else None))
        if url.startswith("sqlite"):
            _fast_sqlite(storage.engine)
        return storage
    except Exception as exc:  # noqa: BLE001 - any driver's error: one line, exit 2
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"--storage {url!r} cannot be opened: {msg}") from None


def _fast_sqlite(engine: Any) -> None:
    """SQLite in write-ahead-log mode, synced at checkpoints: about 4x less time per trial
    than the default journal (each trial is a dozen small transactions); several worker
    processes on one machine still share the file safely."""
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _pragmas(dbapi_connection: Any, record: Any) -> None:
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    engine.dispose()  # the connection Optuna opened to create the tables: without the pragmas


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
    table: list[dict[str, Any]] = field(default_factory=list)


class Progress:
    """One line on stderr: trials done / to do, best score, rate, ETA (rewritten in place
    on a terminal, once every ``every_s`` otherwise). :meth:`update` takes the trials
    done so far and the best score."""

    def __init__(self, total: int, timeout_s: float, out: Any = None, every_s: float = 10.0) -> None:
        self.total = total
        self.timeout_s = timeout_s
        self.out = out or sys.stderr
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = -math.inf
        self.done = 0
        self.best = math.inf
        self._lock = threading.Lock()

    def update(self, done: int, best: float, final: bool = False) -> None:
        with self._lock:
            self.done = max(self.done, done)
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
            best_s = f"{self.best:.3e} m" if math.isfinite(self.best) else "-"
            eta = f"{int(left) // 60}m{int(left) % 60:02d}s" if math.isfinite(left) else "?"
            line = (f"tune [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} trials"
                    f"  best {best_s}  {rate:.2f} trials/s  ETA {eta}")
            end = "\n" if (final or not self.tty) else ""
            print(("\r" if self.tty else "") + line, end=end, file=self.out, flush=True)


def _sampler(s: TuneSettings, seed: int, x0: dict[str, float] | None) -> Any:
    """The ``[tune] sampler`` seeded ``seed``; CMA-ES starts at ``x0`` (the start gains)
    with a spread of CMA_SIGMA0 of each (normalised) range."""
    import warnings

    import optuna

    if s.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                          constant_liar=s.workers > 1)
    if s.sampler == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise ConfigError("[tune] sampler = 'cmaes' needs the 'cmaes' package "
                              "(pip install cmaes); valid here: 'tpe', 'random'") from None
        with warnings.catch_warnings():  # x0 / sigma0: deprecated in Optuna 4.9, still there
            warnings.simplefilter("ignore", FutureWarning)
            return optuna.samplers.CmaEsSampler(x0=x0, sigma0=CMA_SIGMA0, seed=seed,
                                                consider_pruned_trials=True,
                                                warn_independent_sampling=False)
    return optuna.samplers.RandomSampler(seed=seed)


class _Trials:
    """One process's side of the study: each trial's candidate on the nominal model, then
    (not smooth: infeasible; no better than the study's best: pruned) on every corner."""

    def __init__(self, objective: Objective, study: Any, sims: Any) -> None:
        self.objective = objective
        self.study = study
        self.sims = sims  # a shared counter (multiprocessing.Value)

    def _count(self, n: int) -> None:
        with self.sims.get_lock():
            self.sims.value += n

    def __call__(self, trial: Any) -> float:
        import optuna

        obj, s = self.objective, self.objective.settings
        values = {name: trial.suggest_float(name, lo, hi, log=log)
                  for name, (lo, hi, log) in obj.space.items()}
        try:
            gains = obj.gains(values)
        except ConfigError as exc:
            trial.set_constraint("smooth", 100.0)
            trial.set_user_attr("error", str(exc))
            return INFEASIBLE + 100.0
        first = obj.nominal(gains)
        self._count(first.sims)
        if first.error or not first.smooth.all():  # at the nominal model or the hardest corner
            v = first.violation(s.du_rms_max)
            trial.set_constraint("smooth", v)
            if first.error:
                trial.set_user_attr("error", first.error)
            return INFEASIBLE + v
        sc = first.scores()  # a bound: the other corners can only make the score worse
        bound = float(sc[0] if s.objective == "nominal" else np.max(sc))
        if bound >= _best_value(self.study):  # it cannot be the best
            trial.set_constraint("smooth", 0.0)
            trial.report(bound, 0)
            raise optuna.TrialPruned()
        ev = obj.everywhere(gains, first)
        self._count(ev.sims - first.sims)
        v = ev.violation(s.du_rms_max)
        trial.set_constraint("smooth", v)
        return obj.score(ev) if v == 0.0 else INFEASIBLE + v


def _work(objective: Objective, url: str, study_name: str, seed: int, n_trials: int,
          deadline: float, sims: Any) -> None:
    """A worker process: ``n_trials`` trials of the shared study, none started after
    ``deadline`` (time.time())."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(url, None)
    study = optuna.load_study(study_name=study_name, storage=storage, sampler=None)
    study.sampler = _sampler(objective.settings, seed, study.user_attrs.get("x0"))
    left = deadline - time.time()
    if left > 0:
        study.optimize(_Trials(objective, study, sims), n_trials=n_trials, timeout=left)


def _run_queued(study: Any, trials: "_Trials", values: list[dict[str, float]],
                report: Callable[..., None]) -> None:
    """Run these trials, queued, in this process (threads or processes popping one queued
    trial race in Optuna)."""
    for v in values:
        study.enqueue_trial(v)
    if values:
        study.optimize(trials, n_trials=len(values), callbacks=[report])


def _finished(study: Any) -> int:
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
              optuna.trial.TrialState.FAIL)
    return len(study.get_trials(deepcopy=False, states=states))


def run_study(objective: Objective, url: str, study_name: str = STUDY,
              progress: Callable[[int, float], None] | None = None,
              log: Callable[[str], None] | None = None) -> TuneOutcome:
    """Run ``[tune] trials`` more trials of the study in the storage at ``url``, over
    ``[tune] workers`` processes of this machine (each its own share, the sampler seeded
    ``seed + worker``); a new study first runs the start gains (derated until smooth).
    ``progress(trials done, best)`` is called after each of this process's trials and
    while it waits for the others.

    :raises ConfigError: the storage or the study cannot be opened, or the study was made
        for another objective (:meth:`Objective.fingerprint`).
    """
    import multiprocessing

    import optuna

    s = objective.settings
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(url, None)
    try:
        study = optuna.create_study(storage=storage, study_name=study_name, direction="minimize",
                                    load_if_exists=True)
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
    t0 = time.perf_counter()
    deadline = time.time() + (s.timeout_s if s.timeout_s > 0 else 1e9)
    n_before = _finished(study)
    ctx: Any = multiprocessing.get_context(
        "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    sims = ctx.Value("d", 0.0)
    trials = _Trials(objective, study, sims)

    def report(*_: Any) -> None:
        if progress is not None:
            progress(_finished(study) - n_before, _best_value(study))

    n_first = 0
    if not study.trials:  # structured trials first, here: where the smooth region lies,
        screen = objective.screen()[: s.trials]  # then the slopes round the best of it
        n_first = len(screen)
        _run_queued(study, trials, screen, report)
        best = _best_trial(study)
        if log is not None:
            log(f"tune: {len(screen)} screening trials (predictor latency x "
                f"{'/'.join(f'{f:g}' for f in SCREEN_LATENCY)}, loop gains x "
                f"{'/'.join(f'{f:g}' for f in SCREEN_LOOP[1])}): "
                + (f"best {best.value:.3e} m" if best is not None else "none smooth everywhere"))
        base = best.params if best is not None else screen[0]
        study.set_user_attr("x0", base)
        design = objective.design(base)[: s.trials - n_first]
        n_first += len(design)
        _run_queued(study, trials, design, report)
    study.sampler = _sampler(s, s.seed, study.user_attrs.get("x0"))
    left = s.trials - n_first
    shares = [left // s.workers + (1 if w < left % s.workers else 0) for w in range(s.workers)]
    if isinstance(storage, optuna.storages.RDBStorage):
        storage.engine.dispose()  # no open connection may cross a fork
    workers = [ctx.Process(target=_work, args=(objective, url, study_name, s.seed + w,
                                               shares[w], deadline, sims), daemon=True)
               for w in range(1, s.workers) if shares[w] > 0]
    for proc in workers:
        proc.start()
    try:
        if shares[0] > 0 and time.time() < deadline:
            study.optimize(trials, n_trials=shares[0], timeout=max(deadline - time.time(), 1e-3),
                           callbacks=[report])
        while any(proc.is_alive() for proc in workers):
            for proc in workers:
                proc.join(timeout=1.0)
            report()
    finally:
        for proc in workers:
            if proc.is_alive():
                proc.terminate()
            proc.join()
    failed = [proc.exitcode for proc in workers if proc.exitcode]
    if failed and log is not None:
        log(f"tune: {len(failed)} worker process(es) ended with an error (exit codes {failed})")
    best = _best_trial(study)
    return TuneOutcome(objective.gains(best.params) if best is not None else None,
                       best.value if best else math.inf, best.number if best else None,
                       len(study.trials), _finished(study) - n_before,
                       len(_feasible(study)), int(sims.value), time.perf_counter() - t0)


def _feasible(study: Any) -> list[Any]:
    import optuna

    return [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
            if t.value is not None and math.isfinite(t.value)
            and all(v <= 0.0 for v in t.constraints.values())]


def _best_trial(study: Any) -> Any:
    done = _feasible(study)
    return min(done, key=lambda t: t.value) if done else None


def _best_value(study: Any) -> float:
    best = _best_trial(study)
    return best.value if best is not None else INFEASIBLE


def compare(objective: Objective, candidates: dict[str, ControllerGains],
            threads: int = 1) -> list[dict[str, Any]]:
    """Each candidate on the nominal model and every corner, to the end (no early stop):
    one row per corner, ``{"corner", label: {"rms": [..per trajectory], "du": [..],
    "smooth": bool, "score"}}``."""
    evs = {label: objective.everywhere(g, stop_dead=False, threads=threads)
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
