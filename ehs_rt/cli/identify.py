"""``ehs-rt identify``: run a safe excitation experiment on the axis and fit its model.

The experiment holds the axis where it is with a conservative position loop (a low-gain
PID with load-pressure damping) and adds a chirp and a PRBS to the valve command
([identify] table), with the stroke and pressure limits of [limits] and the safety
supervisor active; a tripped limit stops it with the supervisor's safe command. The fit
(scipy least_squares: equation error, then output error over the recorded commands)
finds m, B, beta_e, kt, Ct, the spool's natural frequency and damping and the latency
from what crossed the bus (y, P_A, P_B, u, the reported spool). The known A, Vt, Ps, Pr,
u_max and the start come from the file's [model] (or [plant], or Table 1).

examples:
  ehs-rt identify -i socketcan -c can0 --config axis.toml --out identified.toml
  ehs-rt identify --emulate --config rig.toml --out identified.toml --plot out/identify
  ehs-rt identify --from run.npz --config axis.toml --json fit.json

--emulate runs the experiment against the in-process emulator (lockstep on the virtual
bus) whose true plant, valve, disturbance and latency are the file's [plant], [valve],
[disturbance] and [emulator] latency_s; the fit sees only the recording.

exit codes: 0 fitted, 1 the experiment tripped a fault (nothing fitted), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from ehs_rt.can import DEFAULT_DBC
    from ehs_rt.flags import add_bus_arguments, add_rt_arguments

    p = sub.add_parser("identify", help="excitation experiment + model fit (commissioning)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--emulate", action="store_true",
                     help="against the in-process emulator of --config's rig (lockstep)")
    src.add_argument("--from", dest="recording", metavar="FILE",
                     help="fit an existing recording (.npz/.csv of ehs-rt run --record)")
    p.add_argument("--config", metavar="FILE", help="axis TOML: [model] (known geometry, "
                   "start), [identify], [limits], [safety]; with --emulate the rig too")
    p.add_argument("--out", metavar="FILE", help="write a complete axis file with the "
                   "identified [model] and [controller] latency")
    p.add_argument("--json", metavar="FILE", help='write {"params", "ci95", "fit"}')
    p.add_argument("--plot", metavar="DIR", help="write measured vs model figures")
    p.add_argument("--record", metavar="FILE", help="also keep the experiment's recording")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (bus; default "
                   "[loop] rate_hz)")
    p.add_argument("--dbc", default=str(DEFAULT_DBC), metavar="FILE", help="the CAN contract")
    add_bus_arguments(p)
    add_rt_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ehs_rt.commission.axisfile import check_writable, write_axis_file, write_json
    from ehs_rt.commission.identify import (identified_tables, identify_bus, identify_emulated,
                                            identify_recording, table_text)
    from ehs_rt.config import load_toml
    from ehs_rt.runtime.recorder import Recorder
    from ehs_rt.runtime.settings import settings_from_dict

    t0 = time.perf_counter()
    raw = load_toml(args.config)
    settings_from_dict(raw, args.config or "defaults")  # every table checked before a run
    for flag, path in (("--out", args.out), ("--json", args.json), ("--record", args.record)):
        check_writable(path, flag)  # before the experiment, not after the fit
    check_writable(args.plot, "--plot", folder=True)
    if args.recording:
        data = Recorder.load(args.recording)
        base = Path(args.config).parent if args.config else None
        res = identify_recording(data, raw, args.recording, base)
    elif args.emulate:
        res = identify_emulated(raw, args.config, record_path=args.record)
    else:
        from ehs_rt.cli.run import bus_run_options
        from ehs_rt.runtime.options import BusRunOptions

        res = identify_bus(BusRunOptions(**bus_run_options(args)), raw, args.record)
    exp = res.experiment
    if exp is not None:
        print(f"ehs-rt identify: experiment on the {res.source}: {exp.settings.duration_s:g} s "
              f"({exp.settings.signal}), stroke guard paused it for {exp.paused_cycles} cycles")
        if exp.fault:
            print(f"ehs-rt identify: {exp.message}", file=sys.stderr)
            return 1
    fit = res.fit
    assert fit is not None
    print(f"ehs-rt identify: fit of {fit.fit['duration_s']:.2f} s at {fit.fit['rate_hz']:g} Hz "
          f"from {res.source} in {fit.fit['seconds']:.1f} s")
    if fit.fit.get("gaps"):
        a, b = fit.fit["rows"]
        print(f"ehs-rt identify: warning: the ACTIVE run has {fit.fit['gaps']} gap(s) in t; "
              f"fitted its longest stretch without one, rows {a}-{b}", file=sys.stderr)
    print(table_text(res))
    if args.json:
        print(f"wrote {write_json(args.json, fit.as_json())}")
    if args.out:
        header = (f"ehs-rt identify: [model] fitted to {res.source}\n"
                  "(95 % intervals: ehs-rt identify --json); the other tables as in the input")
        print(f"wrote {write_axis_file(args.out, identified_tables(raw, res), header)}")
    if args.plot:
        from ehs_rt.commission.plots import plot_fit

        for path in plot_fit(fit.series, args.plot):
            print(f"wrote {path}")
    print(f"ehs-rt identify: done in {time.perf_counter() - t0:.1f} s")
    return 0
