"""``ehs-rt bench NAME``: benchmarks that print figures (and write JSON with ``--json``).

Each benchmark is a module ``ehs_rt.bench.NAME`` with ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib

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
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)
