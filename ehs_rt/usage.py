"""The argument parser of every command (``ehs-rt``, ``ehs-plant``): a usage error is one
line, exit 2.

argparse prints the whole usage block before its error; a mistyped flag would then scroll
the one line that matters (which flag, which value, what is valid) off a journal. This
parser prints only ``PROG: error: MESSAGE (see PROG --help)``. Subparsers inherit the class.
"""

from __future__ import annotations

import argparse
from typing import NoReturn


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line on stderr, exit 2."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())  # argparse's messages never need more than a line
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")
