"""The robust gain search of ``ehs-rt tune``: an Optuna study over the batched simulation.

A candidate (the start gains with the searched ones set) is simulated on the paper's two
trajectories (or the file's ``[trajectory]``) with their sensor noise, on the nominal
model and on every corner of the uncertainty set (:mod:`~ehs_rt.commission.uncertainty`),
by :class:`ehs_rt.sim.batch.BatchSim`. Its score is sqrt(RMS1 RMS2) of e1 (one RMS with a
``[trajectory]``) on the nominal model (``objective = "worst"``: of the worst corner). It
counts only if it is smooth everywhere (ran to the end, no saturated command after
``saturation_after_s``, RMS of u[k] - u[k-1] after 1 s at most ``du_rms_max``, by
default the shipped design's lines on the nominal model and a little more in the
corners: :data:`DU_NOISY_NOMINAL`, :data:`DU_NOISY`), which
Optuna sees as a constraint, graded by how far from smooth it was. The nominal model and
the hardest corner run first: a candidate that is not smooth there fails at once, one
whose score is already no better than the best so far is pruned (the other corners can
only make it worse); the other corners run after that.

The trials are asked of Optuna ``[tune] batch`` at a time (ask and tell) and simulated as
one batch; the next batch is asked, and the last one told to the storage, while the
simulation runs (the kernel releases the GIL), so the storage and the sampler stay off
the critical path. The budget is trials: with one worker process (the default) the
sequence of trials, hence the result, is the same on any machine and under any load;
``timeout_s`` is only a guard, and a result reached under it says so.

A new study starts with structured trials (the start gains, a screen of the predictor
latency and the loop gains, the loop's gain moved from the inner loops to the outer one,
then a step either side of the best of them in every searched gain); then multivariate
TPE with the smoothness as its constraint; then a local refinement around the best
smooth candidate (an evolution strategy in the normalised search space whose step
shrinks while it finds nothing better).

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
import os
import socket
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ehs_rt.axis.config import AxisConfig
from ehs_rt.commission.uncertainty import (GROUPS, Side, TuneSettings, apply, corners,
                                           nominal_latency, search_space, uncertainty_box)
from ehs_rt.config import ConfigError
from ehs_rt.control.gains import ControllerGains
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.physics.sensor import DBC_POSITION_LSB_M, DBC_PRESSURE_LSB_PA, SensorParams
from ehs_rt.sim.tracking import DEFAULT_DURATION, Tracking

#: default study name in a storage
STUDY = "ehs-rt-tune"
#: plants a candidate runs on first: the nominal model and the hardest corner (a candidate
#: smooth there is usually smooth everywhere; one that is not fails at once)
FIRST_PLANTS = 2
#: the value of a trial that is not smooth everywhere [m]: this plus its violation, far
#: above any score
INFEASIBLE = 1.0
#: the screening trials of a new study: the predictor's latency x SCREEN_LATENCY (of the
#: nominal latency), k1 x SCREEN_LOOP[0], k2, k3, k4 x SCREEN_LOOP[1]
SCREEN_LATENCY = (1.0, 2.0, 3.0, 4.5)
SCREEN_LOOP = ((1.0, 0.6), (1.0, 0.6, 0.36, 0.22))
#: and the loop's gain moved outward: k1 x SCREEN_SHIFT[0], k2 and k3 x SCREEN_SHIFT[1]
#: (k4 and the look-ahead the start's), the predictor's latency x SCREEN_LATENCY[1:]
SCREEN_SHIFT = (1.5, (0.6, 0.36))
#: and step 4's command filter tau3 at the start's and at the other regime's: a low-pass
#: of the spool demand (a noisy sensor's) when the start passes it, and the reverse [1/s]
SCREEN_TAU3_LOW, SCREEN_TAU3_HIGH, SCREEN_TAU3_SPLIT = 60.0, 3000.0, 500.0
#: then the trials round the best of them: each gain x / DESIGN_STEP (log ranges) or
#: -/+ DESIGN_STEP_ABS of its range (linear ranges)
DESIGN_STEP = 1.5
DESIGN_STEP_ABS = 0.15
#: the local refinement: its first step (standard deviation, share of each normalised
#: range), the factor it shrinks by after a batch that found nothing better, the smallest
#: step before it starts again from REFINE_SIGMA0
REFINE_SIGMA0 = 0.03
REFINE_SHRINK = 0.7
REFINE_SIGMA_MIN = 0.004
#: candidates a kernel call simulates (a call ends when all of its candidates are out)
CHUNK = 2
#: SQLite: how long a worker waits for another one's lock [s] before it gives up (exit 2)
SQLITE_TIMEOUT_S = 60.0
#: a worker process checks this often [s] that its parent is alive (and ends if not)
PARENT_POLL_S = 0.5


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


def search_sensors(sensors: SensorParams, settings: TuneSettings) -> SensorParams:
    """The sensors the candidates are scored on: the axis file's ``[sensors]`` (its noise
    and LSBs: what ``identify`` estimated on a rig), with ``[tune] white_noise_m`` as the
    position noise when it is set (> 0)."""
    if settings.white_noise_m > 0.0:
        return sensors.replace(position_noise_m=settings.white_noise_m)
    return sensors


#: the smoothness rule's default limits on the RMS of the command's change after 1 s [V] in
#: the corners: a sensor without white noise, and one with it (the noise's own chatter
#: through a quiet design is 0.03-0.06 V at 0.5 um + 10 kPa: the limit the sensor-aware
#: design is held to over the robustness grid)
DU_QUIET, DU_NOISY = 0.02, 0.07
#: and on the nominal model, where the axis runs: the acceptance lines of the shipped
#: design on the nominal axis (0.01 V without white noise, 0.06 V on the default sensor),
#: so a tuned design is held to what the shipped one meets there, and a corner (a drifted
#: rig) may chatter a little more
DU_QUIET_NOMINAL, DU_NOISY_NOMINAL = 0.01, 0.06


def _noisy(sensors: SensorParams) -> bool:
    """White noise above one LSB (the bus's at least) of the position or of a pressure:
    below it is what identify cannot tell from the quantisation and a slow drift."""
    return (sensors.position_noise_m > max(sensors.position_lsb_m, DBC_POSITION_LSB_M)
            or sensors.pressure_noise_pa > max(sensors.pressure_lsb_pa, DBC_PRESSURE_LSB_PA))


def smooth_limits(sensors: SensorParams, settings: TuneSettings) -> tuple[float, float]:
    """The limits (nominal model, corners) [V]: ``[tune] du_rms_max`` for both, or (0)
    :data:`DU_QUIET_NOMINAL`, :data:`DU_QUIET` / :data:`DU_NOISY_NOMINAL`,
    :data:`DU_NOISY` by the sensors' white noise (noisy: above one LSB of the position or
    of a pressure)."""
    if settings.du_rms_max > 0.0:
        return settings.du_rms_max, settings.du_rms_max
    return (DU_NOISY_NOMINAL, DU_NOISY) if _noisy(sensors) else (DU_QUIET_NOMINAL, DU_QUIET)


def smooth_limit(sensors: SensorParams, settings: TuneSettings) -> float:
    """The corners' limit of :func:`smooth_limits`."""
    return smooth_limits(sensors, settings)[1]


@dataclass
class Evaluation:
    """A candidate on the nominal model (``corner 0``) and the corners it reached."""

    rms: np.ndarray            #: (corners, scenarios) [m], NaN where not simulated
    du: np.ndarray             #: (corners, scenarios) RMS of u[k] - u[k-1] after 1 s [V]
    smooth: np.ndarray         #: (corners, scenarios) bool
    progress: np.ndarray       #: (corners, scenarios) share of the run simulated
    sims: int
    error: str = ""            #: why the controller refused the gains

    def violation(self, du_max: float | np.ndarray) -> float:
        """How far from smooth, averaged over the runs (0: smooth everywhere), for the
        sampler to steer by: a run stopped early counts 1 + 9 x the share it did not
        reach, a complete one that is not smooth its command change's excess over
        ``du_max`` (one limit, or one per corner; relative, 1 at least, 10 at most), a run
        not simulated 10."""
        if self.error:
            return 100.0
        limit = np.reshape(du_max, (-1, 1)) if np.ndim(du_max) else du_max
        with np.errstate(invalid="ignore"):
            excess = np.clip(np.nan_to_num(self.du / limit - 1.0, nan=10.0), 1.0, 10.0)
        v = np.where(self.progress < 1.0, 1.0 + 9.0 * (1.0 - self.progress), excess)
        return float(np.mean(np.where(self.smooth, 0.0, v)))

    def scores(self) -> np.ndarray:
        """sqrt(RMS1 RMS2) (geometric mean over the scenarios) per corner [m]."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.exp(np.mean(np.log(self.rms), axis=1))


@dataclass
class Verdict:
    """What a trial's candidate came to: ``state`` "complete" (smooth everywhere:
    ``value`` its score), "infeasible" (``value`` INFEASIBLE + ``violation``), "pruned"
    (``bound``: its score can be no better than the best so far) or "error"."""

    state: str
    value: float
    violation: float
    bound: float = math.nan
    error: str = ""
    sims: int = 0


class _Plants:
    """Some of the corners, one :class:`BatchSim` per trajectory (``index``: the corners'
    places in the objective's list)."""

    def __init__(self, index: list[int], sims: list[BatchSim]) -> None:
        self.index = index
        self.sims = sims


class Objective:
    """The candidates' figures: gains -> :class:`Evaluation` (thread-safe: each call
    builds its own arrays)."""

    def __init__(self, axis: AxisConfig, settings: TuneSettings,
                 ranges: dict[str, tuple[float, float]],
                 fitted: Mapping[str, tuple[float, float]] | None = None,
                 controller: str = "cfvftc-adc") -> None:
        self.axis = axis
        self.settings = settings
        self.start = axis.gains
        self.latency = nominal_latency(settings, axis.gains)
        self.box: list[Side] = uncertainty_box(settings, fitted or {}, axis.model,
                                               axis.model_valve, self.latency)
        self.corners: list[Corner] = corners(self.box, axis.model, axis.model_valve,
                                             self.latency, axis.disturbance)
        self.space = search_space(settings, ranges, self.start)
        self.scenarios = scenarios(axis)
        # the shortest trajectory first: a candidate that is not smooth fails soonest
        self._order = sorted(range(len(self.scenarios)),
                             key=lambda j: self.scenarios[j].duration or DEFAULT_DURATION[
                                 self.scenarios[j].case])
        kw = dict(saturation_after_s=settings.saturation_after_s,
                  max_substep=settings.plant_substep_s)
        self.sensors = search_sensors(axis.sensors, settings)
        self.du_nominal, self.du_max = smooth_limits(self.sensors, settings)
        #: each corner's limit (the nominal model's first)
        self.du_limits = np.array([self.du_nominal] + [self.du_max] * (len(self.corners) - 1))
        tracks = [Tracking(sc.case, duration=sc.duration, reference=sc.reference,
                           sensors=self.sensors)
                  for sc in self.scenarios]

        def plants(index: list[int]) -> _Plants:
            cs = [self.corners[i] for i in index]
            return _Plants(index, [BatchSim(controller, axis.model, axis.model_valve, cs, tr,
                                            **kw) for tr in tracks])

        n_first = min(FIRST_PLANTS, len(self.corners))
        self._first = [plants(list(range(n_first)))]
        rest = list(range(n_first, len(self.corners)))
        # the other corners in one part per thread: a batch of few candidates still
        # keeps every thread busy
        parts = max(1, min(settings.threads, len(rest)))
        self._rest = [plants(rest[q::parts]) for q in range(parts)] if rest else []

    def fingerprint(self) -> str:
        """What the scores mean: nominal model and valve, corners, scenarios, search space,
        start gains, smoothness rule, sensor noise, plant sub-step (a hash)."""
        doc = {"model": asdict(self.axis.model), "valve": self.axis.model_valve.as_dict(),
               "corners": [(c.name, asdict(c.plant), c.valve.as_dict(), c.latency,
                            asdict(c.disturbance)) for c in self.corners],
               "scenarios": [(s.name, s.case, s.duration) for s in self.scenarios],
               "space": self.space, "start": asdict(self.start),
               "smooth": (self.du_nominal, self.du_max, self.settings.saturation_after_s),
               "objective": self.settings.objective,
               "horizon": "tied to tau3" if "horizon" not in self.space else "searched",
               "sensor": (self.sensors.as_dict(), self.settings.plant_substep_s)}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def gains(self, values: Mapping[str, float]) -> ControllerGains:
        """The start gains with the searched ``values`` set; with tau3 searched and the
        predictor's ``horizon`` not, the horizon follows tau3 (:func:`tied_horizon`)."""
        gains = apply(self.start, values)
        if "tau3" in values and "horizon" not in self.space:
            gains = replace(gains, horizon=tied_horizon(self.start, gains.tau3))
        return gains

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
        """The first trials of a new study: the start gains (the warm start) with the
        predictor's latency (and the reference's look-ahead, the same) x SCREEN_LATENCY of
        the nominal latency, the loop gains (k1; k2, k3, k4 together) x SCREEN_LOOP and
        tau3 at the start's and the other regime's (SCREEN_TAU3_*),
        those of them that are searched (within their ranges); the first is the start
        gains themselves. A slow valve wants more latency and look-ahead and less loop
        gain than a start designed for a fast one, and the search should know where the
        smooth region lies before it models it."""
        out = [self.start_values(self.start)]
        st = self.start

        def add(kw: dict[str, float], more: float) -> None:
            """The start with ``kw`` and the predictor ``more`` [s] ahead, if new."""
            kw["latency"] = st.latency + (0.0 if "horizon" in self.space else more)
            values = self.start_values(apply(st, {k: v for k, v in kw.items()
                                                  if k in self.space}))
            if values not in out:
                out.append(values)

        other = SCREEN_TAU3_HIGH if st.tau3 < SCREEN_TAU3_SPLIT else SCREEN_TAU3_LOW
        for t3, fd, f1, f2 in itertools.product((st.tau3, other), SCREEN_LATENCY, *SCREEN_LOOP):
            more = self.latency * (fd - 1.0)  # the predictor's and the look-ahead's
            lag = st.tau3 / t3  # the filter lags the horizon and the look-ahead cover
            kw = {"horizon": tied_horizon(st, t3) + more,
                  "lookahead": st.latency + max(st.lookahead - st.latency, 0.0) * lag + more,
                  "k1": st.k1 * f1, "tau3": t3}
            kw.update({k: getattr(st, k) * f2 for k in ("k2", "k3", "k4")})
            add(kw, more)
        # a heavier or softer plant (a lower hydraulic resonance) is excited by the inner
        # loops: their gain moved to the outer one, the reference's look-ahead kept
        for fd, f23 in itertools.product(SCREEN_LATENCY[1:], SCREEN_SHIFT[1]):
            more = self.latency * (fd - 1.0)
            add({"horizon": st.horizon + more, "k1": st.k1 * SCREEN_SHIFT[0],
                 "k2": st.k2 * f23, "k3": st.k3 * f23}, more)
        return out

    def to_unit(self, values: Mapping[str, float]) -> np.ndarray:
        """Searched values -> the normalised space [0, 1]^d (log ranges in log)."""
        z = []
        for name, (lo, hi, log) in self.space.items():
            v = min(max(values[name], lo), hi)
            z.append(0.0 if hi == lo else (math.log(v / lo) / math.log(hi / lo) if log
                                           else (v - lo) / (hi - lo)))
        return np.array(z)

    def from_unit(self, z: np.ndarray) -> dict[str, float]:
        """The inverse of :meth:`to_unit` (``z`` clipped to [0, 1])."""
        out = {}
        for zi, (name, (lo, hi, log)) in zip(np.clip(z, 0.0, 1.0), self.space.items()):
            out[name] = float(lo * (hi / lo) ** zi if log else lo + (hi - lo) * zi)
            out[name] = min(max(out[name], lo), hi)
        return out

    def _run(self, parts: Sequence[_Plants], gains: Sequence[ControllerGains | None],
             stop_dead: bool) -> list[Evaluation]:
        """The candidates on the corners of ``parts`` (in parallel threads: the kernel
        releases the GIL), each trajectory in turn (the shortest first); with
        ``stop_dead`` a candidate stops at its first run that is not smooth (its other
        figures stay NaN, not smooth). ``None``: a candidate not simulated."""
        du_max = self.du_max
        nb = len(gains)
        nc = sum(len(p.index) for p in parts)
        ns = len(self.scenarios)
        col = {c: q for q, c in enumerate(i for p in parts for i in p.index)}
        rms, du = np.full((nb, nc, ns), np.nan), np.full((nb, nc, ns), np.nan)
        prog, smooth = np.zeros((nb, nc, ns)), np.zeros((nb, nc, ns), bool)
        sims, errors = np.zeros(nb, int), [""] * nb
        alive = [b for b in range(nb) if gains[b] is not None]
        for j in self._order:
            if not alive:
                break
            # (part, candidates) tasks over the threads: a few candidates a kernel call,
            # so a call whose candidates are all out (stop_dead) ends early
            chunks = [alive[q:q + CHUNK] for q in range(0, len(alive), CHUNK)]
            tasks = [(part, ch) for part in parts for ch in chunks]

            def one(task: tuple[_Plants, list[int]], j: int = j) -> Any:
                part, ch = task
                return part.sims[j].run([gains[b] for b in ch],  # type: ignore[misc]
                                        stop_dead=stop_dead,
                                        threads=1, du_max=du_max)

            results = list(self._pool().map(one, tasks))
            for (part, ch), r in zip(tasks, results):
                cols = [col[i] for i in part.index]
                sm = r.smooth(self.du_limits[part.index])
                for q, b in enumerate(ch):
                    errors[b] = errors[b] or r.errors[q]
                    if r.feasible[q]:
                        sims[b] += len(cols)
                    rms[b, cols, j] = r.rms[q]
                    du[b, cols, j] = r.du_rms_after_1s[q]
                    smooth[b, cols, j] = sm[q]
                    prog[b, cols, j] = r.progress[q]
            if stop_dead:
                alive = [b for b in alive if not errors[b] and smooth[b, :, j].all()]
        return [Evaluation(rms[b], du[b], smooth[b], prog[b], int(sims[b]), errors[b])
                for b in range(nb)]

    def _pool(self) -> ThreadPoolExecutor:
        """This process's simulation threads (``[tune] threads``; made again in a forked
        worker, which has none of its parent's threads)."""
        if getattr(self, "_pool_pid", None) != os.getpid():
            self._threads = ThreadPoolExecutor(self.settings.threads,
                                               thread_name_prefix="tune-sim")
            self._pool_pid = os.getpid()
        return self._threads

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("_threads", "_pool_pid")}

    def nominal(self, gains: ControllerGains, stop_dead: bool = True) -> Evaluation:
        """The candidate on the nominal model and the hardest corner (:data:`FIRST_PLANTS`;
        row 0 is the nominal model)."""
        return self._run(self._first, [gains], stop_dead)[0]

    def everywhere(self, gains: ControllerGains, first: Evaluation | None = None,
                   stop_dead: bool = True) -> Evaluation:
        """The candidate on the nominal model (``first`` if already run) and every corner."""
        first = first or self.nominal(gains, stop_dead)
        if not self._rest:
            return first
        return _joined(first, self._run(self._rest, [gains], stop_dead)[0], self._rest)

    def score(self, ev: Evaluation) -> float:
        """The objective's value of a complete evaluation (:data:`INFEASIBLE` if it is not
        smooth everywhere): the nominal model's score, or with ``objective = "worst"``
        the worst (largest) of every corner's."""
        if ev.error or not ev.smooth.all():
            return INFEASIBLE
        s = ev.scores()
        return float(s[0] if self.settings.objective == "nominal" else np.max(s))

    def evaluate(self, gains: Sequence[ControllerGains | str], best: float) -> list[Verdict]:
        """A batch of candidates (a string: why its gains were refused): each on the
        nominal model and the hardest corner, then those smooth there whose score can
        still beat ``best`` on every other corner, all in one batch."""
        first = self._run(self._first, [None if isinstance(g, str) else g for g in gains],
                          True)
        out: list[Verdict | None] = [None] * len(gains)
        todo = []
        for b, (g, ev) in enumerate(zip(gains, first)):
            if isinstance(g, str) or ev.error:
                out[b] = Verdict("error", INFEASIBLE + 100.0, 100.0,
                                 error=g if isinstance(g, str) else ev.error, sims=ev.sims)
            elif not ev.smooth.all():
                v = ev.violation(self.du_limits[:ev.du.shape[0]])
                out[b] = Verdict("infeasible", INFEASIBLE + v, v, sims=ev.sims)
            else:
                sc = ev.scores()  # a bound: the other corners can only make it worse
                bound = float(sc[0] if self.settings.objective == "nominal" else np.max(sc))
                if bound >= best or not self._rest:
                    out[b] = (Verdict("pruned", math.nan, 0.0, bound, sims=ev.sims)
                              if bound >= best and self._rest else
                              Verdict("complete", self.score(ev), 0.0, bound, sims=ev.sims))
                else:
                    todo.append(b)
        if todo:
            rest = self._run(self._rest, [gains[b] for b in todo], True)  # type: ignore[misc]
            for b, ev in zip(todo, rest):
                whole = _joined(first[b], ev, self._rest)
                v = whole.violation(self.du_limits)
                out[b] = (Verdict("complete", self.score(whole), 0.0, sims=whole.sims)
                          if v == 0.0 else
                          Verdict("infeasible", INFEASIBLE + v, v, sims=whole.sims))
        return out  # type: ignore[return-value]


def tied_horizon(start: ControllerGains, tau3: float) -> float:
    """The predictor's horizon beyond the latency [s] for a command filter ``tau3`` [1/s]:
    the start's horizon x start.tau3 / tau3 (it covers the filter's lag 1 / tau3, as
    :func:`~ehs_rt.control.gains.design_gains` makes it, horizon_lag / tau3), so a quiet
    sensor's fast filter is not held to a noisy one's long horizon."""
    return start.horizon * start.tau3 / tau3


def _joined(first: Evaluation, rest: Evaluation, parts: Sequence[_Plants]) -> Evaluation:
    """``first`` (the first plants) and ``rest`` (the other corners, in ``parts``' order)
    as one evaluation in the objective's corner order."""
    order = [i for p in parts for i in p.index]
    n = first.rms.shape[0] + len(order)
    rows = list(range(first.rms.shape[0])) + order
    inv = np.argsort(rows)
    cat = {k: np.vstack((getattr(first, k), getattr(rest, k)))[inv]
           for k in ("rms", "du", "smooth", "progress")}
    assert cat["rms"].shape[0] == n
    return Evaluation(cat["rms"], cat["du"], cat["smooth"], cat["progress"],
                      first.sims + rest.sims, first.error or rest.error)


# ---- the storage ----------------------------------------------------------------------
class StorageFault(ConfigError):
    """The study's storage failed (a corrupt file, a lock held too long, a lost server):
    one line naming the storage and the cause (exit 2)."""


def _cause(exc: BaseException) -> str:
    """The innermost cause's first line (the driver's own words)."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        nxt = exc.__cause__ or exc.__context__
        if nxt is None or nxt is exc:
            break
        exc = nxt
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if text.startswith("(") and ") " in text:  # SQLAlchemy's "(sqlite3.X) words"
        text = text.split(") ", 1)[1]
    return text


def storage_fault(url: str, exc: BaseException) -> StorageFault:
    """The one-line error of a storage failure (``database is locked`` says how long it
    waited)."""
    why = _cause(exc)
    if "locked" in why:
        why += f" (another process held it for more than {SQLITE_TIMEOUT_S:g} s)"
    return StorageFault(f"study storage {url!r}: {why}")


def _storage_errors() -> tuple[type[BaseException], ...]:
    import optuna

    kinds: list[type[BaseException]] = [optuna.exceptions.StorageInternalError]
    try:
        import sqlalchemy.exc

        kinds.append(sqlalchemy.exc.SQLAlchemyError)
    except ImportError:  # pragma: no cover - optuna needs it
        pass
    import sqlite3

    kinds += [sqlite3.Error, OSError, json.JSONDecodeError]
    return tuple(kinds)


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
        storage = _rdb_storage(url)
        if url.startswith("sqlite"):
            _fast_sqlite(storage.engine)
        return storage
    except Exception as exc:  # noqa: BLE001 - any driver's error: one line, exit 2
        msg = _cause(exc)
        raise ConfigError(f"--storage {url!r} cannot be opened: {msg}") from None


#: what the loser of two processes creating one new database at once is told while the
#: winner writes the schema (Optuna's alembic_version row, its tables)
_SCHEMA_RACE = ("UNIQUE constraint failed", "already exists")


def _rdb_storage(url: str, attempts: int = 5) -> Any:
    """Optuna's RDB storage of ``url``; opened again (after 0.2, 0.4, ... s) when another
    process was creating the same new database's schema at that moment."""
    import optuna

    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=(
                {"connect_args": {"timeout": SQLITE_TIMEOUT_S}} if url.startswith("sqlite")
                else None))
        except Exception as exc:  # noqa: BLE001 - any driver's words for the race
            if attempt == attempts - 1 or not any(w in str(exc) for w in _SCHEMA_RACE):
                raise
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")  # pragma: no cover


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


# ---- the run --------------------------------------------------------------------------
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


def _owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_stale(study: Any) -> int:
    """Fail the trials left RUNNING by a ``tune`` process of this machine that is gone
    (killed: its trials can never be told); those of live processes, or of other
    machines, stay. Returns how many were failed."""
    import optuna

    host = socket.gethostname()
    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        owner = str(t.user_attrs.get("owner", ""))
        h, _, pid = owner.rpartition(":")
        if h == host and pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
            n += 1
    return n


def _given_sampler() -> Any:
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


def _tpe(s: TuneSettings, seed: int) -> Any:
    """Multivariate TPE seeded ``seed``, the smoothness its constraint (``trial.constraints``),
    the trials being simulated seen as bad (constant liar) so a batch spreads out."""
    import optuna

    if s.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                      n_startup_trials=10)


class _Mirror(threading.Thread):
    """The persistent storage's side of a run, in a thread of its own: it adds each
    finished trial of the in-memory study to the storage (one transaction a trial) and
    reads back the trials other processes added, so neither the storage's commits nor its
    reads are on the sampler's or the simulation's path. A storage error is kept and
    raised in the run's thread (:meth:`check`)."""

    def __init__(self, study: Any, owner: str) -> None:
        super().__init__(name="tune-storage", daemon=True)
        import queue

        self.study = study
        self.owner = owner
        self.todo: Any = queue.Queue()
        self.incoming: list[Any] = []
        self.seen: set[int] = set()
        self.total = 0
        self.error: BaseException | None = None
        self._lock = threading.Lock()

    def run(self) -> None:
        while True:
            item = self.todo.get()
            if item is None:
                return
            if self.error is not None:
                continue
            try:
                for frozen in item:
                    self.study.add_trial(frozen)
                self.pull()
            except BaseException as exc:  # noqa: BLE001 - raised in the run's thread
                self.error = exc

    def pull(self) -> None:
        """The storage's finished trials not seen yet and not this process's own."""
        import optuna

        states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
                  optuna.trial.TrialState.FAIL)
        trials = self.study.get_trials(deepcopy=False, states=states)
        new = [t for t in trials if t.number not in self.seen]
        with self._lock:
            for t in new:
                self.seen.add(t.number)
                if t.user_attrs.get("owner") != self.owner:
                    self.incoming.append(t)
            self.total = len(trials)

    def take(self) -> list[Any]:
        with self._lock:
            out, self.incoming = self.incoming, []
        return out

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Write what is queued and stop."""
        self.todo.put(None)
        self.join()
        self.check()


def _copy(trial: Any, owner: str) -> Any:
    """A finished in-memory trial as a new trial of another storage (its owner marked)."""
    import optuna

    return optuna.trial.create_trial(
        state=trial.state, value=trial.value if trial.state.name == "COMPLETE" else None,
        params=trial.params, distributions=trial.distributions,
        user_attrs={**trial.user_attrs, "owner": owner}, system_attrs=trial.system_attrs,
        intermediate_values=trial.intermediate_values)


class _Runner:
    """One process's side of the study. The sampler works on an in-memory copy of the
    study (the storage's finished trials, then this process's own as they are told);
    :class:`_Mirror` writes them to the storage and brings in the other processes'. A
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
        self._given = _given_sampler()
        self._owner = _owner()
        self._asked: list[Any] = []
        self.mem = optuna.create_study(storage=optuna.storages.InMemoryStorage(),
                                       direction="minimize", sampler=self._given)
        self._mirror: _Mirror | None = None
        self.told: Any = None  # a shared counter of this run's trials (multiprocessing.Value)
        self._seen: set[int] = set()
        self._bring_in(self._new_mirror(start=False))
        self.best = _best_value(self.mem)

    def _new_mirror(self, start: bool = True) -> _Mirror:
        m = _Mirror(self.study, self._owner)
        m.seen = self._seen
        m.pull()
        if start:
            m.start()
        return m

    def _bring_in(self, mirror: _Mirror) -> None:
        """The other processes' new trials into the in-memory study."""
        new = mirror.take()
        if new:
            self.mem.add_trials([_copy(t, str(t.user_attrs.get("owner", ""))) for t in new])
            self.best = min(getattr(self, "best", INFEASIBLE), _best_value(self.mem))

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
        self._mirror.todo.put([_copy(t, self._owner) for t in told])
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
        sampler = _tpe(self.objective.settings, self.seed)
        self.run(n, lambda k: [None] * k, sampler)

    def refine(self, n: int) -> None:
        """``n`` trials of a local evolution strategy round the best smooth candidate (the
        study's, else the least infeasible): each batch draws round the centre with a step
        of REFINE_SIGMA0 of each normalised range; the centre moves to a better candidate,
        the step shrinks by REFINE_SHRINK after a batch that found none (and starts again
        below REFINE_SIGMA_MIN)."""
        obj = self.objective
        centre = self.best_params or _best_params(self.mem) or obj.start_values(obj.start)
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


def _work(objective: Objective, url: str, study_name: str, seed: int, n_trials: int,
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
    runner = _Runner(objective, study, url, sims, n_trials, deadline, seed)
    runner.told = told
    try:
        _sample(runner, n_trials)
    except _storage_errors() as exc:
        print(f"ehs-rt tune: worker {os.getpid()}: {storage_fault(url, exc)}", file=sys.stderr)
        runner.fail_asked()
        os._exit(2)


def _sample(runner: _Runner, n: int) -> None:
    """``n`` sampler trials: TPE, then the refinement (``[tune] refine_share`` of them)."""
    n_refine = int(round(n * runner.objective.settings.refine_share))
    runner.tpe(n - n_refine)
    if n_refine and not runner.guard_hit:
        runner.refine(n_refine)


def _finished(study: Any) -> int:
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
              optuna.trial.TrialState.FAIL)
    return len(study.get_trials(deepcopy=False, states=states))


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
    except _storage_errors() as exc:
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
    except _storage_errors():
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
    runner = _Runner(objective, study, url, sims, s.trials, deadline, s.seed, progress)
    runner.told = told
    workers: list[Any] = []
    try:
        if not study.trials:  # structured trials first, here
            runner.structured()
            if log is not None:
                best = _best_trial(study)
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
                       target=_work, args=(objective, url, study_name, s.seed + w, shares[w],
                                           deadline, sims, told, os.getpid()), daemon=True)
                   for w in range(1, s.workers) if shares[w] > 0]
        for proc in workers:
            proc.start()
        if shares[0] > 0 and not runner.guard_hit:
            _sample(runner, shares[0])
        while any(proc.is_alive() for proc in workers):
            for proc in workers:
                proc.join(timeout=1.0)
            if progress is not None:
                progress(told.value, len(study.trials), _best_value(study))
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
    best = _best_trial(study)
    run = told.value
    return TuneOutcome(objective.gains(best.params) if best is not None else None,
                       best.value if best else math.inf, best.number if best else None,
                       len(study.trials), run, len(_feasible(study)), int(sims.value),
                       time.perf_counter() - t0, goal=s.trials,
                       guard_hit=runner.guard_hit or run < s.trials, stale_failed=stale)


def _stop(workers: Sequence[Any]) -> None:
    for proc in workers:
        if proc.is_alive():
            proc.terminate()
        proc.join()


def _feasible(study: Any) -> list[Any]:
    import optuna

    return [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
            if t.value is not None and math.isfinite(t.value)
            and all(v <= 0.0 for v in t.constraints.values())]


def _best_trial(study: Any) -> Any:
    done = _feasible(study)
    return min(done, key=lambda t: (t.value, t.number)) if done else None


def _best_value(study: Any) -> float:
    best = _best_trial(study)
    return best.value if best is not None else INFEASIBLE


def _best_params(study: Any) -> dict[str, float] | None:
    best = _best_trial(study)
    return dict(best.params) if best is not None else None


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
