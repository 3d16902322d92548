"""ehs-rt sim: offline closed loop (plant + sampled controller + sensor noise), no CAN.

Examples:
  ehs-rt sim --case 1 --controller cfvftc-adc --json out.json
  ehs-rt sim --case 2 --controller cftc --rate 2000 --duration 5
  ehs-rt sim --case 1 --gains paper --latency-us 400        # the paper's gains on the bus
  ehs-rt sim --config examples/axis.toml --plot out/sim
  ehs-rt sim --case 1 --config ideal.toml      # ideal.toml: [valve] spool_model = "ideal"
  ehs-rt sim --case 1 --latency-us 400 --white-noise-um 1 --pressure-noise-kpa 50

The sensors are [sensors]'s (the paper's noise signal, white position and pressure noise,
quantisation to the LSBs, docs/control.md "Sensor noise"); --white-noise-um and
--pressure-noise-kpa replace the table's white noise, --no-noise removes every noise.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from ehs_rt.axis.config import axis_config
from ehs_rt.config import ConfigError, check_known_tables, load_toml
from ehs_rt.control import CONTROLLERS
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.sim import simulate
from ehs_rt.sim.run import u_noise_rms


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="offline closed-loop simulation of one controller and case",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--case", type=int, choices=(1, 2), default=1,
                   help="paper case: trajectory and sensor noise of section 4 (default 1)")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default="cfvftc-adc",
                   help="controller (default cfvftc-adc)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="controller sample rate in Hz (default 1000)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default 20 for case 1, 10 for case 2)")
    p.add_argument("--config", metavar="FILE",
                   help="TOML with [plant] [valve] [model] [disturbance] [trajectory] "
                   "[controller], each key checked; the other programs' tables are named "
                   "and left to them (ehs-rt --help)")
    p.add_argument("--latency-us", type=float, default=0.0, metavar="D",
                   help="the command of the samples at t_k acts at t_k + D (default 0)")
    p.add_argument("--gains", choices=("default", "paper"), default="default",
                   help="base gains: shipped latency-robust defaults or the paper's (default default)")
    p.add_argument("--no-noise", action="store_true",
                   help="no sensor noise (neither the paper's signal nor white noise; the "
                        "quantisation stays)")
    p.add_argument("--white-noise-um", type=float, default=None, metavar="SIGMA",
                   help="white position noise of SIGMA um RMS, replacing [sensors] "
                        "position_noise_m (on top of the paper's signal)")
    p.add_argument("--pressure-noise-kpa", type=float, default=None, metavar="SIGMA",
                   help="white noise of SIGMA kPa RMS on each pressure, replacing [sensors] "
                        "pressure_noise_pa")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", help="write PNGs: tracking, e1, estimates, u")
    p.set_defaults(func=run)


def sensor_overrides(sensors: SensorParams, no_noise: bool, white_um: float | None,
                     pressure_kpa: float | None) -> SensorParams:
    """``[sensors]`` with the command line's noise options applied.

    :raises ConfigError: a noise figure out of range (naming the option)."""
    changes: dict[str, object] = {}
    if no_noise:
        changes.update(paper_noise=False, position_noise_m=0.0, pressure_noise_pa=0.0)
    for opt, value, key, unit, top in (("--white-noise-um", white_um, "position_noise_m",
                                        1e-6, 1000.0),
                                       ("--pressure-noise-kpa", pressure_kpa,
                                        "pressure_noise_pa", 1e3, 10000.0)):
        if value is None:
            continue
        if not (math.isfinite(value) and 0.0 <= value <= top):
            raise ConfigError(f"{opt} {value:g} is invalid; valid: 0 to {top:g} "
                              f"{opt.rsplit('-', 1)[1]}")
        changes[key] = value * unit
    return sensors.replace(**changes) if changes else sensors


def describe_sensors(s: SensorParams) -> str:
    """One line: the noise and the LSBs."""
    return (f"position {s.position_noise_m * 1e6:g} um RMS"
            + (" + the paper's signal" if s.paper_noise else "")
            + f", LSB {s.position_lsb_m * 1e9:g} nm; pressures {s.pressure_noise_pa / 1e3:g} "
            f"kPa RMS, LSB {s.pressure_lsb_pa:g} Pa; seed {s.seed}")


def run(args: argparse.Namespace) -> int:
    raw = load_toml(args.config)
    # one file describes the rig for sim, run, demo and ehs-plant: a table none of them
    # reads is a typo (e.g. [contoller]), refused as they refuse it
    check_known_tables(raw, args.config or "defaults")
    cfg = axis_config(raw, Path(args.config).parent if args.config else None, args.gains)
    sensors = sensor_overrides(cfg.sensors, args.no_noise, args.white_noise_um,
                               args.pressure_noise_kpa)
    t0 = time.perf_counter()
    res = simulate(args.controller, case=args.case, rate=args.rate, duration=args.duration,
                   latency=args.latency_us * 1e-6, config=cfg, sensors=sensors)
    wall = time.perf_counter() - t0
    m = res.metrics
    white = sensors.position_noise_m > 0.0 or sensors.pressure_noise_pa > 0.0
    quiet = simulate(args.controller, case=args.case, rate=args.rate, duration=args.duration,
                     latency=args.latency_us * 1e-6, config=cfg,
                     sensors=sensors.replace(position_noise_m=0.0, pressure_noise_pa=0.0)
                     ) if white else res
    m["u_noise_rms"] = u_noise_rms(res, quiet)
    print(f"{res.controller}  case {res.case}  {res.rate_hz:g} Hz  {res.duration_s:g} s  "
          f"latency {args.latency_us:g} us  gains {args.gains}")
    print(f"  sensors       {describe_sensors(sensors)}")
    for key in ("mean", "median", "rms", "max_abs", "rms_after_3s"):
        print(f"  {key:<13} {m[key]: .4e} m" if m[key] == m[key] else f"  {key:<13} -")
    print(f"  {'du_rms':<13} {m['du_rms']: .4e} V    after 1 s {m['du_rms_after_1s']: .4e} V    "
          f"saturated {100 * m['saturated_fraction']:.1f} %")
    print(f"  {'u_noise_rms':<13} {m['u_noise_rms']: .4e} V    (u minus the same run's without "
          "the white noise, after 1 s)")
    v = res.valve
    print(f"  valve         {v.spool_model}" + ("" if v.ideal else
          f" {v.natural_frequency_hz:g} Hz, zeta {v.damping:g} (equivalent delay "
          f"{v.equivalent_delay_s * 1e3:.2f} ms)"))
    print(f"  simulated {res.duration_s:g} s: loop {res.loop_s:.3f} s "
          f"({res.duration_s / res.loop_s:.0f}x real time), {wall:.2f} s in total")
    if not m["finite"]:
        print("  WARNING: the loop produced non-finite values (diverged)")
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(res.summary(), indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {args.json!r}: cannot write ({exc.strerror})") from None
    if args.plot:
        from ehs_rt.sim.plots import plot_run
        try:
            files = plot_run(res, args.plot)
        except OSError as exc:
            raise ConfigError(f"--plot {args.plot!r}: cannot write ({exc.strerror})") from None
        print(f"  plots: {', '.join(str(f) for f in files)}")
    return 0 if m["finite"] else 1
