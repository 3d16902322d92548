"""``ehs-rt bench codec``: pack and unpack time per frame, fast codec vs cantools.

For every message of the DBC, with mid-range values in every signal: the fast codec's
``pack(counter)`` and ``unpack(data)`` (E2E CRC computed and checked) against cantools'
``Message.encode(dict)`` and ``Message.decode(bytes)``. A message's figure is the best of
--repeat batches of --number calls (timeit's practice: slower batches measure other load on
the machine, not the code); the headline is the median of those over all messages.
--timer cpu counts this process's CPU time instead of wall time (for a busy machine).
Also times ``FrameValidator.feed`` for the sensor frames (SYNC mode).

Examples:
  ehs-rt bench codec
  ehs-rt bench codec --json artifacts/bench-codec.json
  ehs-rt bench codec --number 2000 --repeat 3          # quick
  ehs-rt bench codec --timer cpu                       # on a machine shared with other work
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
import timeit
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from ehs_rt.can import FrameValidator, load_codecs
from ehs_rt.config import ConfigError

HELP = "pack/unpack microseconds per frame: fast codec vs cantools"


_TIMERS = {"wall": time.perf_counter, "cpu": time.process_time}


def _best_us(stmt: str, env: dict[str, Any], number: int, repeat: int, timer: str) -> float:
    t = timeit.Timer(stmt, globals=env, timer=_TIMERS[timer])
    return min(t.repeat(repeat=repeat, number=number)) / number * 1e6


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


def measure(dbc: str | None = None, number: int = 20000, repeat: int = 7,
            timer: str = "wall") -> dict[str, Any]:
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
            "fast_pack_us": _best_us("pack(5)", env, number, repeat, timer),
            "fast_unpack_us": _best_us("unpack(data)", env, number, repeat, timer),
            "cantools_pack_us": _best_us("encode(ref)", env, slow_n, repeat, timer),
            "cantools_unpack_us": _best_us("decode(data)", env, slow_n, repeat, timer),
        }
        if encode_mismatch := (m.encode(ref) != data):
            row["mismatch"] = encode_mismatch
        rows.append(row)

    def med(key: str) -> float:
        return float(statistics.median(float(r[key]) for r in rows))  # type: ignore[arg-type]

    # the receive path of a sensor frame in the loop: FrameValidator.feed in SYNC mode
    v = FrameValidator(codecs, {"LVDT_Position": 1e-3})
    lvdt = codecs["LVDT_Position"]
    _fill_mid_range(lvdt)
    lvdt.pack(7)
    msg = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False, data=bytes(lvdt.data))
    feed_us = _best_us("feed(msg, 0.0, 7)", {"feed": v.feed, "msg": msg}, number, repeat, timer)
    return {
        "fast": {"pack_median_us": med("fast_pack_us"), "unpack_median_us": med("fast_unpack_us")},
        "cantools": {"pack_median_us": med("cantools_pack_us"),
                     "unpack_median_us": med("cantools_unpack_us")},
        "validator_feed_us": feed_us,
        "messages": rows,
        "number": number, "repeat": repeat, "timer": timer,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": sys.version.split()[0], "machine": platform.machine(),
    }


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench codec``'s flags; the defaults are theirs)."""

    number: int = 20000
    repeat: int = 7
    timer: str = "wall"
    dbc: str | None = None
    json: str | None = None


def run(opts: Options) -> int:
    doc = measure(opts.dbc, opts.number, opts.repeat, opts.timer)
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
    if opts.json:
        try:
            p = Path(opts.json)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(doc, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {opts.json!r}: cannot write ({exc.strerror})") from None
    return 1 if any(r.get("mismatch") for r in doc["messages"]) else 0
