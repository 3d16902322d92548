"""``ehs-rt bench codec``: pack and unpack time per frame, fast codec vs cantools.

For every message of the DBC, with mid-range values in every signal: the fast codec's
``pack(counter)`` and ``unpack(data)`` (E2E CRC computed and checked) against cantools'
``Message.encode(dict)`` and ``Message.decode(bytes)``; each figure is the median over
--repeat batches of --number calls, and the headline is the median over all messages.
Also times ``FrameValidator.feed`` for the sensor frames (SYNC mode).

Examples:
  ehs-rt bench codec
  ehs-rt bench codec --json artifacts/bench-codec.json
  ehs-rt bench codec --number 2000 --repeat 3          # quick
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import timeit
from pathlib import Path
from typing import Any

import can

from ehs_rt.can import FrameValidator, load_codecs
from ehs_rt.config import ConfigError

HELP = "pack/unpack microseconds per frame: fast codec vs cantools"


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range; valid: >= 1")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--number", type=_positive_int, default=20000, metavar="N",
                        help="calls per timed batch of the fast codec (cantools: N/10; "
                             "default 20000)")
    parser.add_argument("--repeat", type=_positive_int, default=7, metavar="R",
                        help="timed batches per figure; the median is reported (default 7)")
    parser.add_argument("--dbc", metavar="FILE", help="DBC file (default: dbc/ehs.dbc)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")


def _median_us(stmt: str, env: dict[str, Any], number: int, repeat: int) -> float:
    t = timeit.Timer(stmt, globals=env)
    return statistics.median(t.repeat(repeat=repeat, number=number)) / number * 1e6


def _fill_mid_range(codec: Any) -> dict[str, Any]:
    """Give every signal a non-trivial in-range value (3/8 of its range); return them."""
    out = {}
    for i, s in enumerate(codec.signals):
        if s.name in ("Counter", "CRC"):
            continue
        raw = s.range_lo + (3 * (s.range_hi - s.range_lo)) // 8
        if s.choices:
            raw = sorted(s.choices)[len(s.choices) // 2]
        value = raw if s.integer else raw * s.scale + s.offset
        codec.values[i] = value
        out[s.name] = value
    return out


def measure(dbc: str | None = None, number: int = 20000, repeat: int = 7) -> dict[str, Any]:
    """Run the benchmark; returns the JSON document."""
    codecs = load_codecs(dbc)
    slow_n = max(1, number // 10)
    rows = []
    for name, c in codecs.items():
        m = codecs.db.get_message_by_name(name)
        values = _fill_mid_range(c)
        c.pack(5)
        data = bytes(c.data)
        ref = dict(values)
        if "Counter" in c.signal_names:
            ref["Counter"] = 5
        if c.e2e:
            ref["CRC"] = data[7]
        env = {"pack": c.pack, "unpack": c.unpack, "data": data, "encode": m.encode,
               "decode": m.decode, "ref": ref}
        row = {
            "name": name, "id": c.frame_id, "dlc": c.length, "e2e": c.e2e,
            "fast_pack_us": _median_us("pack(5)", env, number, repeat),
            "fast_unpack_us": _median_us("unpack(data)", env, number, repeat),
            "cantools_pack_us": _median_us("encode(ref)", env, slow_n, repeat),
            "cantools_unpack_us": _median_us("decode(data)", env, slow_n, repeat),
        }
        if encode_mismatch := (m.encode(ref) != data):
            row["mismatch"] = encode_mismatch
        rows.append(row)

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rows)

    # the receive path of a sensor frame in the loop: FrameValidator.feed in SYNC mode
    v = FrameValidator(codecs, {"LVDT_Position": 1e-3})
    lvdt = codecs["LVDT_Position"]
    _fill_mid_range(lvdt)
    lvdt.pack(7)
    msg = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False, data=bytes(lvdt.data))
    feed_us = _median_us("feed(msg, 0.0, 7)", {"feed": v.feed, "msg": msg}, number, repeat)
    return {
        "fast": {"pack_median_us": med("fast_pack_us"), "unpack_median_us": med("fast_unpack_us")},
        "cantools": {"pack_median_us": med("cantools_pack_us"),
                     "unpack_median_us": med("cantools_unpack_us")},
        "validator_feed_us": feed_us,
        "messages": rows,
        "number": number, "repeat": repeat,
        "python": sys.version.split()[0], "machine": platform.machine(),
    }


def run(args: argparse.Namespace) -> int:
    doc = measure(args.dbc, args.number, args.repeat)
    print(f"{'message':<22} {'fast pack':>9} {'unpack':>8} {'cantools enc':>12} {'dec':>7}  (us/frame)")
    for r in doc["messages"]:
        print(f"{r['name']:<22} {r['fast_pack_us']:>9.3f} {r['fast_unpack_us']:>8.3f} "
              f"{r['cantools_pack_us']:>12.2f} {r['cantools_unpack_us']:>7.2f}"
              + ("  MISMATCH" if r.get("mismatch") else ""))
    f, c = doc["fast"], doc["cantools"]
    print(f"{'median':<22} {f['pack_median_us']:>9.3f} {f['unpack_median_us']:>8.3f} "
          f"{c['pack_median_us']:>12.2f} {c['unpack_median_us']:>7.2f}")
    print(f"fast vs cantools: pack {c['pack_median_us'] / f['pack_median_us']:.0f}x, unpack "
          f"{c['unpack_median_us'] / f['unpack_median_us']:.0f}x faster; "
          f"FrameValidator.feed (LVDT_Position, SYNC mode) {doc['validator_feed_us']:.3f} us")
    if args.json:
        try:
            p = Path(args.json)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(doc, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {args.json!r}: cannot write ({exc.strerror})") from None
    return 1 if any(r.get("mismatch") for r in doc["messages"]) else 0
