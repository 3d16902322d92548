"""The cycle recorder: a preallocated ring the loop appends to, drained by a writer thread.

The control loop calls :meth:`Recorder.append` once per cycle with a 1-D float64 row; the
row is copied into a preallocated ``(capacity, n_columns)`` ring (one numpy slice
assignment, no allocation, no lock, no I/O). A non-RT writer thread polls the ring and
appends whole chunks of raw rows to ``PATH.part`` (a small header, then float64 rows) with
plain unbuffered ``write`` calls, which release the GIL. :meth:`close` drains the rest,
joins the writer and converts the part file into the requested format:

- ``.npz``: one array per column (``np.load(path)["x1"]``);
- ``.csv``: a header line with the column names, then one row per cycle (``%.17g``: exact);
- ``None``: nothing on disk; :meth:`data` returns the columns from memory.

The formats are only written at close (after the loop has stopped), so the writer thread
never runs a Python-level formatting loop that would keep the GIL from the loop thread.

Nothing is lost or overwritten:

- an existing ``PATH`` or ``PATH.part`` (a crash's) is moved aside under the next free
  number before the run starts (:func:`ehs_rt.runtime.recfiles.keep_earlier`; listed in
  :attr:`Recorder.kept`), and the new part file is created exclusively;
- if the process dies without ``close`` (SIGKILL, power), ``PATH.part`` keeps everything
  the writer had written; :meth:`Recorder.load` reads part files too;
- a write that fails (disk full, unwritable) stops the recording, not the loop: the
  reason is in :attr:`Recorder.error`, ``on_error`` is called once (from the writer
  thread), and :meth:`close` neither raises nor leaves a temporary file; the rows written
  so far end up in ``PATH.incomplete.part`` (:attr:`Recorder.saved_path`; a ``.part`` left
  as it was would read as a crash at the next start). The same when the final file does
  not fit.

If the writer falls a whole ring behind (a stalled disk), new rows are dropped and
counted in :attr:`dropped` rather than blocking the loop.

Example::

    rec = Recorder("run.npz", columns=("t", "x1d", "y", "u"))
    row = np.zeros(4)
    for k in range(n):
        row[:] = (t, x1d, y, u)
        rec.append(row)
    rec.close()                       # idempotent; also safe from a signal handler
    data = Recorder.load("run.npz")   # {"t": array, "x1d": array, ...}
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_rt.outputs import remove_quietly
from ehs_rt.runtime.recfiles import (FORMATS, PART_SUFFIX, RecordingError, format_of, header,
                                     keep_earlier, load_recording, part_of, part_rows,
                                     read_part, write_csv)

__all__ = ["FORMATS", "PART_SUFFIX", "Recorder", "RecordingError"]

log = logging.getLogger("ehs_rt.runtime.recorder")


def _open_new(path: Path) -> Any:
    """The part file: created exclusively (never truncates), unbuffered."""
    return open(path, "xb", buffering=0)


class Recorder:
    """Per-cycle rows into a ring buffer, written to ``path`` by a background thread.

    :param path: ``.npz`` or ``.csv`` file, or None to keep the rows in memory only.
    :param columns: column names, the order of every row.
    :param capacity: ring rows (the writer may fall this far behind before rows drop).
    :param chunk: rows per write (at most half the ring); the writer also writes a
        partial chunk every ``flush_s`` seconds so a crash loses little.
    :param flush_s: longest time rows wait in the ring before the writer writes them.
    :param on_error: called once, from the writer thread, with a one-line message when a
        write first fails (the loop goes on; the recording stops there).
    :param opener: opens the part file for writing (default: exclusive create,
        unbuffered); tests inject a file that fails.
    :raises RecordingError: unknown format, duplicate columns, a folder that is missing,
        an earlier recording that cannot be moved aside, or a part file that cannot be
        started (e.g. a disk already full).
    """

    def __init__(self, path: str | os.PathLike | None, columns: Sequence[str], *,
                 capacity: int = 2**16, chunk: int = 1024, flush_s: float = 0.25,
                 on_error: Callable[[str], None] | None = None,
                 opener: Callable[[Path], Any] | None = None) -> None:
        self.columns = tuple(columns)
        if not self.columns or len(set(self.columns)) != len(self.columns):
            raise RecordingError(f"recorder columns must be unique and non-empty: {columns!r}")
        if capacity < 2 or chunk < 1:
            raise RecordingError(f"recorder needs capacity >= 2 and chunk >= 1, "
                                 f"got capacity={capacity}, chunk={chunk}")
        chunk = min(chunk, capacity // 2)  # the writer must start before the ring is full
        self.path = None if path is None else Path(path)
        self.format = None if self.path is None else format_of(self.path)
        self.capacity = int(capacity)
        self.chunk = int(chunk)
        self.flush_s = float(flush_s)
        self.on_error = on_error
        self._ring = np.zeros((self.capacity, len(self.columns)))
        self._head = 0          # rows appended (written only by the producer)
        self._tail = 0          # rows taken out by the writer (written only by the writer)
        self.dropped = 0        # rows lost because the ring was full
        #: rows not written because a write had failed before (disk full, ...)
        self.unwritten = 0
        #: earlier files moved aside before this run: [(old path, new path), ...]
        self.kept: list[tuple[Path, Path]] = []
        #: why the recording is incomplete (first failure), None while it is not
        self.error: str | None = None
        self._closed = False
        self._closer = 0        # thread ident running close()
        self._final_count: int | None = None
        self._done = threading.Event()  # close() finished: the file is complete
        self._stop = False
        self._chunks: list[np.ndarray] = []  # memory-only mode
        self._part: Any = None
        self._header = header(self.columns)
        self.part_path: Path | None = None
        if self.path is not None:
            if self.path.is_dir():
                raise RecordingError(f"recording {str(self.path)!r} is a directory, "
                                     "expected a .npz or .csv file")
            if not self.path.parent.is_dir():
                raise RecordingError(f"cannot write recording {str(self.path)!r}: "
                                     f"no folder {str(self.path.parent)!r}")
            self.kept = keep_earlier(self.path)
            self.part_path = part_of(self.path)
            self._start_part(opener or _open_new)
        self._thread = threading.Thread(target=self._writer, name="ehs-recorder", daemon=True)
        self._thread.start()

    def _start_part(self, opener: Callable[[Path], Any]) -> None:
        assert self.part_path is not None
        try:
            self._part = opener(self.part_path)
        except OSError as exc:
            raise RecordingError(f"cannot write recording {str(self.path)!r}: "
                                 f"{exc.strerror}") from None
        try:
            self._write(memoryview(self._header))
        except OSError as exc:  # nothing recorded yet: leave nothing behind
            self._close_part()
            remove_quietly(self.part_path)
            raise RecordingError(f"cannot write recording {str(self.path)!r}: "
                                 f"{exc.strerror}") from None

    # --- hot path -------------------------------------------------------------------------
    def append(self, row: np.ndarray) -> None:
        """Copy one row (1-D float64, ``len(columns)``) into the ring. O(1), never blocks;
        a full ring drops the row and counts it; after close rows are ignored."""
        head = self._head
        if head - self._tail >= self.capacity or self._stop:
            if not self._stop:
                self.dropped += 1
            return
        self._ring[head % self.capacity] = row
        self._head = head + 1

    @property
    def count(self) -> int:
        """Rows recorded (appended and not dropped): after close, the rows in the file."""
        return self._head if self._final_count is None else self._final_count

    @property
    def complete(self) -> bool:
        """No write failed (so far; after close: the final file holds every row)."""
        return self.error is None

    def summary(self) -> dict[str, Any] | None:
        """The recording's entry of a run's figures (None in memory-only mode)."""
        if self.path is None:
            return None
        return {"path": str(self.saved_path), "rows": self.count, "complete": self.complete,
                "error": self.error, "kept": [[str(a), str(b)] for a, b in self.kept]}

    @property
    def saved_path(self) -> Path | None:
        """Where the rows are after close: the final file, or the part file when the
        recording is incomplete (None in memory-only mode)."""
        if self.path is None:
            return None
        return self.path if self.error is None else self.part_path

    # --- writer thread ----------------------------------------------------------------------
    def _writer(self) -> None:
        poll = min(0.02, self.flush_s)
        last = time.monotonic()
        try:
            while True:
                stopping = self._stop
                n = self._head - self._tail
                now = time.monotonic()
                if n >= self.chunk or (n > 0 and (stopping or now - last >= self.flush_s)):
                    self._drain(min(n, self.chunk) if not stopping else n)
                    last = now
                    continue
                if stopping:
                    return
                time.sleep(poll)
        except BaseException as exc:  # never the loop's problem; close() reports it
            self._fail(f"the writer stopped: {exc!r}")

    def _drain(self, n: int) -> None:
        """Hand ``n`` rows from the tail to the sink, then free them (advance the tail)."""
        start = self._tail % self.capacity
        first = min(n, self.capacity - start)
        self._sink(self._ring[start:start + first])
        if n > first:
            self._sink(self._ring[: n - first])
        self._tail += n

    def _sink(self, rows: np.ndarray) -> None:
        if self._part is None:
            self._chunks.append(rows.copy())
        elif self.error is not None:
            self.unwritten += len(rows)  # the recording stopped at the failed write
        else:
            try:
                self._write(memoryview(rows).cast("B"))  # type: ignore[arg-type]  # C-contiguous rows; no GIL held
            except OSError as exc:
                self.unwritten += len(rows)
                self._fail(f"write failed ({exc.strerror or exc}) after "
                           f"{self._rows_on_disk()} rows")

    def _write(self, data: memoryview) -> None:
        """Write all of ``data`` (an unbuffered write may take only part of it)."""
        while data:
            n = self._part.write(data)
            if not n:
                raise OSError(0, "the file took no bytes")
            data = data[n:]

    def _rows_on_disk(self) -> int:
        assert self.part_path is not None
        return part_rows(self.part_path, len(self.columns), len(self._header))

    def _fail(self, reason: str) -> None:
        """The first failure is the one reported (and ``on_error`` called once)."""
        if self.error is not None:
            return
        kept = "; the rows written so far are kept" if self.part_path else ""
        self.error = f"recording {str(self.path)!r}: {reason}{kept}"
        if self.on_error is not None:
            try:
                self.on_error(self.error)
            except Exception:  # noqa: BLE001 - a reporting callback must not stop the writer
                log.exception("recorder: on_error callback failed")

    # --- shutdown -------------------------------------------------------------------------
    def close(self) -> None:
        """Write everything and finish the file. Idempotent; later rows are ignored.

        Safe from a signal handler and from ``finally`` both (the second call returns
        at once, or waits until the first one finished when it runs in another thread).
        Never raises for a failed write: :attr:`error` says what happened, the rows
        written stay in the part file (:attr:`saved_path`), no temporary file is left.
        """
        if self._closed:
            if threading.get_ident() != self._closer:  # same thread: a signal handler
                self._done.wait(timeout=60.0)          # interrupting close() itself
            return
        self._closed = True
        self._closer = threading.get_ident()
        self._stop = True
        self._thread.join()
        self._final_count = self._tail  # a row being appended while we closed is not in
        try:
            if self._part is not None:
                self._close_part()
                if self.error is None:
                    self._finish_file()
                if self.error is not None:
                    self._final_count = self._rows_on_disk()
                    self._set_aside_incomplete()
        finally:
            self._done.set()
        if self.dropped:
            log.warning("recorder: %d rows dropped (writer fell %d rows behind)",
                        self.dropped, self.capacity)

    def _close_part(self) -> None:
        try:
            self._part.close()
        except OSError as exc:
            self._fail(f"closing the part file failed ({exc.strerror or exc})")

    def _set_aside_incomplete(self) -> None:
        """A clean end with an incomplete recording: ``PATH.part`` becomes
        ``PATH.incomplete.part`` (still a part file: ``ehs-rt plot`` reads it), so that
        the next start does not take it for the trace of a crash."""
        assert self.path is not None and self.part_path is not None
        target = self.path.with_name(self.path.name + ".incomplete" + PART_SUFFIX)
        try:
            self.kept += keep_earlier(target, part=False)
            os.replace(self.part_path, target)
        except (OSError, RecordingError):
            return  # it stays a .part: the next start then holds the valve until a reset
        self.part_path = target

    def _finish_file(self) -> None:
        """The part file into the final format, through a temporary file that is renamed
        (or removed, when it does not fit: the part file then stays)."""
        assert self.path is not None and self.part_path is not None
        tmp = self.path.with_name(self.path.name + ".tmp" + self.path.suffix)
        try:
            data = read_part(self.part_path)
            if self.format == ".npz":
                np.savez(tmp, **data)  # type: ignore[arg-type]
            else:
                write_csv(tmp, self.columns, data)
            self.kept += keep_earlier(self.path, part=False)  # appeared during the run
            os.replace(tmp, self.path)
        except (OSError, RecordingError) as exc:
            remove_quietly(tmp)
            why = getattr(exc, "strerror", None) or str(exc)
            self._fail(f"the {self.format} file could not be written ({why})")
            return
        remove_quietly(self.part_path)  # (left behind, it reads as clean: the final file is there)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading --------------------------------------------------------------------------
    def data(self) -> dict[str, np.ndarray]:
        """The recorded columns (memory-only mode, or a file-backed recorder after close:
        read from :attr:`saved_path`)."""
        if not self._closed:
            raise RecordingError("Recorder.data() needs close() first")
        if self._part is None:
            rows = (np.concatenate(self._chunks) if self._chunks
                    else np.zeros((0, len(self.columns))))
            return {c: rows[:, i].copy() for i, c in enumerate(self.columns)}
        assert self.saved_path is not None
        return Recorder.load(self.saved_path)

    @staticmethod
    def load(path: str | os.PathLike) -> dict[str, np.ndarray]:
        """Columns of a recording: ``.npz``, ``.csv`` or an unfinished ``.part`` file.

        :raises FileNotFoundError: no such file.
        :raises RecordingError: not a recording (names the file and what is wrong).
        """
        return load_recording(path)
