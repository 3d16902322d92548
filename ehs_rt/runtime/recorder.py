"""The cycle recorder: a preallocated ring the loop appends to, drained by a writer thread.

The control loop calls :meth:`Recorder.append` once per cycle with a 1-D float64 row; the
row is copied into a preallocated ``(capacity, n_columns)`` ring (one numpy slice
assignment, no allocation, no lock, no I/O). A non-RT writer thread polls the ring and
appends whole chunks of raw rows to ``PATH.part`` (a small header, then float64 rows) with
plain ``write`` calls, which release the GIL. :meth:`close` drains the rest, joins the
writer and converts the part file into the requested format:

- ``.npz``: one array per column (``np.load(path)["x1"]``);
- ``.csv``: a header line with the column names, then one row per cycle (``%.17g``: exact);
- ``None``: nothing on disk; :meth:`data` returns the columns from memory.

The formats are only written at close (after the loop has stopped), so the writer thread
never runs a Python-level formatting loop that would keep the GIL from the loop thread.
If the process dies without ``close`` (SIGKILL, power), ``PATH.part`` keeps everything
the writer had flushed; :meth:`Recorder.load` reads part files too.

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

import json
import logging
import os
import threading
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ehs_rt.config import ConfigError

log = logging.getLogger("ehs_rt.runtime.recorder")

FORMATS = (".npz", ".csv")
PART_SUFFIX = ".part"
_MAGIC = b"EHSREC1\n"


class RecordingError(ConfigError):
    """A recording path or file is unusable; the message says which and why."""


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise RecordingError(f"recording file {str(path)!r}: unknown format {suffix or '(none)'!r};"
                             f" valid: {', '.join(FORMATS)}")
    return suffix


class Recorder:
    """Per-cycle rows into a ring buffer, written to ``path`` by a background thread.

    :param path: ``.npz`` or ``.csv`` file, or None to keep the rows in memory only.
    :param columns: column names, the order of every row.
    :param capacity: ring rows (the writer may fall this far behind before rows drop).
    :param chunk: rows per write (at most half the ring); the writer also writes a
        partial chunk every ``flush_s`` seconds so a crash loses little.
    :param flush_s: longest time rows wait in the ring before the writer writes them.
    :raises RecordingError: unknown format, duplicate columns, or a folder that is missing.
    """

    def __init__(self, path: str | os.PathLike | None, columns: Sequence[str], *,
                 capacity: int = 2**16, chunk: int = 1024, flush_s: float = 0.25) -> None:
        self.columns = tuple(columns)
        if not self.columns or len(set(self.columns)) != len(self.columns):
            raise RecordingError(f"recorder columns must be unique and non-empty: {columns!r}")
        if capacity < 2 or chunk < 1:
            raise RecordingError(f"recorder needs capacity >= 2 and chunk >= 1, "
                                 f"got capacity={capacity}, chunk={chunk}")
        chunk = min(chunk, capacity // 2)  # the writer must start before the ring is full
        self.path = None if path is None else Path(path)
        self.format = None if self.path is None else _format_of(self.path)
        self.capacity = int(capacity)
        self.chunk = int(chunk)
        self.flush_s = float(flush_s)
        self._ring = np.zeros((self.capacity, len(self.columns)))
        self._head = 0          # rows appended (written only by the producer)
        self._tail = 0          # rows taken out by the writer (written only by the writer)
        self.dropped = 0        # rows lost because the ring was full
        self._closed = False
        self._closer = 0        # thread ident running close()
        self._final_count: int | None = None
        self._done = threading.Event()  # close() finished: the file is complete
        self._stop = False
        self._error: BaseException | None = None
        self._chunks: list[np.ndarray] = []  # memory-only mode
        self._part = None
        if self.path is not None:
            self.part_path = self.path.with_name(self.path.name + PART_SUFFIX)
            try:
                self._part = open(self.part_path, "wb")
            except OSError as exc:
                raise RecordingError(f"cannot write recording {str(self.path)!r}: "
                                     f"{exc.strerror}") from None
            header = json.dumps({"columns": self.columns}).encode()
            self._part.write(_MAGIC + len(header).to_bytes(4, "little") + header)
            self._part.flush()
        else:
            self.part_path = None
        self._thread = threading.Thread(target=self._writer, name="ehs-recorder", daemon=True)
        self._thread.start()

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
        except BaseException as exc:  # a full disk must not kill the loop; close() reports it
            self._error = exc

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
        else:
            self._part.write(rows.data)  # a C-contiguous block of rows; releases the GIL
            self._part.flush()

    # --- shutdown -------------------------------------------------------------------------
    def close(self) -> None:
        """Write everything and finish the file. Idempotent; later rows are ignored.

        Safe from a signal handler and from ``finally`` both (the second call returns
        at once, or waits until the first one finished when it runs in another thread).
        :raises RecordingError: if the writer failed (disk full, ...), with the reason.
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
                self._part.close()
                if self._error is None:
                    self._finish_file()
        finally:
            self._done.set()
        if self.dropped:
            log.warning("recorder: %d rows dropped (writer fell %d rows behind)",
                        self.dropped, self.capacity)
        if self._error is not None:
            raise RecordingError(f"recording {str(self.path)!r} incomplete: {self._error}")

    def _finish_file(self) -> None:
        assert self.path is not None and self.part_path is not None
        data = _read_part(self.part_path)
        tmp = self.path.with_name(self.path.name + ".tmp" + self.path.suffix)
        if self.format == ".npz":
            np.savez(tmp, **data)
        else:
            _write_csv(tmp, self.columns, data)
        os.replace(tmp, self.path)
        self.part_path.unlink()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading --------------------------------------------------------------------------
    def data(self) -> dict[str, np.ndarray]:
        """The recorded columns (memory-only mode, or a file-backed recorder after close)."""
        if self._part is None:
            if not self._closed:
                raise RecordingError("Recorder.data() needs close() first")
            rows = (np.concatenate(self._chunks) if self._chunks
                    else np.zeros((0, len(self.columns))))
            return {c: rows[:, i].copy() for i, c in enumerate(self.columns)}
        if not self._closed:
            raise RecordingError("Recorder.data() needs close() first")
        return Recorder.load(self.path)

    @staticmethod
    def load(path: str | os.PathLike) -> dict[str, np.ndarray]:
        """Columns of a recording: ``.npz``, ``.csv`` or an unfinished ``.part`` file.

        :raises FileNotFoundError: no such file.
        :raises RecordingError: not a recording (names the file and what is wrong).
        """
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"recording {str(p)!r} not found")
        if p.is_dir():
            raise RecordingError(f"recording {str(p)!r} is a directory, expected a "
                                 f".npz or .csv file")
        suffix = p.suffix.lower()
        try:
            if suffix == PART_SUFFIX:
                return _read_part(p)
            if suffix == ".npz":
                with np.load(p, allow_pickle=False) as z:
                    return {k: np.asarray(z[k], dtype=float) for k in z.files}
            if suffix == ".csv":
                return _read_csv(p)
        except RecordingError:
            raise
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise RecordingError(f"recording {str(p)!r} is not a valid {suffix} recording: "
                                 f"{exc}") from None
        raise RecordingError(f"recording {str(p)!r}: unknown format {suffix or '(none)'!r}; "
                             f"valid: .npz, .csv, {PART_SUFFIX}")


def _read_part(path: Path) -> dict[str, np.ndarray]:
    raw = path.read_bytes()
    if not raw.startswith(_MAGIC):
        raise RecordingError(f"recording {str(path)!r} is not a recorder part file")
    n = int.from_bytes(raw[len(_MAGIC):len(_MAGIC) + 4], "little")
    start = len(_MAGIC) + 4
    columns = json.loads(raw[start:start + n])["columns"]
    body = raw[start + n:]
    width = 8 * len(columns)
    rows = np.frombuffer(body[: len(body) - len(body) % width], dtype=np.float64)
    rows = rows.reshape(-1, len(columns))
    return {c: rows[:, i].copy() for i, c in enumerate(columns)}


def _write_csv(path: Path, columns: Sequence[str], data: dict[str, np.ndarray]) -> None:
    table = np.column_stack([data[c] for c in columns]) if columns else np.zeros((0, 0))
    with open(path, "w", encoding="ascii") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, table.reshape(-1, len(columns)), fmt="%.17g", delimiter=",")


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8", errors="replace") as fh:
        header = fh.readline().strip()
        if not header:
            raise RecordingError(f"recording {str(path)!r} is empty (no header line)")
        columns = [c.strip() for c in header.split(",")]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
                table = np.loadtxt(fh, delimiter=",", ndmin=2)
        except ValueError as exc:
            raise RecordingError(f"recording {str(path)!r}: not numeric CSV after the "
                                 f"header: {exc}") from None
    if table.size == 0:
        table = np.zeros((0, len(columns)))
    if table.shape[1] != len(columns):
        raise RecordingError(f"recording {str(path)!r}: {table.shape[1]} values per row but "
                             f"{len(columns)} columns in the header")
    return {c: table[:, i].copy() for i, c in enumerate(columns)}
