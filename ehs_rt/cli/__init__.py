"""``ehs-rt``: the command line. Each subcommand lives in its own module of this package
with ``add_parser(subparsers)`` (which sets ``func``) so this file never grows per command.

Exit codes: 0 success, 1 a run that completed but failed its goal (e.g. a fault),
2 bad input (usage, configuration, missing file or interface), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from ehs_rt import __version__
from ehs_rt.usage import OneLineParser
from ehs_rt.config import ConfigError

#: subcommand name -> module defining ``add_parser(subparsers)``
COMMANDS = {
    "sim": "ehs_rt.cli.sim",
    "reproduce": "ehs_rt.cli.reproduce",
    "run": "ehs_rt.cli.run",
    "demo": "ehs_rt.cli.demo",
    "plot": "ehs_rt.cli.plot",
    "busload": "ehs_rt.cli.busload",
    "bench": "ehs_rt.cli.bench",
    "identify": "ehs_rt.cli.identify",
    "tune": "ehs_rt.cli.tune",
}


#: subcommand -> the extra it needs whatever its flags (every ``--plot`` needs "plot")
COMMAND_EXTRAS = {"identify": "commission", "tune": "commission", "plot": "plot",
                  "reproduce": "plot"}


def require_extras(args: argparse.Namespace) -> None:
    """A command that needs an extra this install lacks stops here, before any work, with
    one line naming the extra (:mod:`ehs_rt.extras`)."""
    from ehs_rt import extras

    extra = COMMAND_EXTRAS.get(args.command)
    if args.command == "reproduce" and getattr(args, "no_figures", False):
        extra = None
    if extra is not None:
        extras.require(extra, f"ehs-rt {args.command}")
    if getattr(args, "plot", None):
        extras.require("plot", f"ehs-rt {args.command} --plot")


EPILOG = """\
exit codes: 0 success, 1 a run that completed but failed its goal (e.g. it ended in FAULT),
2 bad input (usage, configuration, missing file or interface), 130 interrupted.
axis files (--config): one TOML serves every program; each refuses a table no program
reads and a top-level key that is not a table, and checks every key and value of the
tables it reads (its --config help lists them); the keys of the other programs' tables
are checked by those programs (ehs-rt sim leaves [loop] to ehs-rt run and demo).
'ehs-rt COMMAND --help' describes each command, with examples."""

#: Sphinx roles (:func:`x`, :class:`~a.b.C`) in the docstrings that --help shows
_ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")


class UsageError(Exception):
    """Bad command-line input found after parsing; printed as one line, exit 2."""


def plain(text: str | None) -> str | None:
    """A docstring as --help prints it: no reStructuredText markup (double backquotes,
    roles such as :func:, a literal block's '::')."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return re.sub(r"::$", ":", text.replace("``", ""), flags=re.M)


def plain_help(parser: argparse.ArgumentParser) -> None:
    """:func:`plain` on the description, epilog and every option's help of ``parser`` and
    of its subcommands, recursively (the docstrings stay as Sphinx reads them)."""
    parser.description = plain(parser.description)
    parser.epilog = plain(parser.epilog)
    for action in parser._actions:
        action.help = plain(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = plain(choice.help)
            for sub in set(action.choices.values()):
                plain_help(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="ehs-rt",
        description="Real-time velocity-free tracking control of an electrohydraulic servo "
        "axis over CAN\n(command-filtered backstepping with a cascaded adaptive ESO).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ehs-rt {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="debug messages too (before the command: ehs-rt -v run ...)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="only warnings and errors (no statistics line, no state changes; "
                             "the summary table stays)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS.values():
        importlib.import_module(module).add_parser(sub)
    plain_help(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from ehs_rt.logs import level_for, setup_logging

    setup_logging(level_for(args.verbose, args.quiet))
    try:
        require_extras(args)
        return int(args.func(args) or 0)
    except (ConfigError, UsageError, FileNotFoundError) as exc:
        print(f"ehs-rt {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # a path the early check does not know of
        from ehs_rt import extras

        extra = extras.extra_of(exc.name or "")
        if extra is None:
            raise
        print(f"ehs-rt {args.command}: error: "
              f"{extras.message(f'ehs-rt {args.command}', exc.name or '', extra)}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ehs-rt {args.command}: interrupted", file=sys.stderr)
        return 130


def program() -> None:
    """The ``ehs-rt`` console script (:func:`ehs_rt.usage.run_program` around :func:`main`)."""
    from ehs_rt.usage import run_program

    run_program(main)
