"""Write ``examples/axis.toml``: every key of every table, generated from the dataclasses.

    python tools/axis_toml.py examples/axis.toml

The tables are found, not listed: the generator runs the loaders of every program that
reads an axis file (the daemon's settings, the control core's axis configuration, the
emulator's, the commissioning commands') on a document that has every registered table
(``ehs_rt.config.known_tables``), and records which dataclass each ``from_table`` call
builds for which table. The tables are written in the order of the packages' own lists
(the daemon's, the axis's, the emulator's, the commissioning commands'). A table added to a loader
appears after one run of the command above; a table name without a dataclass is an
error. Every key is written with its default and a comment: unit, meaning, valid range.
``tests/test_axis_toml.py`` keeps the file in sync.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ehs_rt import config as config_mod

HEADER = """\
# ehs-rt axis configuration: every table of every program that reads an axis file
# (ehs-rt sim / run / demo, ehs-plant), every key with its default, unit and valid range.
# Every key and every table is optional. Generated from the configuration dataclasses:
#   python tools/axis_toml.py examples/axis.toml
#
#   ehs-rt sim --config examples/axis.toml --controller cfvftc-adc --latency-us 400
"""

#: tables whose presence changes behaviour: written commented out, with the reason
COMMENTED_TABLES = {
    "model": "the controller's nominal plant and valve; absent: the same as [plant] and "
             "[valve] (a key left out takes theirs; uncomment to study model mismatch)",
    "controller": "the gains; absent, they are derived from the nominal valve and the "
                  "latency (design_gains, docs/control.md \"The valve and the horizon\"): "
                  "the values below are those of the default 150 Hz spool and 0.4 ms. "
                  "Uncomment a key to override it; --gains paper starts from the paper's.",
}
#: keys whose absence has a meaning of its own: written commented out, with it
COMMENTED_KEYS = {
    ("loop", "reference_time"): "absent: \"cycle\" when time_scale > 1, else \"deadline\"",
    ("safety", "overrun_budget"): "absent in ehs-rt demo --lockstep: no budget (the plant "
                                  "waits for SYNC)",
}
#: what a table's defaults stand for, written under its header
NOTES = {
    "valve": "The spool is a second-order lag of the commanded voltage, xv'' = wn^2 (u - xv) - "
             "2 zeta wn xv'. 150 Hz / zeta 0.7 is a G761-class valve: the Moog G761/761 "
             "series catalogue gives a 0-100 % step response of about 4 ms, which a 150 Hz, "
             "zeta 0.7 second-order lag matches (95 % settling 3 / (zeta wn) = 4.5 ms); the "
             "second-order approximation is Moog Technical Bulletin 103 (W. J. Thayer, "
             "\"Transfer Functions for Moog Servovalves\"). spool_model = \"ideal\" is the "
             "paper's static valve (examples/paper.toml).",
    "sensors": "One sensor model for ehs-rt sim, the batched search and ehs-plant's LVDT and "
               "pressure nodes (docs/control.md \"Sensor noise\"): y = x1 + the paper's noise "
               "signal + white noise, clamped to the range, quantised to position_lsb_m; P_A, "
               "P_B, P_S each + white noise, in 0 .. pressure_range_pa, quantised to "
               "pressure_lsb_pa; the controller computes x3 from the measured P_A - P_B. "
               "The LSBs 1e-8 m and 500 Pa are the DBC's scaling (LVDT_Position, Pressure), "
               "so the offline loop sees what the bus carries. 0.5 um RMS is a real position "
               "chain's (a Temposonics R-series resolves 2 um: 0.58 um RMS of quantisation "
               "alone; a 16-bit ADC over +-50 mm has a 1.53 um LSB: 0.44 um RMS), 10 kPa RMS "
               "a pressure transducer's 0.03 % of a 35 MPa full scale (0.03-0.15 % is "
               "typical). examples/paper.toml keeps the paper's noise signal alone.",
}
#: [trajectory] is one of several kinds; the first is written, the others commented out
TRAJECTORY = "trajectory"
#: the daemon's own kind: no keys, the limits are in [setpoint]
SETPOINT_KIND = '# kind = "setpoint"              # follow Setpoint frames (limits: [setpoint])'


@contextlib.contextmanager
def _recording() -> Iterator[list[tuple[str, type]]]:
    """While active, every ``from_table(cls, table, section)`` call made by a loaded
    module of ehs_rt or firmware_sim is recorded as ``(section, cls)``."""
    original = config_mod.from_table
    seen: list[tuple[str, type]] = []

    def from_table(cls, table, section, **overrides):
        seen.append((section, cls))
        return original(cls, table, section, **overrides)

    patched = [m for name, m in list(sys.modules.items())
               if name.split(".")[0] in ("ehs_rt", "firmware_sim")
               and getattr(m, "from_table", None) is original]
    for m in patched:
        m.from_table = from_table
    try:
        yield seen
    finally:
        for m in patched:
            m.from_table = original


def table_order() -> tuple[str, ...]:
    """Every package's own tables, each once: the daemon's, the axis's, the emulator's,
    the commissioning commands' (the order of the example file)."""
    from ehs_rt.axis.config import AXIS_TABLES
    from ehs_rt.commission import COMMISSION_TABLES
    from ehs_rt.runtime.canopen_settings import PROFILE_TABLES
    from ehs_rt.runtime.settings import DAEMON_TABLES
    from firmware_sim.config import TABLES as EMULATOR_TABLES

    return tuple(dict.fromkeys(DAEMON_TABLES + PROFILE_TABLES + AXIS_TABLES + EMULATOR_TABLES
                               + COMMISSION_TABLES))


def discover() -> dict[str, list[type]]:
    """Table name -> the dataclasses the loaders build for it, in :func:`table_order`."""
    from ehs_rt.axis.config import axis_config
    from ehs_rt.commission.experiment import identify_settings
    from ehs_rt.commission.uncertainty import tune_settings
    from ehs_rt.reference import KINDS, make_reference
    from ehs_rt.runtime.canopen_settings import bus_settings, canopen_settings
    from ehs_rt.runtime.settings import settings_from_dict
    from firmware_sim.config import load_emulator_config, load_plant_config

    order = table_order()
    if set(order) != set(config_mod.known_tables()):
        raise config_mod.ConfigError(
            f"the packages' tables {sorted(order)} are not the registered ones "
            f"{sorted(config_mod.known_tables())}: register them in pyproject.toml "
            "[project.entry-points.\"ehs_rt.config_tables\"] and pip install -e .")
    doc: dict[str, Any] = {name: {} for name in order if name != TRAJECTORY}
    with _recording() as seen:
        settings_from_dict(doc, "generator")
        bus_settings(doc)
        canopen_settings(doc)
        axis_config(doc)
        axis_config({"model": {"spool_model": "second_order"}})  # [model]'s valve keys
        load_emulator_config(doc)
        load_plant_config(doc)
        identify_settings(doc)
        tune_settings(doc)
        for kind in KINDS:
            with contextlib.suppress(config_mod.ConfigError):  # csv: needs a file
                make_reference({"kind": kind})
    tables: dict[str, list[type]] = {name: [] for name in order}
    for section, cls in seen:
        if section not in tables:
            raise config_mod.ConfigError(f"[{section}] is read but not registered")
        if cls not in tables[section]:
            tables[section].append(cls)
    missing = [name for name, classes in tables.items() if not classes]
    if missing:
        raise config_mod.ConfigError(f"no dataclass found for table(s) {missing}")
    return tables


def toml_value(value: Any) -> str:
    """A default as TOML (floats keep a decimal point or exponent, so they stay floats)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:g}"
        if float(text) != value:
            text = repr(value)
        if "e" in text:  # 1e+07 -> 1e7, 9.25e-08 -> 9.25e-8
            mantissa, exponent = text.split("e")
            return f"{mantissa}e{int(exponent)}"
        return text if any(c in text for c in ".n") else text + ".0"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)


def _comment(meta: dict) -> str:
    unit = meta.get("unit") or ""
    parts = [p for p in (unit, meta.get("doc") or "") if p]
    rng = config_mod.describe_range(meta)
    single = len(meta.get("choices") or ()) == 1
    if rng and not single and rng != f"any finite number {unit}".strip():
        parts.append("valid: " + rng)
    return ", ".join(parts)


WIDTH = 100   #: line length of the generated file
KEY_COL = 32  #: comments start after this column


def table_lines(name: str, cls: type, *, commented: bool = False,
                values: Any = None, skip: frozenset[str] = frozenset()) -> list[str]:
    """``[name]`` and one ``key = default  # comment`` line per field of ``cls`` (the
    values of the instance ``values`` instead of the field defaults, if given)."""
    doc = (cls.__doc__ or "").strip().splitlines()[0].replace("``", "")
    head = f"[{name}]"
    lines = [f"# {head}" if commented else head, f"# {doc}"]
    if not commented and name in NOTES:
        lines += [f"# {ln}" for ln in textwrap.wrap(NOTES[name], WIDTH - 2)]
    for f in dataclasses.fields(cls):
        if not f.init or f.default is dataclasses.MISSING or f.name in skip:
            continue  # nested tables (their own [table]), computed fields, keys written
        value = f.default if values is None else getattr(values, f.name)
        line = f"{f.name} = {toml_value(value)}"
        why = COMMENTED_KEYS.get((name, f.name))
        if commented or why:
            line = "# " + line
        note = _comment(dict(f.metadata))
        if why:
            note = f"{note}; {why}" if note else why
        if not note:
            lines.append(line)
            continue
        wrapped = textwrap.wrap(note, WIDTH - KEY_COL - 7) or [""]
        lines.append(f"{line:<{KEY_COL}s} # {wrapped[0]}")
        lines += [f"{'':<{KEY_COL}s} #   {more}" for more in wrapped[1:]]
    return lines


def _fields(classes: list[type]) -> frozenset[str]:
    """The field names of ``classes`` (keys already written for a table)."""
    return frozenset(f.name for cls in classes for f in dataclasses.fields(cls))


def shipped_gains() -> Any:
    """The gains an axis file without ``[controller]`` gets (the default valve)."""
    from ehs_rt.axis.config import axis_config

    return axis_config({}).gains


def render() -> str:
    out = [HEADER]
    for name, classes in discover().items():
        if name == TRAJECTORY:
            first, *others = classes
            out += table_lines(name, first)
            for cls in others:
                out += ["# or:"] + ["# " + ln if not ln.startswith("#") else ln
                                    for ln in table_lines(name, cls)[2:]]
            out += ["# or (ehs-rt run, demo):", SETPOINT_KIND]
        elif name in COMMENTED_TABLES:
            values = shipped_gains() if name == "controller" else None
            head, *rest = table_lines(name, classes[0], commented=True, values=values)
            out += [head] + [f"# {ln}" for ln in textwrap.wrap(COMMENTED_TABLES[name],
                                                                WIDTH - 2)] + rest
            for i, cls in enumerate(classes[1:], 1):
                out += table_lines(name, cls, commented=True, skip=_fields(classes[:i]))[2:]
        else:  # one table, the keys of every dataclass that reads it, each once
            out += table_lines(name, classes[0])
            for i, cls in enumerate(classes[1:], 1):
                out += table_lines(name, cls, skip=_fields(classes[:i]))[2:]
        out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    """Print the file, or with a path write it there once it is whole (a shell redirect
    would empty the file before a failed render)."""
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if not argv:
        sys.stdout.write(text)
        return 0
    target = Path(argv[0])
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(target)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
