"""``ehs-rt busload``: PLACEHOLDER until its issue lands (replace this whole module)."""

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("busload", help="(not yet built)")
    p.set_defaults(func=lambda args: print("ehs-rt busload: not built yet") or 1)
