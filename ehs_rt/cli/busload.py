"""``ehs-rt busload``: worst-case bus load of the DBC's schedule at a control rate and bit rate.

Every frame is counted with worst-case bit stuffing; messages sent once per control cycle
(GenMsgSendType OnSync) scale with --rate, cyclic ones keep their GenMsgCycleTime. A
schedule above the limit (default 70 %) is refused with the arithmetic (exit 2); the
controller and the plant emulator run the same check at start-up.

Examples:
  ehs-rt busload                                  # 1000 Hz at 1 Mbit/s: 52.7 %
  ehs-rt busload --rate 500 --bitrate 500000
  ehs-rt busload --bitrate 500000                 # refused: 105.3 % > 70 %
  ehs-rt busload --dbc my.dbc --limit 0.8 --json load.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ehs_rt.can import DEFAULT_LIMIT, check_bus_load, compute_bus_load, load_codecs
from ehs_rt.config import ConfigError


def _number(kind: type, lo_exclusive: float, hi_inclusive: float | None = None):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}") from None
        if not value > lo_exclusive or (hi_inclusive is not None and value > hi_inclusive):
            rng = f"> {lo_exclusive:g}" + (f" and <= {hi_inclusive:g}" if hi_inclusive else "")
            raise argparse.ArgumentTypeError(f"{text!r} is out of range; valid: {rng}")
        return value
    return parse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("busload", help="worst-case CAN bus load of the DBC schedule",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=_number(float, 0), default=1000.0, metavar="HZ",
                   help="control rate in Hz: OnSync messages are sent this often (default 1000)")
    p.add_argument("--bitrate", "-b", type=_number(int, 0), default=1_000_000, metavar="BPS",
                   help="bus bit rate in bit/s (default 1000000)")
    p.add_argument("--limit", type=_number(float, 0, 1), default=DEFAULT_LIMIT,
                   metavar="FRACTION", help=f"refuse a load above this (default {DEFAULT_LIMIT})")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the shipped dbc/ehs.dbc)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    codecs = load_codecs(args.dbc)
    report = compute_bus_load(codecs, args.rate, args.bitrate)
    print(report)
    if args.json:
        doc = {"rate_hz": report.rate_hz, "bitrate": report.bitrate,
               "bits_per_s": report.bits_per_s, "bits_per_cycle": report.bits_per_cycle,
               "fraction": report.fraction, "limit": args.limit,
               "max_rate_hz": report.max_rate_hz(args.limit),
               "messages": [{"name": m.name, "id": m.frame_id, "dlc": m.length,
                             "send_type": m.send_type, "bits": m.bits,
                             "frames_per_s": m.frames_per_s, "bits_per_s": m.bits_per_s}
                            for m in report.per_message]}
        try:
            Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {args.json!r}: cannot write ({exc.strerror})") from None
    check_bus_load(codecs, args.rate, args.bitrate, args.limit)
    print(f"ok: {100 * report.fraction:.1f} % <= {100 * args.limit:g} % "
          f"(highest rate at this bit rate: {report.max_rate_hz(args.limit):.0f} Hz)")
    return 0
