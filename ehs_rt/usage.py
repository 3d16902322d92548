"""The argument parser of every command (``ehs-rt``, ``ehs-plant``): a usage error is one
line, exit 2.

argparse prints the whole usage block before its error; a mistyped flag would then scroll
the one line that matters (which flag, which value, what is valid) off a journal. This
parser prints only ``PROG: error: MESSAGE (see PROG --help)``. Subparsers inherit the class.
An option no parser knows is named with the subcommand it was given to and that
subcommand's nearest option (``ehs-rt sim: error: unknown option '--duratoin'; did you mean
--duration? (see ehs-rt sim --help)``), not as the top-level parser's "unrecognized
arguments".
"""

from __future__ import annotations

import argparse
import difflib
import signal
import sys
from collections.abc import Sequence
from typing import Callable, NoReturn


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line on stderr, exit 2."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())  # argparse's messages never need more than a line
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")

    def parse_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                   namespace: argparse.Namespace | None = None) -> argparse.Namespace:
        argv = sys.argv[1:] if args is None else list(args)
        ns, extras = self.parse_known_args(argv, namespace)
        if extras:
            self._innermost(argv).unknown(extras[0])
        return ns

    def _innermost(self, argv: list[str]) -> OneLineParser:
        """The (sub)command parser the words of ``argv`` choose, from this one down."""
        parser: OneLineParser = self
        for word in argv:
            subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
            if subs and word in subs[0].choices:
                parser = subs[0].choices[word]
        return parser

    def unknown(self, word: str) -> NoReturn:
        """Exit 2 on ``word``, which no option of this parser takes: one line, with the
        nearest option this parser has."""
        if not word.startswith("-"):
            self.error(f"unexpected argument {word!r}")
        flag = word.split("=", 1)[0]
        options = [o for a in self._actions for o in a.option_strings]
        near = difflib.get_close_matches(flag, options, n=1, cutoff=0.5)
        hint = f"; did you mean {near[0]}?" if near else f"; valid: {', '.join(sorted(options))}"
        self.error(f"unknown option {flag!r}{hint}")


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
