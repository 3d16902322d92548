"""ehs-rt run: the controller daemon on a CAN bus.

Closes the loop on the axis: every period it sends SYNC, collects the LVDT and pressure
frames, runs one control step and sends the valve command (docs/design.md, docs/daemon.md "The cycle");
the safety supervisor latches faults and commands the valve's safe state ("Safety
supervisor"). Statistics print once a second and at exit; a fault names the stall of this
process it follows, if any. SIGINT/SIGTERM: DISABLED on the bus, recording flushed,
summary. SIGUSR1 (or an EStop RESET frame) resets a latched fault; [safety] auto_reset =
true lets the supervisor reset a watchdog, sensor, overrun or reject fault by itself once
its cause has cleared (off by default here).

examples:
  ehs-rt run -i socketcan -c vcan0                      # defaults: 1 kHz, paper case 1
  ehs-rt run -i socketcan -c can0 --config axis.toml --record run.npz --candump run.log
  ehs-rt run -i socketcan -c vcan0 --duration 10 --json run.json
  ehs-rt run -i socketcan -c vcan0 --time-scale 5       # slow host: 1 ms law, 5 ms cycle
  ehs-rt run -i socketcan -c can0 --record run.npz --run-marker running  # as the unit
  sudo ehs-rt run -i socketcan -c can0 --rt-priority 80 --cpu 1 --mlock
  kill -USR1 $(pidof -s ehs-rt)                         # reset a latched fault

Nothing is lost: a --record or --candump file that exists (and a recording's .part that
a crash left) is moved aside under the next free number (run.npz -> run.1.npz) and the
line says so. A write that fails during the run (disk full, unwritable) prints one
warning, stops that output and nothing else: the loop runs on, the summary is printed,
--json falls back to one line of JSON on stderr, and the exit code says so (4, 5).

After an unclean exit of the last run (its --record .part left behind, or the
--run-marker file still there) the valve stays DISABLED until a reset (SIGUSR1 or an
EStop RESET frame), even with [safety] auto_start; [safety] start_disabled_after_crash =
false starts by itself.

exit codes: 0 stopped while not in FAULT (recovered faults are listed), 1 stopped while in
FAULT, 2 bad input (flag, config, DBC, interface, output path) or no answer (3 s after
the first cycle still in INIT with a node silent: one line names it), 4 stopped cleanly
but the recording, candump log or --json could
not be written in full (disk full, unwritable: the summary and the warning say which),
5 = 1 and 4 (stopped in FAULT, output incomplete), 130 interrupted before the loop started.
"""

from __future__ import annotations

import argparse


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Flags shared by ``run`` and ``demo``: config, controller, rate, time scale, RT."""
    from ehs_rt.can import DEFAULT_DBC
    from ehs_rt.flags import add_rt_arguments

    p.add_argument("--config", metavar="FILE", help="TOML: [loop] [safety] [limits] "
                   "[setpoint] [plant] [model] [disturbance] [trajectory] [controller] "
                   "(docs/daemon.md)")
    p.add_argument("--controller", default="cfvftc-adc", metavar="NAME",
                   help="cfvftc-adc (default), cfvftc-dc, cftc, pid")
    p.add_argument("--gains", default="default", choices=("default", "paper"),
                   help="base gains that [controller] overrides (default: latency-robust)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (overrides "
                   "[loop] rate_hz, default 1000)")
    p.add_argument("--time-scale", type=float, metavar="X", help="stretch the wall-clock "
                   "cycle X times; the control law keeps T (for slow hosts, emulator in "
                   "lockstep)")
    p.add_argument("--duration", type=float, metavar="S", help="stop by itself after S "
                   "seconds of control time")
    p.add_argument("--json", metavar="FILE", help="write the run's figures as JSON")
    p.add_argument("--dbc", default=str(DEFAULT_DBC), metavar="FILE",
                   help="the CAN contract (default: the shipped dbc/ehs.dbc)")
    p.add_argument("--profile", choices=("dbc", "canopen"), default=None,
                   help="bus profile (overrides [bus] profile, default dbc): dbc = the "
                        "DBC's E2E frames; canopen = CiA 301 / 408 / 406 / 404 devices, "
                        "started up by SDO before the loop (docs/canopen.md)")
    add_rt_arguments(p)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from ehs_rt.flags import add_bus_arguments

    p = sub.add_parser("run", help="the controller daemon on a CAN bus",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_common_arguments(p)
    p.add_argument("--record", metavar="FILE", help="record every cycle (.npz or .csv); "
                   "an existing FILE or FILE.part is kept under the next free number")
    p.add_argument("--candump", metavar="FILE", help="log the bus traffic through a second "
                   "bus object (can.Logger: .log is candump -L format, also .asc .blf .csv)")
    p.add_argument("--run-marker", metavar="FILE", help="a file that exists while the "
                   "daemon runs (removed at a clean exit); found at start-up, the last run "
                   "ended uncleanly (see above)")
    p.set_defaults(func=_run)


def bus_run_options(args: argparse.Namespace) -> dict:
    """The fields of :class:`ehs_rt.runtime.options.BusRunOptions` from the flags."""
    from ehs_rt.flags import bus_options, rt_options

    return {"bus": bus_options(args), "rt": rt_options(args), "config": args.config,
            "rate": args.rate, "dbc": args.dbc}


def daemon_options(args: argparse.Namespace):  # -> DaemonOptions
    """:class:`ehs_rt.runtime.options.DaemonOptions` from ``ehs-rt run``'s flags."""
    from ehs_rt.runtime.options import DaemonOptions

    return DaemonOptions(**bus_run_options(args), controller=args.controller,
                         gains=args.gains, time_scale=args.time_scale,
                         duration=args.duration, json=args.json, record=args.record,
                         candump=args.candump, run_marker=args.run_marker,
                         profile=args.profile)


def _run(args: argparse.Namespace) -> int:
    from ehs_rt.runtime.daemon import run_daemon

    return run_daemon(daemon_options(args))
