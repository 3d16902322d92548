"""``ehs-rt sim``: PLACEHOLDER until its issue lands (replace this whole module)."""

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="(not yet built)")
    p.set_defaults(func=lambda args: print("ehs-rt sim: not built yet") or 1)
