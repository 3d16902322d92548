"""Configuration: TOML files into frozen, validated dataclasses.

Every configurable part of ehs-rt is a frozen dataclass whose fields carry their unit and
valid range in ``field(metadata=...)`` (use :func:`param`). Validation happens once, at
construction (``__post_init__`` calls :func:`validate`), so the hot path never validates.
A bad value raises :class:`ConfigError` whose message names the key, the value and what
would be valid; the CLI turns that into exit code 2.

Example::

    @dataclass(frozen=True)
    class Gains:
        k1: float = param(200.0, "1/s", gt=0)

        def __post_init__(self) -> None:
            validate(self, "controller")

    gains = from_table(Gains, load_toml("axis.toml").get("controller", {}), "controller")
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

#: the installed distribution whose entry points name the tables of an axis file
DISTRIBUTION = "ehs-rt"
#: entry-point group in which each package registers the top-level tables it reads
#: (``[project.entry-points."ehs_rt.config_tables"]`` in pyproject.toml: name = table,
#: value = what reads it)
TABLES_GROUP = "ehs_rt.config_tables"


class ConfigError(ValueError):
    """A configuration value or file is invalid. The message says which and what is valid."""


def param(
    default: Any,
    unit: str = "",
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with a unit and a valid range (open ``gt``/``lt``, closed ``ge``/``le``)."""
    meta = {"unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc}
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: Mapping[str, Any]) -> str:
    """Human-readable valid range of a field, e.g. ``'> 0 kg'`` or ``'one of "a", "b"'``."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    parts = []
    for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            bound = meta[key]
            parts.append(f"{sym} {bound}" if isinstance(bound, int) else f"{sym} {bound:g}")
    rng = " and ".join(parts) if parts else "any finite number"
    unit = meta.get("unit") or ""
    return f"{rng} {unit}".strip()


def _check_value(name: str, value: Any, meta: Mapping[str, Any], section: str) -> None:
    where = f"[{section}] {name}" if section else name
    choices = meta.get("choices")
    if choices:
        if value not in choices:
            raise ConfigError(f"{where} = {value!r} is invalid; valid: {describe_range(meta)}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return  # strings, booleans, tuples: type is checked by from_table
    if isinstance(value, float) and not math.isfinite(value):  # (an int is finite)
        raise ConfigError(f"{where} = {value!r} is not finite; valid: {describe_range(meta)}")
    bad = (
        (meta.get("gt") is not None and not value > meta["gt"])
        or (meta.get("ge") is not None and not value >= meta["ge"])
        or (meta.get("lt") is not None and not value < meta["lt"])
        or (meta.get("le") is not None and not value <= meta["le"])
    )
    if bad:
        raise ConfigError(f"{where} = {_short(value)} is out of range; valid: {describe_range(meta)}")


def validate(obj: Any, section: str = "") -> None:
    """Check every field of dataclass ``obj`` against its ``param`` metadata.

    :raises ConfigError: naming ``[section] key``, the value and the valid range.
    """
    for f in dataclasses.fields(obj):
        _check_value(f.name, getattr(obj, f.name), f.metadata, section)


def _short(value: Any, limit: int = 40) -> str:
    """``repr(value)``, shortened for an error line (a 400-digit integer is not a message)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 12]}...({len(text)} chars)"


def _coerce(name: str, value: Any, default: Any, section: str,
            meta: Mapping[str, Any] | None = None) -> Any:
    """Bring a TOML value to the type of the field's default (int -> float is allowed)."""
    meta = meta or {}
    where = f"[{section}] {name}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r} must be true or false")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r} must be a number")
        try:
            return float(value)
        except OverflowError:  # an integer beyond the float range (about 1.8e308)
            raise ConfigError(f"{where} = {_short(value)} is too large for a number; "
                              f"valid: {describe_range(meta)}") from None
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r} must be an integer")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r} must be a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r} must be an array")
        return tuple(value)
    return value


def from_table(cls: type[T], table: Mapping[str, Any] | None, section: str, **overrides: Any) -> T:
    """Build dataclass ``cls`` from a TOML table; unknown keys and bad values raise.

    :param overrides: values that replace the table's (and the defaults) before validation.
    :raises ConfigError: for an unknown key (listing the valid ones), a wrong type, or a
        value out of range.
    """
    if table is not None and not isinstance(table, Mapping):
        raise ConfigError(f"[{section}] must be a table, got {_short(table)}")
    table = dict(table or {})
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"[{section}] unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in table.items():
        f = fields[name]
        default = f.default if f.default is not dataclasses.MISSING else None
        kwargs[name] = _coerce(name, value, default, section, f.metadata)
    kwargs.update(overrides)
    for name, value in kwargs.items():  # here, to name this table (the class names its own)
        if name in fields:
            _check_value(name, value, fields[name].metadata, section)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{section}] {exc}") from None


def load_toml(path: str | Path | None) -> dict[str, Any]:
    """Read a TOML file; ``None`` gives an empty configuration.

    :raises ConfigError: if the file is missing or is not valid TOML (with the parser's
        line and column).
    """
    if path is None:
        return {}
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(p)!r} is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the whole file as UTF-8 first
        raise ConfigError(f"config file {str(p)!r} is not a TOML text file: byte "
                          f"{exc.start} is not UTF-8 (a binary file?)") from None
    except OSError as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc.strerror}") from None


def check_sections(config: Mapping[str, Any], allowed: tuple[str, ...], source: str) -> None:
    """Refuse top-level tables that no part of the program reads (typos like ``[plnat]``),
    and a top-level key that is not a table (``loop = 5``)."""
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ConfigError(
            f"{source}: unknown table [{unknown[0]}]; valid tables: "
            + ", ".join(f"[{a}]" for a in allowed)
        )
    for name, value in config.items():
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: [{name}] must be a table, got {name} = "
                              f"{_short(value)}; valid: a [{name}] header and its keys")


def known_tables() -> tuple[str, ...]:
    """Every top-level table some program of ehs-rt reads, registered by the package that
    reads it (the entry points of :data:`TABLES_GROUP`), in alphabetical order (the build
    backend's, made explicit so it does not depend on one): one file serves every
    program, so each accepts the others' tables. Names only: nothing is imported.

    :raises ConfigError: the package metadata is missing (ehs-rt is not installed) or
        registers no table (a stale install).
    """
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError("ehs-rt is not installed: pip install -e . (the table names of "
                          "an axis file are its entry points)") from None
    names = tuple(sorted({ep.name for ep in dist.entry_points if ep.group == TABLES_GROUP}))
    if not names:
        raise ConfigError(f"the installed ehs-rt registers no {TABLES_GROUP} entry points "
                          "(a stale install?): pip install -e .")
    return names


def check_known_tables(config: Mapping[str, Any], source: str) -> None:
    """:func:`check_sections` against :func:`known_tables`: refuse a table no program reads."""
    check_sections(config, known_tables(), source)
