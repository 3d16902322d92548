"""Batched offline simulation: many gain sets on many true plants in one compiled call.

A batch is B candidate gain sets x C corners (a corner: the true plant, its valve, its
disturbance and the bus latency) on one trajectory with one sensor noise. It is one
controller block of B*C rows (each candidate's packed row, reset as ``simulate`` resets
it, repeated over the corners: the step kernels run every row with its own gains and
nominal model) and B*C plant axes with their own parameters, valves and disturbances.
:func:`run_batch` steps them together with the pieces of the offline sim's loop
(:func:`ehs_rt.sim.loop.write_inputs`, the control step, :func:`ehs_rt.sim.loop.hold_period`),
so each axis is exactly what ``ehs-rt sim`` computes for it; axes of one latency are
contiguous and advanced together. Instead of recording every channel it accumulates the
figures a search needs per axis: the RMS of e1 = x1 - x1d, the RMS of the command's
sample-to-sample change after 1 s, the share of saturated commands after 0.5 s.

The kernel releases the GIL: :meth:`BatchSim.run` with ``threads=2`` splits the candidates
over two threads that run on two cores. ``stop_dead`` ends a candidate's simulation once
any of its corners saturates after 0.5 s or goes non-finite (it can no longer count as
smooth), and the call as soon as every candidate is out.

    batch = BatchSim("cfvftc-adc", model, model_valve, corners, Tracking(case=1))
    res = batch.run([gains_a, gains_b], threads=2)
    res.rms              # (2, len(corners)) m
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.config import ConfigError
from ehs_rt.control import make_controller
from ehs_rt.control.gains import ControllerGains
from ehs_rt.control.kernel import control_step
from ehs_rt.control.state import NB, NS, S_HAVE_X3, S_HAVE_Y, S_U
from ehs_rt.control.gains import NG
from ehs_rt.physics.params import (P_UMAX, DisturbanceParams, PlantParams, pack_disturbance,
                                   pack_params)
from ehs_rt.physics.sensor import measure, pack_sensor, x3_per_pa
from ehs_rt.physics.valve import ValveParams, pack_valve
from ehs_rt.sim.loop import delay_split, hold_period, write_inputs
from ehs_rt.sim.tracking import Tracking

# columns of the per-axis figures (n_axes, NM)
(M_SUM_E2, M_N_E, M_MAX_E, M_SUM_DU2, M_N_DU, M_N_SAT, M_N_LATE, M_FINITE, M_STEPS) = range(9)
NM = 9
#: a command within this fraction of u_max counts as saturated
SAT_TOL = 1e-9


@dataclass(frozen=True)
class Corner:
    """One true plant of a batch: parameters, valve, latency D [s], disturbance."""

    name: str
    plant: PlantParams
    valve: ValveParams
    latency: float
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)


@njit(nogil=True)
def run_batch(kind, block, T, x, spool, pparams, vparams, dist, max_substep, sensor, per_pa,
              noise, x1d, x1d_dot, group_start, delay_n, delay_r, candidate, n_candidates,
              k_sat, k_du, stop_dead, du_dead, out):
    """Run ``noise.shape[0]`` periods of every axis; accumulate the figures in ``out``
    (n_axes, NM), zeroed by the caller except ``M_FINITE`` (1.0). ``sensor``, ``per_pa``
    and ``noise`` (n_steps, NNOISE) are the sensors (:func:`ehs_rt.sim.loop.write_inputs`).

    Axes ``group_start[g] .. group_start[g + 1] - 1`` share the latency ``delay_n[g] T +
    delay_r[g]``; ``candidate[i]`` is axis i's gain set (0 .. n_candidates - 1). Saturation
    counts from period ``k_sat``, the command's change from ``k_du``; with ``stop_dead``
    a candidate is out once an axis saturates after ``k_sat``, goes non-finite or its sum
    of squared command changes passes ``du_dead`` (its RMS over the run can then only end
    above the limit), and the run ends when all are out."""
    n_steps = noise.shape[0]
    na = x.shape[0]
    n_groups = group_start.shape[0] - 1
    hist = np.zeros((int(delay_n.max()) + 2, na))
    L = hist.shape[0]
    u = block[:, S_U]
    cstate = block[:, :NS]
    cstate[:, S_HAVE_Y] = 1.0
    cstate[:, S_HAVE_X3] = 1.0
    ua = np.zeros(na)
    u_prev = np.zeros(na)
    dead = np.zeros(n_candidates, np.bool_)
    n_dead = 0
    for k in range(n_steps):
        t = k * T
        write_inputs(cstate, x, noise[k], pparams, sensor, per_pa, x1d[k], x1d_dot[k])
        for i in range(na):
            if dead[candidate[i]]:
                continue  # its figures stay as they were when it stopped
            e = x[i, 0] - x1d[k]
            o = out[i]
            o[M_SUM_E2] += e * e
            o[M_N_E] += 1.0
            if abs(e) > o[M_MAX_E]:
                o[M_MAX_E] = abs(e)
        control_step(kind, block)
        for i in range(na):
            ui = u[i]
            hist[k % L, i] = ui
            c = candidate[i]
            if dead[c]:
                continue
            o = out[i]
            bad = False
            if k >= k_du and k >= 1:
                du = ui - u_prev[i]
                o[M_SUM_DU2] += du * du
                o[M_N_DU] += 1.0
                bad = o[M_SUM_DU2] > du_dead
            u_prev[i] = ui
            if k >= k_sat and abs(ui) >= block[i, NS + NG + P_UMAX] * (1.0 - SAT_TOL):
                o[M_N_SAT] += 1.0
                bad = True
            if k >= k_sat:
                o[M_N_LATE] += 1.0
            if not (math.isfinite(ui) and math.isfinite(x[i, 0])):
                o[M_FINITE] = 0.0
                bad = True
            o[M_STEPS] = k + 1.0
            if bad and stop_dead:
                dead[c] = True
                n_dead += 1
        for g in range(n_groups):
            a, b = group_start[g], group_start[g + 1]
            hold_period(x[a:b], spool[a:b], hist[:, a:b], k, t, T, delay_n[g], delay_r[g],
                        ua[a:b], pparams[a:b], vparams[a:b], dist[a:b],
                        max_substep)
        if stop_dead and n_dead == n_candidates:
            break


@dataclass
class BatchResult:
    """Figures per (candidate, corner); a candidate whose controller could not be built
    (``feasible`` False, ``errors`` says why) has NaN figures."""

    rms: np.ndarray                    #: RMS of e1 over the run [m]
    max_abs: np.ndarray                #: max |e1| [m]
    du_rms_after_1s: np.ndarray        #: RMS of u[k] - u[k-1] after 1 s [V]
    saturated_after: np.ndarray        #: share of saturated commands after 0.5 s
    finite: np.ndarray                 #: bool, nothing diverged
    completed: np.ndarray              #: bool, ran the whole trajectory (not stopped dead)
    progress: np.ndarray               #: share of the trajectory run (1.0: completed)
    feasible: np.ndarray               #: bool (B,)
    errors: list[str]
    sims: int                          #: (candidate, corner) runs simulated
    seconds: float                     #: wall time of the kernel calls

    def smooth(self, du_max: float | np.ndarray) -> np.ndarray:
        """(B, C) bool: ran to the end, finite, never saturated after 0.5 s, RMS of the
        command's change after 1 s at most ``du_max`` [V] (one limit, or one per corner)."""
        return (self.completed & self.finite & (self.saturated_after == 0.0)
                & (self.du_rms_after_1s <= du_max))


class BatchSim:
    """B gain sets x C corners on one trajectory (see the module doc).

    :param controller: a name of :data:`ehs_rt.control.CONTROLLERS`.
    :param model: the controllers' nominal plant; ``model_valve`` their nominal valve.
    :param corners: the true plants.
    :param tracking: the trajectory (the paper case's without ``reference``), horizon,
        rate and sensors of every run, as :func:`ehs_rt.sim.run.simulate` takes them.
    :param saturation_after_s: [s] the saturated share counts from this time on.
    :param du_after_s: [s] the RMS of the command's change counts from this time on.
    :param max_substep: [s] the longest RK4 sub-step of the plants.
    """

    def __init__(self, controller: str, model: PlantParams, model_valve: ValveParams,
                 corners: Sequence[Corner], tracking: Tracking = Tracking(),
                 saturation_after_s: float = 0.5, du_after_s: float = 1.0,
                 max_substep: float = 1e-4) -> None:
        if not corners:
            raise ConfigError("a batch needs at least one corner")
        self.controller = controller
        self.model = model
        self.model_valve = model_valve
        self.corners = list(corners)
        self.case = tracking.case
        self.T = tracking.period_s
        self.duration = tracking.duration_s
        signals = tracking.signals()
        self.x1d, self.x1d_dot, self.noise = signals.x1d, signals.x1d_dot, signals.noise
        self.sensor = pack_sensor(tracking.sensors)
        self.per_pa = x3_per_pa(model)  # the nominal A / m, as the daemon computes x3
        rate = tracking.rate
        self.k_sat = int(math.ceil(saturation_after_s * rate - 1e-9))
        self.k_du = int(math.ceil(du_after_s * rate - 1e-9))
        self.max_substep = max_substep
        # the corners in latency groups (axes of one latency are contiguous)
        lats = sorted({c.latency for c in self.corners})
        self.groups = [[j for j, c in enumerate(self.corners) if c.latency == lat] for lat in lats]
        self.order = [j for g in self.groups for j in g]
        splits = [delay_split(lat, self.T) for lat in lats]
        self.delay_n = np.array([s[0] for s in splits], dtype=np.int64)
        self.delay_r = np.array([s[1] for s in splits], dtype=float)
        ordered = [self.corners[j] for j in self.order]
        self._pparams = pack_params([c.plant for c in ordered], len(ordered))
        self._vparams = pack_valve([c.valve for c in ordered], len(ordered))
        self._dist = pack_disturbance([c.disturbance for c in ordered], len(ordered))

    def controller_row(self, gains: ControllerGains) -> np.ndarray:
        """The candidate's block row (NB,), reset as ``simulate`` resets its controller.

        :raises ConfigError: gains the controller refuses (e.g. an unstable observer)."""
        ctrl = make_controller(self.controller, n_axes=1, T=self.T, model=self.model,
                               gains=gains, valve=self.model_valve)
        x0 = np.array([self.x1d[0], 0.0, 0.0])
        y0, x3_0 = measure(x0, self.noise[0], self._pparams[0], self.sensor, self.per_pa)
        ctrl.reset(np.array([y0]), np.array([x3_0]))
        return ctrl.block[0].copy()

    def _arrays(self, rows: list[np.ndarray]):
        """Block and plant arrays of candidates ``rows``: axis order group, candidate,
        corner of the group."""
        nb, nc = len(rows), len(self.corners)
        na = nb * nc
        block = np.zeros((na, NB))
        idx = np.zeros(na, dtype=np.int64)      # into the ordered corners
        cand = np.zeros(na, dtype=np.int64)
        starts = [0]
        i = 0
        pos = 0
        for g in self.groups:
            for b in range(nb):
                for q in range(len(g)):
                    block[i] = rows[b]
                    idx[i] = pos + q
                    cand[i] = b
                    i += 1
            pos += len(g)
            starts.append(i)
        x = np.zeros((na, 3))
        x[:, 0] = self.x1d[0]
        return (block, x, np.zeros((na, 2)), np.ascontiguousarray(self._pparams[idx]),
                np.ascontiguousarray(self._vparams[idx]), np.ascontiguousarray(self._dist[idx]),
                np.array(starts, dtype=np.int64), cand, idx)

    def _run_chunk(self, rows: list[np.ndarray], stop_dead: bool,
                   du_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        block, x, spool, pp, vp, dist, starts, cand, idx = self._arrays(rows)
        out = np.zeros((x.shape[0], NM))
        out[:, M_FINITE] = 1.0
        kind = 1 if self.controller == "pid" else 0
        n_du = max(self.noise.shape[0] - max(self.k_du, 1), 1)
        du_dead = du_max * du_max * n_du if math.isfinite(du_max) else math.inf
        per_pa = np.full(x.shape[0], self.per_pa)
        run_batch(kind, block, self.T, x, spool, pp, vp, dist, self.max_substep, self.sensor,
                  per_pa, self.noise, self.x1d, self.x1d_dot, starts, self.delay_n,
                  self.delay_r, cand,
                  len(rows), self.k_sat, self.k_du, stop_dead, du_dead, out)
        return out, cand, idx

    def run(self, gains: Sequence[ControllerGains], stop_dead: bool = False,
            threads: int = 1, du_max: float = math.inf) -> BatchResult:
        """Simulate every candidate on every corner (``threads`` kernel calls in parallel,
        the candidates split between them). With ``stop_dead``, a candidate stops at its
        first saturation after 0.5 s, non-finite value, or once the RMS of its command's
        change after 1 s must end above ``du_max`` [V]."""
        nb, nc = len(gains), len(self.corners)
        rows, ok, errors = [], np.zeros(nb, bool), [""] * nb
        for b, g in enumerate(gains):
            try:
                rows.append(self.controller_row(g))
                ok[b] = True
            except ConfigError as exc:
                errors[b] = str(exc)
        live = np.flatnonzero(ok)
        shape = (nb, nc)
        figs = {k: np.full(shape, np.nan) for k in ("rms", "max", "du", "sat")}
        finite = np.zeros(shape, bool)
        progress = np.zeros(shape)
        n_threads = max(1, min(threads, len(rows)))
        chunks = [list(range(j, len(rows), n_threads)) for j in range(n_threads)] if rows else []
        t0 = time.perf_counter()
        if n_threads > 1:
            with ThreadPoolExecutor(n_threads) as pool:
                results = list(pool.map(
                    lambda ch: self._run_chunk([rows[j] for j in ch], stop_dead, du_max), chunks))
        else:
            results = [self._run_chunk([rows[j] for j in ch], stop_dead, du_max) for ch in chunks]
        seconds = time.perf_counter() - t0
        n_steps = self.noise.shape[0]
        for ch, (out, cand, idx) in zip(chunks, results):
            for i in range(out.shape[0]):
                b = live[ch[cand[i]]]
                c = self.order[idx[i]]
                o = out[i]
                figs["rms"][b, c] = math.sqrt(o[M_SUM_E2] / o[M_N_E]) if o[M_N_E] else math.nan
                figs["max"][b, c] = o[M_MAX_E]
                figs["du"][b, c] = math.sqrt(o[M_SUM_DU2] / o[M_N_DU]) if o[M_N_DU] else math.nan
                figs["sat"][b, c] = o[M_N_SAT] / o[M_N_LATE] if o[M_N_LATE] else 0.0
                finite[b, c] = o[M_FINITE] != 0.0
                progress[b, c] = o[M_STEPS] / n_steps
        return BatchResult(figs["rms"], figs["max"], figs["du"], figs["sat"], finite,
                           progress == 1.0, progress, ok, errors, len(rows) * nc, seconds)
