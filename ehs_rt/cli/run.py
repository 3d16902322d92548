"""``ehs-rt run``: PLACEHOLDER until its issue lands (replace this whole module)."""

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="(not yet built)")
    p.set_defaults(func=lambda args: print("ehs-rt run: not built yet") or 1)
