"""Offline closed-loop simulation: :func:`simulate` one controller on one case.

    from ehs_rt.sim import simulate
    res = simulate("cfvftc-adc", case=1, rate=1000.0, latency=0.4e-3)
    res.metrics["rms"]        # m, of e1 = x1 - x1d (true position)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ehs_rt.axis.config import AxisConfig, axis_config
from ehs_rt.config import ConfigError
from ehs_rt.control import make_controller
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.plant import Plant
from ehs_rt.physics.sensor import NNOISE, SensorParams, measure, pack_sensor, x3_per_pa
from ehs_rt.physics.valve import ValveParams
from ehs_rt.reference import Reference
from ehs_rt.sim.loop import CHANNELS, NREC, R_X1, R_U, delay_split, run_loop, run_loop_python
from ehs_rt.sim.metrics import limit_cycle_index, tracking_metrics
from ehs_rt.sim.tracking import Tracking

@dataclass
class SimResult:
    """Samples at t_k = k T of one run (axis 0) and its metrics."""

    case: int
    controller: str
    rate_hz: float
    duration_s: float
    latency_s: float
    t: np.ndarray
    x1d: np.ndarray
    x1d_dot: np.ndarray
    rec: np.ndarray  # (n_steps, n_axes, NREC), channels ehs_rt.sim.loop.CHANNELS (xv: spool [V])
    u_max: float
    loop_s: float = 0.0  # wall time of the closed loop itself [s] (JIT load excluded)
    metrics: dict[str, float] = field(default_factory=dict)
    valve: ValveParams = field(default_factory=ValveParams)  # the true valve
    sensors: SensorParams = field(default_factory=SensorParams)  # the sensors

    def channel(self, name: str, axis: int = 0) -> np.ndarray:
        """One recorded channel (see ``ehs_rt.sim.loop.CHANNELS``) of one axis."""
        return self.rec[:, axis, CHANNELS.index(name)]

    @property
    def e1(self) -> np.ndarray:
        """True tracking error x1 - x1d [m] of axis 0."""
        return self.rec[:, 0, R_X1] - self.x1d

    def summary(self) -> dict:
        """The JSON of ``ehs-rt sim --json``."""
        metrics = {k: (None if isinstance(v, float) and v != v else v)  # NaN -> null
                   for k, v in self.metrics.items()}
        return {"case": self.case, "controller": self.controller, "rate_hz": self.rate_hz,
                "duration_s": self.duration_s, "latency_us": self.latency_s * 1e6, **metrics,
                "valve": self.valve.as_dict(), "sensors": self.sensors.as_dict()}


def _warm_up(args: tuple, n: int, r: float) -> None:
    """Load (or compile) the loop kernel on throw-away copies, outside the timed run."""
    kind, block, T, x, spool, params, valve, dist, h, sensor, per_pa = args
    z = np.zeros(1)
    run_loop(kind, block.copy(), T, x.copy(), spool.copy(), params, valve, dist, h, sensor,
             per_pa, np.zeros((1, NNOISE)), z, z, n, r, np.zeros((1, x.shape[0], NREC)))


@dataclass(frozen=True)
class SimBackend:
    """Which implementation runs the closed loop (their results agree; tests compare them)."""

    #: the controller step: "auto"/"numba" the compiled kernel (and the compiled loop),
    #: "numpy" its numpy twin (in the Python loop)
    controller: str = "auto"
    #: run the Python loop whatever the controller (to check the compiled loop)
    python_loop: bool = False


def simulate(controller: str = "cfvftc-adc", case: int = 1, rate: float = 1000.0,
             duration: float | None = None, latency: float = 0.0,
             config: AxisConfig | None = None, gains: ControllerGains | None = None,
             reference: Reference | None = None, sensors: SensorParams | None = None,
             backend: SimBackend = SimBackend()) -> SimResult:
    """Simulate ``controller`` tracking paper ``case`` (or the config's trajectory).

    :param rate: controller sample rate [Hz]. :param duration: [s], default 20 (case 1)
        or 10 (case 2). :param latency: sample-to-command delay D [s].
    :param gains: overrides ``config.gains``. :param reference: overrides the trajectory.
    :param sensors: overrides ``config.sensors`` (noise, quantisation, seed).
    :param backend: which implementation runs the loop.
    :raises ConfigError: for bad values (naming the option and what is valid).
    """
    if case not in (1, 2):
        raise ConfigError(f"--case {case!r} is invalid; valid: 1, 2")
    if not (np.isfinite(rate) and 1.0 <= rate <= 1e6):
        raise ConfigError(f"--rate {rate!r} Hz is invalid; valid: 1 to 1e6 Hz")
    config = config if config is not None else axis_config({})
    sensors = sensors if sensors is not None else config.sensors
    tracking = Tracking(case, rate, duration, reference, sensors)
    duration = tracking.duration_s
    if not (np.isfinite(duration) and 0.0 < duration <= 3600.0):
        raise ConfigError(f"--duration {duration!r} s is invalid; valid: > 0 and <= 3600 s")
    if not (np.isfinite(latency) and 0.0 <= latency <= 0.1):
        raise ConfigError(f"--latency-us {latency * 1e6:g} is invalid; valid: 0 to 100000 us")
    gains = gains if gains is not None else config.gains
    T = tracking.period_s
    ctrl = make_controller(controller, n_axes=1, T=T, model=config.model, gains=gains,
                           backend=backend.controller, valve=config.model_valve)
    plant = Plant(config.plant, config.disturbance, valve=config.valve)
    signals = tracking.signals(config.trajectory)
    t, x1d, x1d_dot, nz = signals.t, signals.x1d, signals.x1d_dot, signals.noise
    n_steps = t.size
    x0 = np.zeros((1, 3))
    x0[0, 0] = x1d[0]
    plant.reset(x0)
    sensor = pack_sensor(sensors)
    per_pa = np.array([x3_per_pa(config.model)])  # the nominal A / m, as the daemon's
    y0, x3_0 = measure(plant.x[0], nz[0], plant.params[0], sensor, per_pa[0])
    ctrl.reset(np.array([y0]), np.array([x3_0]))
    rec = np.zeros((n_steps, 1, NREC))
    if ctrl.backend == "numba" and not backend.python_loop:
        n, r = delay_split(latency, T)
        args = (ctrl.spec.kind, ctrl.block, T, plant.x, plant.spool, plant.params, plant.valve,
                plant.dist, plant.max_substep, sensor, per_pa)
        _warm_up(args, n, r)
        t0 = time.perf_counter()
        run_loop(*args, nz, x1d, x1d_dot, n, r, rec)
    else:
        t0 = time.perf_counter()
        run_loop_python(ctrl, plant, sensor, per_pa, nz, x1d, x1d_dot, latency, rec)
    loop_s = time.perf_counter() - t0
    res = SimResult(case, controller, rate, duration, latency, t, x1d, x1d_dot, rec,
                    config.model.u_max, loop_s=loop_s, valve=config.valve, sensors=sensors)
    e1 = res.e1
    res.metrics = tracking_metrics(t, e1)
    res.metrics.update(limit_cycle_index(rec[:, 0, R_U], config.model.u_max, t))
    res.metrics["finite"] = bool(np.all(np.isfinite(rec)))
    res.metrics["white_noise_m"] = sensors.position_noise_m
    return res


def u_noise_rms(noisy: SimResult, quiet: SimResult, after_s: float = 1.0) -> float:
    """RMS [V] over t >= ``after_s`` of the command ``noisy`` computed minus the command of
    ``quiet``, the same run without the sensors' white noise (``ehs-rt sim --json``'s
    ``u_noise_rms``: the volts of the valve command that are sensor noise)."""
    late = noisy.t >= after_s - 1e-12
    du = noisy.rec[late, 0, R_U] - quiet.rec[late, 0, R_U]
    return float(np.sqrt(np.mean(du * du))) if du.size else float("nan")
