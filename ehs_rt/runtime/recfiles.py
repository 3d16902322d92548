"""Recording files on disk: the formats, reading them back, and keeping earlier ones.

A recording ``run.npz`` (or ``run.csv``) is written as ``run.npz.part`` while the loop
runs (a header, then raw float64 rows) and converted at the end (:mod:`ehs_rt.runtime.
recorder`). This module owns the files:

- :func:`load_recording` reads ``.npz``, ``.csv`` and ``.part`` files (a crash's ``.part``
  is a recording like any other: ``ehs-rt plot run.npz.part``);
- :func:`keep_earlier` moves an existing recording or ``.part`` out of the way before a
  new run writes to the same path, under the next free number (``run.npz`` ->
  ``run.1.npz``, ``run.npz.part`` -> ``run.1.npz.part``, both with the same number), so a
  restart with a fixed ``--record`` path never overwrites or truncates anything. The new
  name is reserved with ``O_EXCL`` and the file renamed onto it: nothing is copied, the
  bytes stay as they were.
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ehs_rt.config import ConfigError
from ehs_rt.outputs import remove_quietly

FORMATS = (".npz", ".csv")
PART_SUFFIX = ".part"
MAGIC = b"EHSREC1\n"
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip entry, an empty zip


class RecordingError(ConfigError):
    """A recording path or file is unusable; the message says which and why."""


def format_of(path: Path) -> str:
    """``.npz`` or ``.csv``: the format a recording path asks for.

    :raises RecordingError: any other suffix.
    """
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise RecordingError(f"recording file {str(path)!r}: unknown format {suffix or '(none)'!r};"
                             f" valid: {', '.join(FORMATS)}")
    return suffix


def part_of(path: Path) -> Path:
    """The file a run writes while it lasts: ``PATH.part``."""
    return path.with_name(path.name + PART_SUFFIX)


def header(columns: Sequence[str]) -> bytes:
    """The first bytes of a part file: magic, length of the JSON, the column names."""
    text = json.dumps({"columns": list(columns)}).encode()
    return MAGIC + len(text).to_bytes(4, "little") + text


def _numbered(path: Path, n: int) -> Path:
    return path.with_name(f"{path.stem}.{n}{path.suffix}")


def _next_number(path: Path) -> int:
    """1 + the highest number already used next to ``path`` (``run.7.npz[.part]``)."""
    pattern = re.compile(rf"^{re.escape(path.stem)}\.(\d+){re.escape(path.suffix)}"
                         rf"(?:{re.escape(PART_SUFFIX)})?$")
    used = [int(m.group(1)) for p in path.parent.iterdir() if (m := pattern.match(p.name))]
    return max(used, default=0) + 1


def keep_earlier(path: Path, *, final: bool = True, part: bool = True) -> list[tuple[Path, Path]]:
    """Move ``path`` (``final``) and ``path.part`` (``part``), where they exist, to the next
    free number; returns ``[(old, new), ...]`` (empty when there was nothing to keep).

    :raises RecordingError: a folder in the way, or a file that cannot be moved (the new
        run then refuses to start rather than destroy it).
    """
    present = [p for p, want in ((path, final), (part_of(path), part))
               if want and (p.exists() or p.is_symlink())]
    for p in present:
        if p.is_dir():
            raise RecordingError(f"recording {str(p)!r} is a directory, expected a file")
    if not present:
        return []
    n = _next_number(path)
    while True:  # reserve the numbered names (another process may be doing the same)
        targets = [_numbered(path, n) if p == path else part_of(_numbered(path, n))
                   for p in present]
        reserved = []
        try:
            for t in targets:
                os.close(os.open(t, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
                reserved.append(t)
            break
        except FileExistsError:
            for t in reserved:
                remove_quietly(t)
            n += 1
        except OSError as exc:
            for t in reserved:
                remove_quietly(t)
            raise RecordingError(f"cannot keep the earlier recording {str(present[0])!r}: "
                                 f"{exc.strerror} (refusing to overwrite it)") from None
    moved = []
    for old, new in zip(present, targets):
        try:
            os.replace(old, new)  # onto the empty reservation: a rename, same bytes
        except OSError as exc:
            remove_quietly(new)
            raise RecordingError(f"cannot keep the earlier recording {str(old)!r}: "
                                 f"{exc.strerror} (refusing to overwrite it)") from None
        moved.append((old, new))
    return moved


def load_recording(path: str | os.PathLike) -> dict[str, np.ndarray]:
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
            return read_part(p)
        if suffix == ".npz":
            return _read_npz(p)
        if suffix == ".csv":
            return _read_csv(p)
    except RecordingError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise RecordingError(f"recording {str(p)!r} is not a valid {suffix} recording: "
                             f"{exc}") from None
    raise RecordingError(f"recording {str(p)!r}: unknown format {suffix or '(none)'!r}; "
                         f"valid: .npz, .csv, {PART_SUFFIX}")


def read_part(path: Path) -> dict[str, np.ndarray]:
    """The whole rows of a part file (a row cut short by a crash or a full disk is left out)."""
    raw = path.read_bytes()
    if not raw.startswith(MAGIC):
        raise RecordingError(f"recording {str(path)!r} is not a recorder part file")
    n = int.from_bytes(raw[len(MAGIC):len(MAGIC) + 4], "little")
    start = len(MAGIC) + 4
    try:
        columns = json.loads(raw[start:start + n])["columns"]
    except (ValueError, KeyError, TypeError):
        raise RecordingError(f"recording {str(path)!r}: its header is cut short or damaged"
                             ) from None
    body = raw[start + n:]
    width = 8 * len(columns)
    rows = np.frombuffer(body[: len(body) - len(body) % width], dtype=np.float64)
    rows = rows.reshape(-1, len(columns))
    return {c: rows[:, i].copy() for i, c in enumerate(columns)}


def part_rows(path: Path, n_columns: int, header_len: int) -> int:
    """Whole rows in a part file, from its size (no reading)."""
    try:
        size = path.stat().st_size
    except OSError:
        return 0
    return max(size - header_len, 0) // (8 * n_columns)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic not in _ZIP_MAGIC:
        raise RecordingError(f"recording {str(path)!r} is not an .npz archive (no zip "
                             f"header; a recording is written by ehs-rt run --record)")
    with np.load(path, allow_pickle=False) as z:
        return {k: np.asarray(z[k], dtype=float) for k in z.files}


def write_csv(path: Path, columns: Sequence[str], data: dict[str, np.ndarray]) -> None:
    """A header line with the column names, then one row per cycle (``%.17g``: exact)."""
    table = np.column_stack([data[c] for c in columns]) if columns else np.zeros((0, 0))
    with open(path, "w", encoding="ascii") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, table.reshape(-1, len(columns)), fmt="%.17g", delimiter=",")


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8", errors="replace") as fh:
        first = fh.readline().strip()
        if not first:
            raise RecordingError(f"recording {str(path)!r} is empty (no header line)")
        columns = [c.strip() for c in first.split(",")]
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
