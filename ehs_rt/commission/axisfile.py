"""Writing a complete axis TOML file (``identify --out``, ``tune --out``) and the
commands' other output files.

The standard library reads TOML but does not write it; the axis tables hold only numbers,
strings, booleans and flat arrays, which :func:`dumps` writes so that ``tomllib`` reads
back exactly the same values (floats with ``repr``: shortest round-trip form).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ehs_rt.config import ConfigError

#: tables first, in this order; the rest follow in the order given
ORDER = ("plant", "valve", "model", "model_ranges", "disturbance", "trajectory", "controller", "tune")


def _value(key: str, v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"{key} = {v!r}: not finite, cannot be written to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: the same escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(key, x) for x in v) + "]"
    raise ConfigError(f"{key} = {v!r}: a {type(v).__name__} cannot be written to TOML")


def dumps(tables: Mapping[str, Mapping[str, Any]], header: str = "") -> str:
    """The TOML text of ``{table: {key: value}}`` with ``header`` as leading comments."""
    lines = [f"# {ln}".rstrip() for ln in header.splitlines()]
    names = [n for n in ORDER if n in tables] + [n for n in tables if n not in ORDER]
    for name in names:
        table = tables[name]
        if not isinstance(table, Mapping):
            raise ConfigError(f"[{name}] must be a table to be written")
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {_value(f'[{name}] {k}', v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def check_writable(path: str | Path | None, flag: str, folder: bool = False) -> None:
    """Refuse, before any work, an output that cannot be written: a missing or read-only
    folder, a path that is a folder (a file for ``folder`` outputs), a read-only file.

    :raises ConfigError: naming ``flag``, the path and why.
    """
    if path is None:
        return
    p = Path(path)
    if folder:
        probe = p if p.exists() else next((a for a in p.parents if a.exists()), Path("."))
        if not probe.is_dir():
            raise ConfigError(f"{flag} {str(p)!r}: {str(probe)!r} is a file, not a folder")
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {str(p)!r}: folder {str(probe)!r} is not writable")
        return
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"{flag} {str(p)!r}: folder {str(parent)!r} does not exist")
    if p.is_dir():
        raise ConfigError(f"{flag} {str(p)!r}: is a folder; give a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{flag} {str(p)!r}: the file is read-only")
    if not p.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {str(p)!r}: folder {str(parent)!r} is not writable")


def write_output(path: str | Path, text: str, flag: str) -> Path:
    """Write an output file of a command. :raises ConfigError: naming ``flag`` (e.g.
    ``--json``), the path and why it cannot be written."""
    p = Path(path)
    try:
        p.write_text(text)
    except OSError as exc:
        raise ConfigError(f"{flag} {str(p)!r}: cannot write ({exc.strerror})") from None
    return p


def write_json(path: str | Path, doc: Any, flag: str = "--json") -> Path:
    """``doc`` as indented JSON (see :func:`write_output`)."""
    return write_output(path, json.dumps(doc, indent=2) + "\n", flag)


def write_axis_file(path: str | Path, tables: Mapping[str, Mapping[str, Any]],
                    header: str = "") -> Path:
    """Write ``tables`` to ``path`` (``--out``). :raises ConfigError: it cannot be written."""
    return write_output(path, dumps(tables, header), "--out")
