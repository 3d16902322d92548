"""Did the last run of the daemon end uncleanly (SIGKILL, power loss, a crash)?

Two traces tell: the recording's ``PATH.part`` without ``PATH`` (the recorder converts and
removes its part file only at a clean end), and the ``--run-marker`` file, which the daemon
creates at start-up and removes only at a clean end. Either one found at start-up means
the last run never commanded the valve DISABLED nor wrote its summary; with ``[safety]
start_disabled_after_crash = true`` (the default) the daemon then keeps the valve DISABLED
until an operator resets it, even with ``auto_start`` (a ``Restart=on-failure`` unit would
otherwise bring a crashed controller back to ACTIVE by itself).

A run that ends with a fault latched (any exit: SIGTERM, SIGINT, the end of
``--duration``), or still held from such a start, keeps its marker: :meth:`RunMarker.latch`
writes ``latched FAULT_NAME: why`` into it, and the next start comes up DISABLED until an
operator's reset, whatever ``start_disabled_after_crash`` says; an EStop RESET frame
releases it only for a fault the bus may clear (docs/safety.md, "Who may clear what").
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ehs_rt.config import ConfigError
from ehs_rt.runtime.recfiles import part_of


def last_run_unclean(record: str | os.PathLike | None,
                     marker: str | os.PathLike | None) -> str | None:
    """Why the last run counts as unclean (one phrase for the operator's line), or None."""
    reasons = []
    if record is not None:
        final = Path(record)
        part = part_of(final)
        if part.exists() and not final.exists():
            reasons.append(f"its recording {str(part)!r} was never finished")
    if marker is not None and Path(marker).exists():
        reasons.append(f"its run marker {str(marker)!r} is still there")
    return " and ".join(reasons) or None


#: the marker's line that names the fault the run ended latched in
LATCH_PREFIX = "latched "


def last_run_latch(marker: str | os.PathLike | None) -> str | None:
    """The fault the last run ended latched in (its marker's ``latched NAME`` line), or
    None (no marker, or a marker without that line: a crash or a held start)."""
    if marker is None:
        return None
    try:
        text = Path(marker).read_text(errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(LATCH_PREFIX):
            name = line[len(LATCH_PREFIX):].split(":")[0].strip()
            return name or None
    return None


class RunMarker:
    """The ``--run-marker`` file: present while the daemon runs (pid and start time in
    it, for a human), removed by :meth:`clear` at a clean end.

    :raises ConfigError: a marker that cannot be created (missing or read-only folder).
    """

    def __init__(self, path: str | os.PathLike | None, latched: str | None = None) -> None:
        """``latched``: the fault the last run ended latched in; the line stays in the
        marker while this run holds the start for it."""
        self.path = None if path is None else Path(path)
        self._carry = f"{LATCH_PREFIX}{latched}: carried from the last run\n" if latched else ""
        if self.path is None:
            return
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise ConfigError(f"--run-marker {str(self.path)!r}: cannot create "
                              f"({exc.strerror})") from None
        try:
            os.write(fd, (self._carry + f"ehs-rt run pid {os.getpid()} since "
                          f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n").encode())
        except OSError:
            pass  # a full disk: the empty file marks the run as well
        finally:
            os.close(fd)

    def latch(self, fault: str, why: str) -> None:
        """The run ends with ``fault`` latched: the marker stays and says so, so the next
        start holds the valve DISABLED until an operator's reset."""
        if self.path is None:
            return
        try:
            self.path.write_text(f"{LATCH_PREFIX}{fault}: {why}\n"
                                 f"ehs-rt run pid {os.getpid()} ended "
                                 f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n")
        except OSError:
            pass  # the marker itself is still there: the next start holds as after a crash

    def clear(self) -> None:
        """The run ended cleanly: remove the marker."""
        if self.path is not None:
            self.path.unlink(missing_ok=True)
