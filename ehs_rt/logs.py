"""Operational messages of ``ehs-rt`` and ``ehs-plant`` through :mod:`logging`, with levels.

One handler on the root logger writes each record's message to stderr as the line it
always was (``FAULT ...``, ``warning: ...``, the statistics line); under systemd (the
shipped unit: ``JOURNAL_STREAM`` is set) each line starts with its syslog priority
(``<3>`` error, ``<4>`` warning, ``<6>`` info, ``<7>`` debug), which the journal reads as
the message's priority (``journalctl -p warning`` shows faults and warnings only).
``-v`` shows debug messages, ``-q`` only warnings and errors; the run's summary table is
printed, not logged, so ``-q`` keeps it.
"""

from __future__ import annotations

import logging
import os
import sys

__all__ = ["level_for", "setup_logging"]

#: logging level -> syslog priority (sd-daemon(3) prefixes)
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
             logging.CRITICAL: 2}


def level_for(verbose: bool = False, quiet: bool = False) -> int:
    """-v: DEBUG, -q: WARNING, neither: INFO (-v wins over -q)."""
    return logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO


class _Stderr(logging.Handler):
    """Writes to the ``sys.stderr`` of the moment (a test's captured one too); with
    ``info_to_stdout`` the records below WARNING to ``sys.stdout``."""

    def __init__(self, journal: bool, info_to_stdout: bool = False) -> None:
        super().__init__()
        self.journal = journal
        self.info_to_stdout = info_to_stdout

    def emit(self, record: logging.LogRecord) -> None:
        try:
            out = sys.stdout if self.info_to_stdout and record.levelno < logging.WARNING \
                else sys.stderr
            out.write(self.format(record) + "\n")
            out.flush()
        except Exception:  # noqa: BLE001 - logging must never raise into the program
            self.handleError(record)

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.exc_info:
            text += "\n" + logging.Formatter().formatException(record.exc_info)
        if self.journal:
            prio = _PRIORITY.get(record.levelno, 6)
            return "\n".join(f"<{prio}>{line}" for line in text.splitlines() or [""])
        return text


def setup_logging(level: int = logging.INFO, info_to_stdout: bool = False) -> None:
    """The programs' logging: messages at ``level`` and above to stderr (see the module;
    ``info_to_stdout``: below WARNING to stdout, ``ehs-plant``'s status lines); called
    again (a test running several commands) it replaces its own handler."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if isinstance(h, _Stderr)]:
        root.removeHandler(h)
    root.addHandler(_Stderr(bool(os.environ.get("JOURNAL_STREAM")), info_to_stdout))
    root.setLevel(level)
