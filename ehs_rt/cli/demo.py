"""ehs-rt demo: the controller and the plant emulator in one process, in real time, on
python-can's virtual bus: the whole product on any machine, no CAN hardware.

The controller daemon's loop (SYNC, sensor frames, control step, valve command, safety
supervisor, statistics) runs in the main thread on absolute 1 ms deadlines; the emulator
(LVDT, pressure and valve nodes around the hydraulic plant) advances its plant with the
wall clock and handles each frame at the instant the loop sends it, in the loop's thread
(no GIL hand-offs between two threads of one interpreter, which on a busy machine push
sensor answers past the sample window). --emulator-thread gives it a thread of its own,
as a separate node would have. Paper case 1 by default.

On a shared machine the process is sometimes not scheduled for tens of milliseconds (a
stall). A stall longer than the valve's 10 ms command watchdog faults the valve, as it
would on a rig; the demo names the stall in the fault's line, and resets the fault by
itself once its cause has cleared ([safety] auto_reset, on here, off for ehs-rt run; at
most 3 a minute; never after an EStop, a stroke or pressure limit or a non-finite step).
--lockstep runs a plant that advances one period per SYNC: deterministic under any load.

Prints one statistics line a second, faults, recoveries and warnings as they happen,
then a table (e1 RMS and max, overruns, stalls, faults and how each ended, frames); with
--plot, PNGs of the recording.

examples:
  ehs-rt demo                                  # 10 s of paper case 1
  ehs-rt demo --duration 20 --json demo.json --plot out/demo
  ehs-rt demo --case 2 --controller cfvftc-dc
  ehs-rt demo --fault lvdt:drop=0.1            # 10 % of LVDT frames lost
  ehs-rt demo --lockstep                       # lockstep emulator (one period per SYNC):
                                               # deterministic, whatever the machine's load
  ehs-rt demo --emulator-thread                # emulator in its own thread (shares the GIL)
  ehs-rt demo --profile canopen --lockstep     # the rig as CANopen devices (docs/canopen.md)
  ehs-rt demo --config axis.toml --record demo.npz

Ctrl-C (SIGINT) or SIGTERM ends the run early with the same table; SIGUSR1 resets a fault.
A daemon file with [trajectory] kind = "setpoint" runs the paper case here (no supervisor
sends Setpoint frames). An existing --record file is kept under the next free number.

exit codes: 0 the run ended ACTIVE (recovered faults are listed), 1 it ended in FAULT (or
never reached ACTIVE), 2 bad input (flag, config, output path), 4 it ended ACTIVE but the
recording, --json or --plot could not be written in full (disk full, unwritable; a warning
says which), 5 = 1 and 4.
"""

from __future__ import annotations

import argparse
import sys

from ehs_rt.cli.run import add_common_arguments


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="controller + plant emulator on a virtual bus, real time",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(p)
    p.set_defaults(duration=10.0)
    p.add_argument("--case", type=int, default=1, choices=(1, 2),
                   help="paper trajectory when the config has no [trajectory] (default 1)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="emulator fault injection, repeatable (ehs-plant --help lists them)")
    p.add_argument("--lockstep", action="store_true",
                   help="emulator in lockstep (one period of plant time per SYNC), driven "
                        "in the loop's thread: deterministic on any machine load (late "
                        "cycles endanger nothing: no overrun budget unless configured)")
    p.add_argument("--emulator-thread", action="store_true",
                   help="run the real-time emulator in its own thread, serving its own "
                        "bus object like a separate node (default: driven in the loop's "
                        "thread at each frame's send time)")
    p.add_argument("--record", metavar="FILE", help="also write the recording (.npz or .csv)")
    p.add_argument("--plot", metavar="DIR", help="write PNGs of the run into DIR")
    p.set_defaults(func=_run)


#: a real-time run whose e1 RMS after 3 s is over this many times the offline figure was
#: spoiled (by the machine: stalls, missed deadlines), and the summary says so
SPOILED_RATIO = 2.0


def compare_offline(d: dict, args: argparse.Namespace, raw: dict) -> dict:
    """The offline figure of the same axis, case, duration and assumed latency, and
    whether this run's tracking was spoiled: ``{"offline_rms_after_3s", "offline_ratio",
    "offline_latency_us", "spoiled"}`` (Nones when the run is too short to compare, or in
    lockstep: a lockstep run is its own offline figure)."""
    none = {"offline_rms_after_3s": None, "offline_ratio": None,
            "offline_latency_us": None, "spoiled": None}
    run_rms = d.get("rms_after_3s")
    if run_rms is None or d.get("emulator_mode") != "realtime" or not isinstance(
            args.controller, str):
        return none
    from ehs_rt.axis.config import axis_config
    from ehs_rt.config import ConfigError
    from ehs_rt.sim import simulate

    try:
        cfg = axis_config(raw, None, args.gains)
        m = simulate(args.controller, case=args.case, duration=args.duration,
                     latency=cfg.gains.latency, config=cfg).metrics
    except (ConfigError, ValueError):
        return none
    offline = m.get("rms_after_3s")
    if not offline:
        return none
    ratio = run_rms / offline
    out = {"offline_rms_after_3s": offline, "offline_ratio": ratio,
           "offline_latency_us": cfg.gains.latency * 1e6, "spoiled": None}
    if ratio > SPOILED_RATIO:
        stalls = d.get("stalls") or []
        longest = max(stalls, key=lambda s: s["length_ms"], default=None)
        if longest is None:
            why = (f"no stall over {d.get('stall_ms', 5):g} ms, {d['missed_cycles']} deadlines "
                   "missed")
        else:
            why = (f"{d.get('stalls_total', len(stalls))} stalls over {d['stall_ms']:g} ms, "
                   f"{sum(s['length_ms'] for s in stalls):.1f} ms in all, the longest "
                   f"{longest['length_ms']:.1f} ms at t = {longest['t_s']:.3f} s; "
                   f"{d['missed_cycles']} deadlines missed")
        out["spoiled"] = (f"the tracking was spoiled by this machine: e1 RMS after 3 s "
                          f"{run_rms:.3e} m is {ratio:.1f}x the offline {offline:.3e} m "
                          f"({why}); --lockstep runs the same loop unaffected by load")
    return out


def _run(args: argparse.Namespace) -> int:
    from ehs_rt.config import ConfigError, load_toml
    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
    from ehs_rt.outputs import EXIT_OUTPUT_LOST, check_output_dir, check_output_file, write_json
    from ehs_rt.runtime.daemon import summary_text
    from ehs_rt.flags import rt_options

    if not (args.duration > 0):
        raise ConfigError(f"--duration {args.duration!r} is invalid; valid: > 0 s")
    check_output_file("--record", args.record)
    check_output_file("--json", args.json)
    check_output_dir("--plot", args.plot)
    rt = rt_options(args)
    raw = load_toml(args.config)
    safety = raw.get("safety")
    if safety is None or isinstance(safety, dict):  # (a non-table is refused by the loader)
        raw["safety"] = {"auto_reset": True, **(safety or {})}  # the demo rides through stalls
    res = run_loopback(
        args.duration, LoopbackOptions(
            rate_hz=args.rate, rt=rt, config=raw, config_path=args.config,
            controller=args.controller, gains=args.gains, case=args.case,
            faults=args.fault, mode="lockstep" if args.lockstep else "realtime",
            synchronous=args.lockstep or not args.emulator_thread,
            time_scale=args.time_scale, record_path=args.record, dbc=args.dbc,
            progress=lambda line: print(line, file=sys.stderr, flush=True),
            stop_on_signals=True, profile=args.profile,
        ))
    d = res.summary
    d.update(compare_offline(d, args, raw))
    print(f"ehs-rt demo: {d['controller']} on {d['reference']}, {d['duration_s']:g} s "
          f"at {d['rate_hz']:g} Hz, emulator {d['emulator_mode']}, profile {d['profile']}")
    print(summary_text(d))
    if d.get("spoiled"):
        print(f"ehs-rt demo: {d['spoiled']}")
    rec = d.get("recording")
    lost = bool(rec and not rec["complete"])
    if args.json:
        if write_json("--json", args.json, d, sys.stderr, "ehs-rt demo"):
            print(f"wrote {args.json}")
        else:
            lost = True
    if args.plot:
        from ehs_rt.cli.plot import plot_recording

        try:
            written, _skipped = plot_recording(res.data, args.plot, stalls=d["stalls"])
        except OSError as exc:
            print(f"ehs-rt demo: warning: --plot {args.plot!r}: cannot write "
                  f"({exc.strerror or exc})", file=sys.stderr)
            written, lost = [], True
        for path in written:
            print(f"wrote {path}")
    return (0 if d["state"] == "ACTIVE" else 1) | (EXIT_OUTPUT_LOST if lost else 0)
