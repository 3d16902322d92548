"""``ehs-plant``: the plant emulator (LVDT, pressure and valve nodes + hydraulics) on a CAN bus.

Exit codes: 0 stopped cleanly (SIGINT/SIGTERM or ``--duration``), 1 the emulator thread
failed, 2 bad input (usage, configuration, fault syntax, bus, bus load).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path

from ehs_rt.config import ConfigError, check_known_tables, load_toml
from firmware_sim.faults import HELP_SYNTAX, parse_fault

log = logging.getLogger("ehs_plant")

EPILOG = f"""\
fault syntax: {HELP_SYNTAX}
  NODE   lvdt | pressure | valve
  KIND   drop=P  burst=N  delay=TIME  crc[=P]  counter[=OFFSET]  freeze  stop
         sensorfault (lvdt)  stuck[=PCT] (valve)
         value faults (valid CRC and counter): replay[=N]  zero  jump=M, drift=M/s (lvdt)
  START/DURATION in simulated seconds since the first SYNC (s, ms, us suffixes)

examples:
  ehs-plant -i socketcan -c vcan0                      real time, against ehs-rt run
  ehs-plant -i socketcan -c vcan0 --mode lockstep      deterministic, one period per SYNC
  ehs-plant -i virtual -c rig --config axis.toml --stats
  ehs-plant -i socketcan -c vcan0 --fault lvdt:drop=0.1 --fault valve:stuck@5
  ehs-plant -i socketcan -c vcan0 --fault pressure:burst=20@3 --fault lvdt:delay=600us
  ehs-plant -i socketcan -c vcan0 --fault lvdt:freeze@2+0.5 --fault valve:crc@1+0.05
  ehs-plant -i socketcan -c vcan0 --fault lvdt:replay=256@2 --fault pressure:zero@3
  sudo ehs-plant -i socketcan -c vcan0 --rt-priority 70 --cpu 0 --stats
  ehs-plant -i socketcan -c vcan0 --profile canopen    the rig as CANopen devices (CiA 408
                                                       valve 0x20, CiA 406 position 0x10,
                                                       CiA 404 pressure 0x11; docs/canopen.md)

The status line (once a second): simulated time, plant position, valve state (fault),
spool position, frames in/out, rejected frames, the emulator's work per SYNC
(integrate + sample + pack + send; p50/p99/max).
"""


def build_parser() -> argparse.ArgumentParser:
    from ehs_rt.flags import add_bus_arguments, add_rt_arguments
    from ehs_rt.usage import OneLineParser

    p = OneLineParser(
        prog="ehs-plant",
        description="Emulated rig on the CAN bus: LVDT node, pressure node, G761 valve-driver "
        "node (CiA 408 device state machine, command watchdog) and the paper's hydraulic "
        "axis between them. Speaks the frames of dbc/ehs.dbc, or (--profile canopen) "
        "CANopen: NMT, SDO, heartbeat, EMCY and the PDOs of CiA 408 / 406 / 404 devices.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--config", metavar="TOML",
                   help="[plant] [disturbance] (as ehs-rt sim) and [emulator] [valve] [sensors]")
    p.add_argument("--mode", choices=("realtime", "lockstep"),
                   help="realtime: plant follows the wall clock (default); lockstep: exactly "
                   "one period per SYNC, commands act at t_k + latency")
    p.add_argument("--period", type=float, metavar="S",
                   help="control period T in seconds (default 1e-3; lockstep time per SYNC, "
                   "bus-load check)")
    p.add_argument("--latency", type=float, metavar="S",
                   help="lockstep: Valve_Command(k) acts at t_k + S (default 4e-4)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable), e.g. lvdt:drop=0.1, valve:stuck@2")
    p.add_argument("--seed", type=int, help="seed of random faults and white noise")
    p.add_argument("--duration", type=float, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--stats", action="store_true",
                   help="print the work-time and frame statistics at exit")
    p.add_argument("--json", metavar="FILE", help="write the final statistics as JSON")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="only warnings and errors (no status line)")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the repo's dbc/ehs.dbc)")
    p.add_argument("--profile", choices=("dbc", "canopen"), default=None,
                   help="bus profile (overrides [bus] profile; default dbc)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug messages too")
    add_rt_arguments(p)  # applied before the emulator thread starts, which inherits them
    return p


def _config(args: argparse.Namespace):
    from ehs_rt.outputs import check_output_file
    from firmware_sim.config import load_emulator_config, load_plant_config

    raw = load_toml(args.config)
    check_known_tables(raw, args.config or "defaults")
    for name, value in (("--period", args.period), ("--latency", args.latency),
                        ("--duration", args.duration)):
        if value is not None and not value > 0 and not (name == "--latency" and value == 0):
            raise ConfigError(f"{name} {value!r} must be > 0")
    if args.duration is not None and not math.isfinite(args.duration):
        raise ConfigError(f"--duration {args.duration!r} must be a finite number of seconds "
                          "(without it the emulator runs until stopped)")
    check_output_file("--json", args.json)
    cfg = load_emulator_config(raw, mode=args.mode, period_s=args.period,
                               latency_s=args.latency, seed=args.seed)
    base = str(Path(args.config).parent) if args.config else None
    plant, dist = load_plant_config(raw, base)
    faults = [parse_fault(s) for s in args.fault]
    return cfg, plant, dist, faults


def run(args: argparse.Namespace) -> int:
    from ehs_rt.can import check_bus_load, load_codecs
    from ehs_rt.flags import bus_options, rt_options
    from ehs_rt.timing.rt import apply_rt, rt_section
    from firmware_sim.emulator import CODEC_NEEDS, RX_NAMES, Emulator

    cfg, plant, dist, faults = _config(args)
    rt = rt_options(args)
    bus_opts = bus_options(args)
    codecs = load_codecs(args.dbc, CODEC_NEEDS, "ehs-plant")
    bitrate = bus_opts.effective_bitrate
    report = check_bus_load(codecs, 1.0 / cfg.period_s, bitrate)
    bus_table = load_toml(args.config).get("bus") or {}
    profile = args.profile or (bus_table.get("profile", "dbc") if isinstance(bus_table, dict)
                               else "dbc")
    if profile not in ("dbc", "canopen"):
        raise ConfigError(f"[bus] profile = {profile!r} is invalid; valid: one of 'dbc', 'canopen'")
    # the CANopen rig takes NMT and SDO requests too: no receive filter
    bus = bus_opts.open(receive_ids=codecs.ids(RX_NAMES) if profile == "dbc" else None)
    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # the handlers stay until run returns: a SIGINT/SIGTERM while the emulator shuts down
    # (after an error, say) ends the run the same way instead of killing the process
    try:
        emu = None
        section = None
        try:
            def make_emulator(on_bus):
                return Emulator(on_bus, config=cfg, plant_params=plant, disturbance=dist,
                                faults=faults, codecs=codecs)

            if profile == "canopen":
                from firmware_sim.canopen_rig import CanopenRig

                emu = CanopenRig(bus, make_emulator)
            else:
                emu = make_emulator(bus)
            load = getattr(report, "fraction", None)
            log.info(f"ehs-plant: {cfg.mode} on {getattr(bus, 'channel_info', bus)}, {profile} "
                     f"profile, period {cfg.period_s * 1e3:g} ms"
                     + (f", bus load {100 * load:.1f} % at {bitrate / 1e6:g} Mbit/s"
                        if load is not None else "")
                     + (f", faults: {', '.join(f.spec for f in faults)}" if faults else ""))
            for line in apply_rt(rt):  # this thread; the emulator thread inherits the settings
                if line.startswith("warning"):
                    log.warning("ehs-plant: %s", line)
                elif rt.any_privileged or rt.cpu is not None:
                    log.info("ehs-plant: %s", line)
            section = rt_section()
            section.__enter__()  # gc frozen and off while serving the bus
            emu.start()
            if profile == "canopen":
                emu.boot()  # power on: boot-ups, PRE-OPERATIONAL; the master starts them
            end = time.monotonic() + args.duration if args.duration else None
            next_line = time.monotonic() + 1.0
            while not stop.is_set():
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                if emu.error is not None:
                    break
                wait = min(next_line - now, (end - now) if end is not None else 1.0)
                stop.wait(max(wait, 0.0))
                if time.monotonic() >= next_line:
                    log.info(emu.status_line())  # (-q: warnings only)
                    next_line += 1.0
        finally:
            if emu is not None:
                getattr(emu, "power_off", emu.stop)()
            if section is not None:
                section.__exit__(None, None, None)
            bus.shutdown()
        if emu.error is not None:
            log.error("ehs-plant: error: emulator stopped: %s", emu.error)
            return 1
        stats = emu.stats.as_dict()
        if args.stats:
            w = stats["work_us"]
            print(f"ehs-plant: {stats['syncs']} SYNCs, {stats['commands']} commands, frames "
                  f"in/out {stats['frames_in']}/{stats['frames_out']}, rejects {stats['rejects']}, "
                  f"tx errors {stats['tx_errors']}, dropped by faults {stats['dropped']}")
            if w["count"]:
                c = stats["work_cpu_us"]
                print(f"ehs-plant: work per SYNC (integrate + sample + pack + send) over "
                      f"{w['count']}: min {w['min']:.1f} p50 {w['p50']:.0f} p99 {w['p99']:.0f} "
                      f"p99.9 {w['p999']:.0f} max {w['max']:.1f} us (thread CPU time p50 "
                      f"{c['p50']:.0f} p99 {c['p99']:.0f} us)")
        if args.json:
            out = {"mode": cfg.mode, "period_s": cfg.period_s, "t": emu.t,
                   "x": emu.plant.x[0].tolist(), "valve_state": emu.valve.state.name,
                   "valve_fault": emu.valve.fault_code.name, **stats}
            Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        log.info("ehs-plant: stopped at t = %.3f s, valve %s", emu.t, emu.valve.state.name)
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from ehs_rt.logs import level_for, setup_logging

    setup_logging(level_for(args.verbose, args.quiet), info_to_stdout=True)
    try:
        return run(args)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"ehs-plant: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


def program() -> None:
    """The ``ehs-plant`` console script (:func:`ehs_rt.usage.run_program` around :func:`main`)."""
    from ehs_rt.usage import run_program

    run_program(main)


if __name__ == "__main__":
    program()
