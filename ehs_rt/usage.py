"""The argument parser of every command (``ehs-rt``, ``ehs-plant``): a usage error is one
line, exit 2.

argparse prints the whole usage block before its error; a mistyped flag would then scroll
the one line that matters (which flag, which value, what is valid) off a journal. This
parser prints only ``PROG: error: MESSAGE (see PROG --help)``. Subparsers inherit the class.
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Callable, NoReturn


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line on stderr, exit 2."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())  # argparse's messages never need more than a line
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


def run_program(main: Callable[[], int]) -> NoReturn:
    """A console script's entry: exit with ``main()``'s code, and keep it.

    A program restores its SIGINT / SIGTERM handlers when its run ends; a signal that
    arrives after that, while the interpreter shuts down (seconds on a slow machine),
    would kill the process and turn its exit code (0 done, 1 failed) into 143. The
    process is ending anyway, so from here on both signals are ignored.
    """
    code = main()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)
