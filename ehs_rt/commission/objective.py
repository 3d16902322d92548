"""The objective of ``ehs-rt tune``: gains -> their figures on the uncertainty set.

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

The structured first trials of a new study (:meth:`Objective.screen`,
:meth:`Objective.design`) are built here, from the start gains and the search space.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ehs_rt.axis.config import AxisConfig
from ehs_rt.commission.uncertainty import (GROUPS, Side, TuneSettings, apply, corners,
                                           nominal_latency, search_space, uncertainty_box)
from ehs_rt.control.gains import ControllerGains
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.physics.sensor import DBC_POSITION_LSB_M, DBC_PRESSURE_LSB_PA, SensorParams
from ehs_rt.sim.tracking import DEFAULT_DURATION, Tracking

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
#: candidates a kernel call simulates (a call ends when all of its candidates are out)
CHUNK = 2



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
