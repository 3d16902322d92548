"""``ehs-rt demo``: PLACEHOLDER until its issue lands (replace this whole module)."""

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="(not yet built)")
    p.set_defaults(func=lambda args: print("ehs-rt demo: not built yet") or 1)
