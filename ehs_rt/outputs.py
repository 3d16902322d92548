"""What a program leaves on disk besides the bus: checked before it starts, reported after
(``ehs-rt run``, ``ehs-rt demo``, ``ehs-plant``).

Before the loop starts, every output path (``--record``, ``--candump``, ``--json``,
``--plot``) is checked (:func:`check_output_file`, :func:`check_output_dir`): a missing
folder or a file where a folder must be is bad input (exit 2, one line), not a surprise
after the run. During and after the run a write can still fail (disk full, a folder made
read-only): that never stops the loop or hides its result. The summary still goes out,
``--json`` falls back to one line on stderr (:func:`write_json`), and the exit code gains
:data:`EXIT_OUTPUT_LOST`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

from ehs_rt.config import ConfigError

#: added to a run's exit code (0 clean / 1 FAULT) when its recording, candump log or JSON
#: could not be written in full: 4 = clean run, output incomplete; 5 = FAULT, and output
EXIT_OUTPUT_LOST = 4


def remove_quietly(path: Path) -> None:
    """Remove ``path`` if it is there; a failure to (a read-only folder) is not an error."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def check_output_file(flag: str, path: str | os.PathLike | None) -> None:
    """``path`` can be created: its folder exists and is writable, it is not a folder.

    :raises ConfigError: naming the flag, the path and what is wrong.
    """
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {str(p)!r} is a directory; valid: a file name")
    parent = p.parent
    if not parent.is_dir():
        raise ConfigError(f"{flag} {str(p)!r}: no folder {str(parent)!r}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {str(p)!r}: the folder {str(parent)!r} is not writable")


def check_output_dir(flag: str, path: str | os.PathLike | None) -> None:
    """``path`` is a folder or can be made one (its nearest existing parent is a folder).

    :raises ConfigError: naming the flag, the path and what is wrong.
    """
    if path is None:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag} {str(p)!r} exists and is not a folder")
    base = next((q for q in (p, *p.parents) if q.exists()), Path("."))
    if not base.is_dir() or not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {str(p)!r}: {str(base)!r} is not a writable folder")


def write_json(flag: str, path: str | os.PathLike | None, figures: Mapping[str, Any],
               err: TextIO, prog: str) -> bool:
    """Write ``figures`` to ``path`` (through a temporary file, renamed); if that fails,
    a warning on ``err`` says why and the figures follow there as one line of JSON.

    :returns: True if written (or no path), False if they went to ``err`` instead.
    """
    if path is None:
        return True
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        tmp.write_text(json.dumps(figures, indent=2))
        os.replace(tmp, p)
        return True
    except OSError as exc:
        remove_quietly(tmp)
        print(f"{prog}: warning: {flag} {str(p)!r}: cannot write ({exc.strerror or exc}); "
              "the figures follow as one line of JSON", file=err)
        print(json.dumps(figures, separators=(",", ":")), file=err, flush=True)
        return False
