"""``ehs-rt reproduce``: the paper's section 4, all three controllers x both cases.

Writes results.md (Tables 2/3 next to the paper's values, and the RMS-vs-latency table of
the shipped and the paper's gains), results.json and the figures of Figs 4-18.

Examples:
  ehs-rt reproduce                       # into out/reproduce
  ehs-rt reproduce --out /tmp/repro --no-latency
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_rt.config import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's Tables 2/3 and Figs 4-18",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/reproduce", metavar="DIR",
                   help="output folder (default out/reproduce)")
    p.add_argument("--no-latency", action="store_true", help="skip the latency sweep")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ehs_rt.sim.reproduce import reproduce

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out!r} exists and is not a folder")
    try:
        reproduce(out, progress=lambda s: print(s, flush=True),
                  with_latency=not args.no_latency, with_figures=not args.no_figures)
    except OSError as exc:
        raise ConfigError(f"--out {args.out!r}: cannot write ({exc.strerror})") from None
    print((out / "results.md").read_text())
    sys.stdout.flush()
    return 0
