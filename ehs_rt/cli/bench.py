"""``ehs-rt bench NAME``: benchmarks that print figures (and write JSON with ``--json``).

Each benchmark is a module (``ehs_rt.bench.NAME``, ``firmware_sim.bench``) with ``HELP``,
an ``Options`` dataclass and ``run(opts) -> int``; its flags are here, and the flags of
the same names fill its ``Options`` (the RT flags its ``rt`` field).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
from typing import Any, Callable

from ehs_rt.flags import add_rt_arguments, positive_int, rt_options

BENCHMARKS = {
    "step": "ehs_rt.bench.step",
    "codec": "ehs_rt.bench.codec",
    "loop": "ehs_rt.bench.loop",
    "jitter": "ehs_rt.bench.jitter",
    "plant": "firmware_sim.bench",
    "sim": "ehs_rt.bench.sim",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHMARKS),
                            description=__doc__)
    bsub = parser.add_subparsers(dest="bench", required=True, metavar="BENCHMARK")
    for name, module in BENCHMARKS.items():
        mod = importlib.import_module(module)
        p = bsub.add_parser(name, help=mod.HELP, description=mod.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        ARGUMENTS[name](p)
        p.set_defaults(func=_runner(mod))


def options_from(args: argparse.Namespace, options: Any) -> Any:
    """A benchmark's ``Options`` from the parsed flags (``rt``: the RT flags)."""
    values = {f.name: (rt_options(args) if f.name == "rt" else getattr(args, f.name))
              for f in dataclasses.fields(options)}
    return options(**values)


def _runner(mod: Any) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        return int(mod.run(options_from(args, mod.Options)))
    return run


# ---- each benchmark's flags ------------------------------------------------------------


def _step_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=tuple(_controllers()), default="cfvftc-adc")
    parser.add_argument("--steps", type=int, default=10000, help="timed steps per case (default 10000)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def _codec_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--number", type=positive_int, default=20000, metavar="N",
                        help="calls per timed batch of the fast codec (cantools: N/10; "
                             "default 20000)")
    parser.add_argument("--repeat", type=positive_int, default=7, metavar="R",
                        help="timed batches per figure; the best is reported (default 7)")
    parser.add_argument("--timer", choices=("wall", "cpu"), default="wall",
                        help="wall: perf_counter; cpu: process_time (default wall)")
    parser.add_argument("--dbc", metavar="FILE", help="DBC file (default: dbc/ehs.dbc)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def _loop_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=5000, metavar="N",
                        help="cycles per mode (default 5000)")
    parser.add_argument("--controller", default="cfvftc-adc", metavar="NAME",
                        help="controller to step (default cfvftc-adc)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    parser.add_argument("--profile", choices=("dbc", "canopen"), default="dbc",
                        help="bus profile whose codecs and peers the loop runs (default dbc)")


def _jitter_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=10.0, metavar="S",
                        help="seconds for each of the two runs (default 10)")
    parser.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                        help="loop rate (default 1000 Hz; cyclictest interval = 1/rate)")
    parser.add_argument("--json", metavar="FILE", default=None, help="write the figures as JSON")
    parser.add_argument("--bare", action="store_true",
                        help="time a loop that only sleeps to its deadlines (no CAN, no control)")
    parser.add_argument("--spin-us", type=float, default=_default_spin_us(), metavar="US",
                        help=f"spin before each deadline in --bare mode (default "
                             f"{_default_spin_us():g}; 0 = pure clock_nanosleep)")
    parser.add_argument("--no-cyclictest", action="store_true",
                        help="only the Python loop (cyclictest: null in the JSON)")
    parser.add_argument("--plot", metavar="PNG", default=None,
                        help="write the histograms (loop and cyclictest) to this PNG")
    add_rt_arguments(parser)


def _plant_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=10.0, metavar="S",
                        help="seconds of 1 kHz traffic (default 10)")
    parser.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                        help="SYNC rate (default 1000)")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                        help="emulator time mode (default realtime)")
    parser.add_argument("--spool", choices=("second_order", "ideal"), default="second_order",
                        help="valve spool model (default second_order)")
    parser.add_argument("--driver", choices=("inline", "thread", "back-to-back"),
                        default="inline",
                        help="inline: the emulator handles frames in the timing thread "
                        "(default); thread: emulator thread + scripted controller; "
                        "back-to-back: no sleeps, a simulated 1 kHz clock (warm caches)")
    parser.add_argument("--spin-us", type=float, default=100.0, metavar="US",
                        help="inline driver: busy-wait the last US before each frame instead of "
                        "sleeping (default 100; >= the period: never sleep)")
    parser.add_argument("--reference", action="store_true",
                        help="time a fixed reference workload instead of the emulator, on the "
                        "same schedule (inline or back-to-back): the machine's share")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    add_rt_arguments(parser)


def _sim_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--candidates", type=int, default=32, help="gain sets (default 32)")
    parser.add_argument("--corners", type=int, default=2, help="plants per gain set (default 2)")
    parser.add_argument("--threads", type=int, default=2, help="kernel calls in parallel (default 2)")
    parser.add_argument("--substep-us", type=float, default=500.0, metavar="US",
                        help="the plant's longest RK4 sub-step (default 500, as ehs-rt tune "
                             "searches; ehs-rt sim integrates with 100)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def _controllers() -> tuple[str, ...]:
    from ehs_rt.control import CONTROLLERS

    return tuple(CONTROLLERS)


def _default_spin_us() -> float:
    from ehs_rt.timing.clock import DEFAULT_SPIN_NS

    return DEFAULT_SPIN_NS / 1000


ARGUMENTS: dict[str, Callable[[argparse.ArgumentParser], None]] = {
    "step": _step_arguments, "codec": _codec_arguments, "loop": _loop_arguments,
    "jitter": _jitter_arguments, "plant": _plant_arguments, "sim": _sim_arguments,
}
