"""The search of ``ehs-rt tune``: one process's side of the study.

The trials are asked of Optuna ``[tune] batch`` at a time (ask and tell) and simulated as
one batch; the next batch is asked, and the last one told to the storage, while the
simulation runs (the kernel releases the GIL), so the storage and the sampler stay off
the critical path.

A new study starts with structured trials (the start gains, a screen of the predictor
latency and the loop gains, the loop's gain moved from the inner loops to the outer one,
then a step either side of the best of them in every searched gain); then multivariate
TPE with the smoothness as its constraint; then a local refinement around the best
smooth candidate (an evolution strategy in the normalised search space whose step
shrinks while it finds nothing better). Worker processes (:func:`worker_main`) share the
study through its storage and die with their parent.
"""

from __future__ import annotations

import itertools
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ehs_rt.commission.objective import INFEASIBLE, Objective, Verdict
from ehs_rt.commission.study import (Mirror, best_params, best_value, copy_trial, open_storage,
                                     owner_id, storage_errors, storage_fault)
from ehs_rt.commission.uncertainty import TuneSettings
from ehs_rt.config import ConfigError
from ehs_rt.control.gains import ControllerGains

#: the local refinement: its first step (standard deviation, share of each normalised
#: range), the factor it shrinks by after a batch that found nothing better, the smallest
#: step before it starts again from REFINE_SIGMA0
REFINE_SIGMA0 = 0.03
REFINE_SHRINK = 0.7
REFINE_SIGMA_MIN = 0.004
#: a worker process checks this often [s] that its parent is alive (and ends if not)
PARENT_POLL_S = 0.5


def given_sampler() -> Any:
    """A sampler that returns the values it was given (``.values``) for the next trial
    (the structured trials and the refinement: no queue in the storage for another
    process to take)."""
    import optuna

    class Given(optuna.samplers.BaseSampler):
        def __init__(self) -> None:
            self.values: dict[str, float] = {}

        def infer_relative_search_space(self, study: Any, trial: Any) -> dict[str, Any]:
            return {}

        def sample_relative(self, study: Any, trial: Any, space: Any) -> dict[str, Any]:
            return {}

        def sample_independent(self, study: Any, trial: Any, name: str, dist: Any) -> Any:
            return self.values[name]

        def before_trial(self, study: Any, trial: Any) -> None:
            pass

        def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
            pass

        def reseed_rng(self) -> None:
            pass

    return Given()


def tpe_sampler(s: TuneSettings, seed: int) -> Any:
    """Multivariate TPE seeded ``seed``, the smoothness its constraint (``trial.constraints``),
    the trials being simulated seen as bad (constant liar) so a batch spreads out."""
    import optuna

    if s.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                      n_startup_trials=10)


class Runner:
    """One process's side of the study. The sampler works on an in-memory copy of the
    study (the storage's finished trials, then this process's own as they are told);
    :class:`Mirror` writes them to the storage and brings in the other processes'. A
    batch of trials is asked, simulated in a thread while the next one is asked, and
    told."""

    def __init__(self, objective: Objective, study: Any, url: str, sims: Any, goal: int,
                 deadline: float, seed: int,
                 progress: Callable[[int, int, float], None] | None = None) -> None:
        import optuna

        self.objective = objective
        self.study = study
        self.url = url
        self.sims = sims
        self.goal = goal
        self.deadline = deadline
        self.seed = seed
        self.progress = progress
        self.done = 0
        self.best_params: dict[str, float] | None = None
        self.guard_hit = False
        self._given = given_sampler()
        self._owner = owner_id()
        self._asked: list[Any] = []
        self.mem = optuna.create_study(storage=optuna.storages.InMemoryStorage(),
                                       direction="minimize", sampler=self._given)
        self._mirror: Mirror | None = None
        self.told: Any = None  # a shared counter of this run's trials (multiprocessing.Value)
        self._seen: set[int] = set()
        self._bring_in(self._new_mirror(start=False))
        self.best = best_value(self.mem)

    def _new_mirror(self, start: bool = True) -> Mirror:
        m = Mirror(self.study, self._owner)
        m.seen = self._seen
        m.pull()
        if start:
            m.start()
        return m

    def _bring_in(self, mirror: Mirror) -> None:
        """The other processes' new trials into the in-memory study."""
        new = mirror.take()
        if new:
            self.mem.add_trials([copy_trial(t, str(t.user_attrs.get("owner", ""))) for t in new])
            self.best = min(getattr(self, "best", INFEASIBLE), best_value(self.mem))

    # ---- asking and telling
    def _ask(self, proposals: Sequence[dict[str, float] | None], sampler: Any
             ) -> list[tuple[Any, ControllerGains | str]]:
        """Ask one trial per proposal (None: the ``sampler``'s own choice)."""
        sampler = sampler or self._given
        if self._mirror is not None:
            self._mirror.check()
            self._bring_in(self._mirror)
        out = []
        for values in proposals:
            if values is None:
                self.mem.sampler = sampler
            else:
                self._given.values = values
                self.mem.sampler = self._given
            trial = self.mem.ask()
            self._asked.append(trial)
            v = {name: trial.suggest_float(name, lo, hi, log=log)
                 for name, (lo, hi, log) in self.objective.space.items()}
            try:
                g: ControllerGains | str = self.objective.gains(v)
            except ConfigError as exc:
                g = str(exc)
            out.append((trial, g))
        self.mem.sampler = sampler
        return out

    def _tell(self, asked: list[tuple[Any, Any]], verdicts: list[Verdict]) -> None:
        import optuna

        told = []
        for (trial, _), vd in zip(asked, verdicts):
            trial.set_constraint("smooth", vd.violation)
            if vd.error:
                trial.set_user_attr("error", vd.error)
            if vd.state == "pruned":
                trial.report(vd.bound, 0)
                told.append(self.mem.tell(trial, state=optuna.trial.TrialState.PRUNED))
            else:
                told.append(self.mem.tell(trial, vd.value))
            self._asked.remove(trial)
        self.done += len(asked)
        if self.told is not None:  # this run's trials (every worker process's, not the
            with self.told.get_lock():  # other runs' on the same storage)
                self.told.value += len(asked)
        assert self._mirror is not None
        self._mirror.todo.put([copy_trial(t, self._owner) for t in told])
        if self.progress is not None:  # this run's trials (its workers' too), the study's
            done = self.told.value if self.told is not None else self.done
            self.progress(done, max(self._mirror.total, done), self.best)

    def fail_asked(self) -> None:
        """Forget the trials asked and not told (an interrupted run; they never reached
        the storage) and write what was told."""
        self._asked.clear()
        if self._mirror is not None:
            try:
                self._mirror.close()
            finally:
                self._mirror = None

    def _count(self, verdicts: Sequence[Verdict]) -> None:
        """The run's shared counter of simulations (every worker process's)."""
        with self.sims.get_lock():
            self.sims.value += sum(v.sims for v in verdicts)

    # ---- the batches
    def run(self, n: int, propose: Callable[[int], list[dict[str, float] | None]],
            sampler: Any, after: Callable[[list[dict[str, float]], list[Verdict]], None]
            | None = None) -> None:
        """``n`` trials (fewer when the time guard is hit), ``propose(k)`` giving each
        batch's k proposals (None: the sampler's); ``after(values, verdicts)`` sees each
        batch's outcome. The storage has them all when it returns."""
        target = self.done + n
        B = self.objective.settings.batch
        pool = ThreadPoolExecutor(1)
        self._mirror = self._new_mirror()
        try:
            asked = self._ask(propose(min(B, n)), sampler) if self._time_left() else []
            pending: tuple[list[Any], list[Verdict]] | None = None
            while asked:
                fut = pool.submit(self.objective.evaluate, [g for _, g in asked], self.best)
                if pending is not None:
                    self._tell(*pending)  # while the batch simulates
                left = target - self.done - len(asked)
                nxt = (self._ask(propose(min(B, left)), sampler)
                       if left > 0 and self._time_left() else [])
                verdicts = fut.result()
                self._count(verdicts)
                self._learn(asked, verdicts)
                if after is not None:
                    after([dict(t.params) for t, _ in asked], verdicts)
                pending = (asked, verdicts)
                asked = nxt
            if pending is not None:
                self._tell(*pending)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        mirror, self._mirror = self._mirror, None
        mirror.close()
        self._bring_in(mirror)
        if self.done < target:
            self.guard_hit = True

    def _time_left(self) -> bool:
        ok = time.time() < self.deadline
        self.guard_hit = self.guard_hit or not ok
        return ok

    def _learn(self, asked: list[tuple[Any, Any]], verdicts: list[Verdict]) -> None:
        for (trial, _), vd in zip(asked, verdicts):
            if vd.state == "complete" and vd.value < self.best:
                self.best = vd.value
                self.best_params = dict(trial.params)

    def structured(self) -> None:
        """The first trials of a new study (:meth:`Objective.screen`, then
        :meth:`Objective.design` round the best of them)."""
        screen = self.objective.screen()[: self.goal]
        self.run(len(screen), _queue(screen), None)
        base = self.best_params or screen[0]
        self.study.set_user_attr("x0", base)
        design = self.objective.design(base)[: max(self.goal - self.done, 0)]
        if design:
            self.run(len(design), _queue(design), None)

    def tpe(self, n: int) -> None:
        """``n`` trials of the sampler (multivariate TPE, the smoothness its constraint)."""
        sampler = tpe_sampler(self.objective.settings, self.seed)
        self.run(n, lambda k: [None] * k, sampler)

    def refine(self, n: int) -> None:
        """``n`` trials of a local evolution strategy round the best smooth candidate (the
        study's, else the least infeasible): each batch draws round the centre with a step
        of REFINE_SIGMA0 of each normalised range; the centre moves to a better candidate,
        the step shrinks by REFINE_SHRINK after a batch that found none (and starts again
        below REFINE_SIGMA_MIN)."""
        obj = self.objective
        centre = self.best_params or best_params(self.mem) or obj.start_values(obj.start)
        rng = np.random.default_rng(self.seed + 7919)
        es = _Step(obj.to_unit(centre), REFINE_SIGMA0, self.best)

        def propose(k: int) -> list[dict[str, float] | None]:
            z = es.z + es.sigma * rng.standard_normal((k, es.z.size))
            return [obj.from_unit(row) for row in z]

        def after(values: list[dict[str, float]], verdicts: list[Verdict]) -> None:
            scored = [(vd.value, v) for v, vd in zip(values, verdicts) if vd.state == "complete"]
            good = min(scored, key=lambda sv: sv[0]) if scored else None
            if good is not None and good[0] < es.best:
                es.best, es.z = good[0], obj.to_unit(good[1])
            else:
                es.sigma *= REFINE_SHRINK
                if es.sigma < REFINE_SIGMA_MIN:
                    es.sigma = REFINE_SIGMA0

        self.run(n, propose, None, after)


@dataclass
class _Step:
    """The refinement's state: its centre (normalised), its step, the best score so far."""

    z: np.ndarray
    sigma: float
    best: float


def _queue(values: list[dict[str, float]]) -> Callable[[int], list[dict[str, float] | None]]:
    """Proposals from a list, in order."""
    it = iter(values)
    return lambda k: [v for v in itertools.islice(it, k)]


def _set_parent_death_signal() -> None:
    """Linux: the kernel kills this process when its parent dies (a heartbeat thread
    does it elsewhere, and catches a parent that died before this call)."""
    import signal

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux
        pass


def _watch_parent(parent: int) -> None:
    """End this process at once when ``parent`` is no longer its parent."""
    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(3)
            time.sleep(PARENT_POLL_S)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def worker_main(objective: Objective, url: str, study_name: str, seed: int, n_trials: int,
          deadline: float, sims: Any, told: Any, parent: int) -> None:
    """A worker process: ``n_trials`` trials of the shared study (TPE, then the
    refinement), none started after ``deadline`` (time.time()); it dies with its parent."""
    import signal

    import optuna

    _set_parent_death_signal()
    _watch_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops it (and fails its trials)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(url, None)
    study = optuna.load_study(study_name=study_name, storage=storage, sampler=None)
    runner = Runner(objective, study, url, sims, n_trials, deadline, seed)
    runner.told = told
    try:
        sample_trials(runner, n_trials)
    except storage_errors() as exc:
        print(f"ehs-rt tune: worker {os.getpid()}: {storage_fault(url, exc)}", file=sys.stderr)
        runner.fail_asked()
        os._exit(2)


def sample_trials(runner: Runner, n: int) -> None:
    """``n`` sampler trials: TPE, then the refinement (``[tune] refine_share`` of them)."""
    n_refine = int(round(n * runner.objective.settings.refine_share))
    runner.tpe(n - n_refine)
    if n_refine and not runner.guard_hit:
        runner.refine(n_refine)
