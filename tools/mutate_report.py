"""Summarise ``mutmut results --all true`` per module (used by tools/mutate).

Prints a Markdown table over the mutants that ran: module, mutants, killed, survived,
other (timeout, suspicious, no tests, ...), then the names of the survivors
(``mutmut show NAME`` prints a diff). Mutants left out of the run ("not checked") are
counted apart.
"""

from __future__ import annotations

import re
import sys
from collections import Counter, defaultdict

# "    ehs_rt.control.gains.x_pack_gains__mutmut_3: killed" (methods: "xǁClassǁmethod")
LINE = re.compile(r"^\s*(?P<name>\S+?):\s+(?P<status>.+?)\s*$")


def module_of(name: str) -> str:
    """``ehs_rt.runtime.loop.xǁControlLoopǁcycle__mutmut_7`` -> ``ehs_rt.runtime.loop``."""
    parts = name.split(".")
    for i, part in enumerate(parts):
        if part.startswith("x_") or part.startswith("xǁ"):
            return ".".join(parts[:i])
    return ".".join(parts[:-1])


def main(path: str) -> int:
    by_module: dict[str, Counter] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    not_run: Counter = Counter()
    with open(path, encoding="utf-8") as f:
        for line in f:
            m = LINE.match(line)
            if not m:
                continue
            mod, status = module_of(m["name"]), m["status"]
            if status == "not checked":
                not_run[mod] += 1
                continue
            by_module[mod][status] += 1
            if status == "survived":
                survivors[mod].append(m["name"])
    if not by_module:
        print(f"{path}: no mutmut results (did the run start?)", file=sys.stderr)
        return 1
    print("| module | mutants run | killed | survived | other | not run |")
    print("|---|---:|---:|---:|---:|---:|")
    for mod in sorted(by_module):
        c = by_module[mod]
        total = sum(c.values())
        other = total - c["killed"] - c["survived"]
        print(f"| `{mod}` | {total} | {c['killed']} | {c['survived']} | {other} "
              f"| {not_run[mod]} |")
    others = Counter()
    for c in by_module.values():
        others.update({k: v for k, v in c.items() if k not in ("killed", "survived")})
    if others:
        print("\nother: " + ", ".join(f"{v} {k}" for k, v in sorted(others.items())))
    for mod in sorted(survivors):
        print(f"\nsurvived in {mod}:")
        for name in survivors[mod]:
            print(f"  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "mutants/results.txt"))
