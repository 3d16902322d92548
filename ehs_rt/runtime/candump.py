"""``--candump FILE``: every frame on the bus into a ``can.Logger`` file, from a thread of
its own (not the loop's), through a second bus object.

Unlike ``can.Notifier``, :meth:`CandumpWriter.stop` first writes what is still queued (the
shutdown commands the daemon sent just before), for at most ``drain_s``: on a bus that
never falls silent (a real-time emulator's 100 Hz Valve_Status) "until nothing is left"
would never end, and the bus would then be shut down under a thread still reading it.
Nothing the bus or the disk does ends the thread with a traceback: a failed receive is
counted, a failed write (disk full) stops the log with one warning (``on_error``) and
leaves what was written; an existing log is moved aside first, as recordings are.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from ehs_rt.config import ConfigError
from ehs_rt.runtime.recfiles import keep_earlier


def log_formats() -> tuple[str, ...]:
    """File suffixes python-can's ``can.Logger`` writes (``.log`` is candump -L)."""
    try:
        from can.io.logger import MESSAGE_WRITERS
    except ImportError:  # an older python-can: its documented set
        return (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc", ".txt")
    return tuple(sorted(MESSAGE_WRITERS))


def check_log_path(path: str) -> None:
    """A ``--candump`` path python-can can write (suffix; the folder is checked apart).

    :raises ConfigError: naming the path and the valid suffixes.
    """
    suffixes = [x.lower() for x in Path(path).suffixes]
    if suffixes[-1:] == [".gz"]:  # python-can compresses text formats
        suffixes.pop()
    suffix = suffixes[-1] if suffixes else ""
    if suffix not in log_formats():
        raise ConfigError(f"--candump {path!r}: python-can writes no {suffix or '(none)'!r} "
                          f"log; valid suffixes: {', '.join(log_formats())}")


class CandumpWriter:
    """Logs every frame of ``bus`` into ``path`` from a daemon thread.

    :param bus: a bus object of its own (no receive filters), shut down by the caller
        after :meth:`stop`.
    :param path: the log file (``can.Logger`` picks the format by suffix).
    :param on_error: called once with a one-line message when a write first fails.
    :raises ConfigError: a suffix python-can cannot write, or a file it cannot create.
    """

    def __init__(self, bus: Any, path: str, poll_s: float = 0.1, drain_s: float = 0.5,
                 on_error: Callable[[str], None] | None = None) -> None:
        check_log_path(path)
        self.bus = bus
        self.path = path
        self.kept = keep_earlier(Path(path), part=False)
        try:
            self.writer = can.Logger(path)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--candump {path!r}: cannot write "
                              f"({getattr(exc, 'strerror', None) or exc})") from None
        self.poll_s = poll_s
        self.drain_s = drain_s
        self.on_error = on_error
        self.frames = 0          #: frames written
        self.rx_errors = 0       #: failed receives (interface down, ...)
        self.error: str | None = None  #: why the log is incomplete, None while it is not
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ehs-candump", daemon=True)
        self._thread.start()

    @property
    def complete(self) -> bool:
        return self.error is None

    def _recv(self, timeout: float) -> Any:
        try:
            return self.bus.recv(timeout)
        except (can.CanError, OSError, ValueError):
            self.rx_errors += 1
            time.sleep(timeout)  # a dead interface does not become a busy loop
            return None

    def _write(self, msg: Any) -> None:
        if self.error is not None:
            return
        try:
            self.writer(msg)
            self.frames += 1
        except (OSError, ValueError) as exc:
            self._fail(f"write failed ({getattr(exc, 'strerror', None) or exc}) after "
                       f"{self.frames} frames")

    def _fail(self, reason: str) -> None:
        if self.error is not None:
            return
        self.error = f"--candump {self.path!r}: {reason}; the frames so far are kept"
        if self.on_error is not None:
            self.on_error(self.error)

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._recv(self.poll_s)
            if msg is not None:
                self._write(msg)
        end = time.monotonic() + self.drain_s  # stopped: what is queued, not what follows
        while time.monotonic() < end:
            msg = self._recv(0.0)
            if msg is None:
                return
            self._write(msg)

    def stop(self, timeout: float = 5.0) -> None:
        """Write what is queued (at most ``drain_s``), then close the log (idempotent)."""
        self._stop.set()
        self._thread.join(timeout)
        try:
            self.writer.stop()
        except (OSError, ValueError) as exc:  # the last buffer did not fit
            self._fail(f"closing the log failed ({getattr(exc, 'strerror', None) or exc})")
