"""Did the last run of the daemon end uncleanly (SIGKILL, power loss, a crash)?

Two traces tell: the recording's ``PATH.part`` without ``PATH`` (the recorder converts and
removes its part file only at a clean end), and the ``--run-marker`` file, which the daemon
creates at start-up and removes only at a clean end. Either one found at start-up means
the last run never commanded the valve DISABLED nor wrote its summary; with ``[safety]
start_disabled_after_crash = true`` (the default) the daemon then keeps the valve DISABLED
until an operator resets it, even with ``auto_start`` (a ``Restart=on-failure`` unit would
otherwise bring a crashed controller back to ACTIVE by itself).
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


class RunMarker:
    """The ``--run-marker`` file: present while the daemon runs (pid and start time in
    it, for a human), removed by :meth:`clear` at a clean end.

    :raises ConfigError: a marker that cannot be created (missing or read-only folder).
    """

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = None if path is None else Path(path)
        if self.path is None:
            return
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise ConfigError(f"--run-marker {str(self.path)!r}: cannot create "
                              f"({exc.strerror})") from None
        try:
            os.write(fd, f"ehs-rt run pid {os.getpid()} since "
                         f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n".encode())
        except OSError:
            pass  # a full disk: the empty file marks the run as well
        finally:
            os.close(fd)

    def clear(self) -> None:
        """The run ended cleanly: remove the marker."""
        if self.path is not None:
            self.path.unlink(missing_ok=True)
