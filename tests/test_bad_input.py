"""Every bad input is exit 2 with exactly one line on stderr that names the key or the
value, and no traceback: the inputs that used to end in a traceback (or in a usage block,
or after a whole run), each pinned, and property tests that generate bad configuration
values for every table the programs read, bad fault specs and bad flags."""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehs_rt.can import DEFAULT_DBC
from ehs_rt.control.gains import ControllerGains
from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.runtime.settings import LimitsSettings, LoopSettings, SafetySettings, SetpointSettings
from firmware_sim.config import EmulatorConfig, SensorConfig, ValveConfig
from firmware_sim.faults import KINDS, TARGETS

BUS = ["-i", "virtual", "-c", "bad-input"]
SHORT = ["--duration", "0.01"]  # a generated input that were valid would end at once


def _main(prog: str, args: list[str]) -> int:
    if prog == "ehs-plant":
        from firmware_sim.cli import main
    else:
        from ehs_rt.cli import main
    try:
        return main(args)
    except SystemExit as exc:  # argparse
        return int(exc.code or 0)


def check_one_line(capsys, caplog, prog: str, args: list[str], needle: str) -> str:
    """Run the program in this process (an exception escaping ``main`` fails the test, as
    a traceback would be a failure for the user); exit 2, one line naming ``needle``."""
    caplog.clear()
    rc = _main(prog, args)
    out, err = capsys.readouterr()
    logged = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    lines = [ln for ln in err.splitlines() if ln.strip()] + logged
    assert rc == 2, (rc, lines)
    assert len(lines) == 1, lines
    assert lines[0].startswith((f"{prog}: error: ", "ehs-rt ")), lines
    assert ": error: " in lines[0] and needle in lines[0], (needle, lines[0])
    assert "Traceback" not in err and out == "", (out, err)
    return lines[0]


def _dbc_without_lvdt() -> str:
    src = DEFAULT_DBC.read_text()
    block = src.index("BO_ 400 ")
    text = src[:block] + src[src.index("\n\n", block) + 2:]
    return "\n".join(line for line in text.splitlines()
                     if not (line.startswith(("CM_ ", "BA_ ", "VAL_ ")) and " 400 " in line))


#: (name, program, arguments with {file} placeholders, files: name -> content, needle)
PINNED = [
    ("table given as a scalar", "ehs-rt", ["run", *BUS, "--config", "{c.toml}"],
     {"c.toml": "loop = 5\n"}, "[loop] must be a table"),
    ("integer too large for a float field", "ehs-rt", ["run", *BUS, "--config", "{c.toml}"],
     {"c.toml": f"[plant]\nm = {10**400}\n"}, "[plant] m = "),
    ("binary file as TOML", "ehs-rt", ["run", *BUS, "--config", "{c.toml}"],
     {"c.toml": b"\x7fELF\x02\x01\x01\x00\xd0\xff\xfe"}, "is not a TOML text file"),
    ("--duration inf", "ehs-rt", ["run", *BUS, "--duration", "inf"], {}, "--duration inf"),
    ("--fault lvdt:burst=nan", "ehs-rt", ["demo", "--fault", "lvdt:burst=nan"], {},
     "'lvdt:burst=nan'"),
    ("--fault lvdt:counter=inf", "ehs-plant", [*BUS, "--fault", "lvdt:counter=inf"], {},
     "'lvdt:counter=inf'"),
    ("--candump x.weird", "ehs-rt", ["run", *BUS, "--candump", "{x.weird}"], {}, ".weird"),
    ("plot a file that is not an .npz", "ehs-rt", ["plot", "{r.npz}"],
     {"r.npz": "t,y\n1,2\n"}, "is not an .npz archive"),
    ("plot a cut-short .npz", "ehs-rt", ["plot", "{r.npz}"],
     {"r.npz": b"PK\x03\x04\x14\x00"}, "not a valid .npz recording"),
    ("trace_capacity of terabytes", "ehs-plant", [*BUS, "--config", "{c.toml}"],
     {"c.toml": "[emulator]\ntrace_capacity = 1000000000000\n"}, "trace_capacity"),
    ("DBC without LVDT_Position", "ehs-plant", [*BUS, "--dbc", "{x.dbc}"],
     {"x.dbc": _dbc_without_lvdt()}, "no message LVDT_Position"),
    ("DBC with two messages on one id", "ehs-rt", ["run", *BUS, "--dbc", "{x.dbc}"],
     {"x.dbc": DEFAULT_DBC.read_text().replace("BO_ 513 Setpoint", "BO_ 400 Setpoint")
      .replace(" 513 ", " 400 ")}, "share the id 0x190"),
    ("DBC without a needed signal", "ehs-rt", ["demo", "--dbc", "{x.dbc}"],
     {"x.dbc": DEFAULT_DBC.read_text().replace("SensorFault", "SensorFlt")},
     "no signal SensorFault"),
    ("record_capacity of terabytes", "ehs-rt",
     ["run", *BUS, "--record", "{r.npz}", "--config", "{c.toml}"],
     {"c.toml": "[loop]\nrecord_capacity = 100000000000000\n"}, "record_capacity"),
    ("--json into a missing folder", "ehs-rt", ["run", *BUS, "--json", "{no/such/r.json}"],
     {}, "no folder"),
    ("demo --plot onto a file", "ehs-rt", ["demo", "--plot", "{f}"], {"f": "x"},
     "exists and is not a folder"),
    ("a usage error", "ehs-rt", ["busload", "--rate", "nan"], {}, "argument --rate"),
    ("ehs-plant --duration inf", "ehs-plant", [*BUS, "--duration", "inf"], {},
     "--duration inf"),
    ("a fault starting at 1e400 s", "ehs-plant", [*BUS, "--fault", "lvdt:drop=0.1@1e400"], {},
     "not a finite time"),
    ("--cpu this process may not use", "ehs-rt", ["run", *BUS, "--cpu", "4096"], {},
     "--cpu 4096"),
]


@pytest.mark.parametrize("name, prog, args, files, needle", PINNED, ids=[p[0] for p in PINNED])
def test_pinned_bad_inputs(name, prog, args, files, needle, tmp_path, capsys, caplog,
                           monkeypatch):
    monkeypatch.chdir(tmp_path)
    for fname, content in files.items():
        p = tmp_path / fname
        (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    argv = [str(tmp_path / a[1:-1]) if a.startswith("{") else a for a in args]
    line = check_one_line(capsys, caplog, prog, argv, needle)
    assert len(line) < 400, line  # a line, not a dump


# --- property tests ------------------------------------------------------------------------

#: table -> the dataclasses whose keys it takes ([model]: the nominal plant and valve)
TABLES = {
    "loop": (LoopSettings,), "safety": (SafetySettings,), "limits": (LimitsSettings,),
    "setpoint": (SetpointSettings,), "plant": (PlantParams,),
    "model": (PlantParams, ValveParams), "disturbance": (DisturbanceParams,),
    "controller": (ControllerGains,), "emulator": (EmulatorConfig,), "valve": (ValveConfig,),
    "sensors": (SensorConfig,),
}
EMULATOR_TABLES = ("emulator", "valve", "sensors")


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") \
            if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _bad_values(f: dataclasses.Field) -> list:
    """Values that field ``f`` must refuse, by its default's type and its metadata."""
    default, meta = f.default, f.metadata
    wrong_type = ["fast", [1, 2], {"a": 1}]
    if isinstance(default, bool):
        return [1, "yes", 0.5]
    if meta.get("choices"):
        return ["no-such-choice", 12345, *(["x"] if isinstance(default, int) else [])]
    if isinstance(default, str):
        return [12345, True]
    out: list = wrong_type + [True]
    if isinstance(default, float):
        out += [math.nan, math.inf, -math.inf, 10**400]  # 10**400: beyond any float
    else:
        out += [1.5]
    for key, bad in (("gt", lambda b: b), ("ge", lambda b: b - 1), ("lt", lambda b: b),
                     ("le", lambda b: b + 1)):
        bound = meta.get(key)
        if bound is not None:
            v = bad(bound)
            out.append(int(v) if isinstance(default, int) else float(v))
    if isinstance(default, int) and meta.get("le") is not None:
        out.append(10**400)
    return out


def _fields(table: str) -> list[dataclasses.Field]:
    return [f for cls in TABLES[table] for f in dataclasses.fields(cls)
            if f.init and not dataclasses.is_dataclass(f.default) and f.default is not None
            and f.default is not dataclasses.MISSING]


CASES = [(table, f.name, v) for table in TABLES for f in _fields(table) for v in _bad_values(f)]


@st.composite
def bad_config(draw):
    kind = draw(st.sampled_from(["value", "value", "value", "unknown key", "not a table"]))
    table = draw(st.sampled_from(sorted(TABLES)))
    if kind == "unknown key":
        key = draw(st.from_regex(r"\A[a-z][a-z_]{0,12}\Z"))
        names = {f.name for f in _fields(table)}
        key = key if key not in names else key + "_typo"
        return table, key, f"[{table}]\n{key} = 1\n", f"unknown key {key!r}"
    if kind == "not a table":
        value = draw(st.sampled_from([5, "x", [1], True, 2.5]))
        return table, None, f"{table} = {_toml(value)}\n", f"[{table}] must be a table"
    table, key, value = draw(st.sampled_from([c for c in CASES if c[0] == table]))
    return table, key, f"[{table}]\n{key} = {_toml(value)}\n", f"[{table}] {key}"


@settings(max_examples=120, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=bad_config())
def test_any_bad_config_value_is_one_line_naming_the_key(case, tmp_path, capsys, caplog):
    table, _key, text, needle = case
    path = tmp_path / "bad.toml"
    path.write_text(text)
    if table in EMULATOR_TABLES:
        prog, args = "ehs-plant", [*BUS, "--config", str(path), *SHORT]
    else:
        prog, args = "ehs-rt", ["run", *BUS, "--config", str(path), *SHORT]
    check_one_line(capsys, caplog, prog, args, needle)


#: values each fault kind refuses (its value), and bad start / duration texts
BAD_VALUE = {
    "drop": ["0", "-0.5", "1.5", "nan", "inf", "x"], "crc": ["0", "2", "nan", "-inf"],
    "burst": ["0", "1.5", "-2", "nan", "inf", "1e400"],
    "counter": ["0", "256", "1.5", "nan", "inf", "1e400"],
    "stuck": ["101", "-100.5", "nan", "inf"],
    "delay": ["0", "-1ms", "nan", "inf", "1e400s", "5min", "x"],
    "freeze": ["1"], "stop": ["1"], "sensorfault": ["1"],
    "replay": ["0", "2.5", "4097", "nan", "inf"], "jump": ["nan", "inf", "x"],
    "drift": ["nan", "-inf", "x"], "zero": ["1"],
}
BAD_TIME = ["nan", "inf", "1e400", "-1", "abc", "1h", ""]


@st.composite
def bad_fault(draw):
    target = draw(st.sampled_from(TARGETS))
    kind = draw(st.sampled_from([k for k, (ts, _, _) in KINDS.items() if target in ts]))
    how = draw(st.sampled_from(["value", "start", "duration", "node", "kind", "wrong node",
                                "no colon"]))
    if how == "value":
        return f"{target}:{kind}={draw(st.sampled_from(BAD_VALUE[kind]))}"
    base = f"{target}:{kind}" + ("=0.5" if kind in ("drop", "crc") else "=3" if kind in
                                 ("burst", "counter") else "=2ms" if kind == "delay" else "")
    if how == "start":
        return f"{base}@{draw(st.sampled_from(BAD_TIME))}"
    if how == "duration":
        return f"{base}@1+{draw(st.sampled_from(BAD_TIME + ['0', '0ms']))}"
    if how == "node":
        return base.replace(target, draw(st.sampled_from(["lvdtt", "valves", "x"])), 1)
    if how == "kind":
        return base.replace(kind, kind + "x", 1)
    if how == "wrong node":
        kind = draw(st.sampled_from(["sensorfault", "stuck", "freeze"]))
        other = {"sensorfault": "pressure", "stuck": "lvdt", "freeze": "valve"}[kind]
        return f"{other}:{kind}"
    return draw(st.text(alphabet=st.characters(blacklist_characters=":", min_codepoint=32,
                                               max_codepoint=126), min_size=1, max_size=20)
                .filter(lambda s: s.strip() and not s.startswith("-")))


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(spec=bad_fault(), prog=st.sampled_from(["ehs-plant", "ehs-rt"]))
def test_any_bad_fault_spec_is_one_line_naming_it(spec, prog, capsys, caplog):
    args = [*BUS, "--fault", spec, *SHORT] if prog == "ehs-plant" else \
        ["demo", "--fault", spec, *SHORT]
    check_one_line(capsys, caplog, prog, args, f"fault {spec!r}")


#: (program, subcommand, flag, bad values, needle in the line)
FLAGS = [
    ("ehs-rt", "run", "--duration", ["0", "-1", "nan", "inf", "-inf", "1e400", "abc"], "--duration"),
    ("ehs-rt", "run", "--rate", ["0", "-5", "nan", "inf", "1e5", "abc"], "rate"),
    ("ehs-rt", "run", "--time-scale", ["0.5", "nan", "inf", "abc", "1e4"], "time"),
    ("ehs-rt", "run", "-b", ["0", "-1", "abc", "1e30"], "bitrate"),
    ("ehs-rt", "run", "--rx-buffer", ["0", "-1", "abc"], "--rx-buffer"),
    ("ehs-rt", "run", "--rt-priority", ["0", "100", "abc", "1.5"], "--rt-priority"),
    ("ehs-rt", "run", "--cpu", ["-1", "abc", "4096"], "--cpu"),
    ("ehs-rt", "run", "--timer-slack-ns", ["0", "-1", "abc"], "--timer-slack-ns"),
    ("ehs-rt", "run", "--controller", ["nope", ""], "controller"),
    ("ehs-rt", "run", "--gains", ["nope"], "--gains"),
    ("ehs-rt", "run", "--record", ["x.txt", "no/such/x.npz"], "x."),
    ("ehs-rt", "run", "--candump", ["x.weird", "no/such/x.log"], "x."),
    ("ehs-rt", "run", "--json", ["no/such/x.json"], "x.json"),
    ("ehs-rt", "run", "--run-marker", ["no/such/m"], "--run-marker"),
    ("ehs-rt", "run", "--dbc", ["missing.dbc"], "missing.dbc"),
    ("ehs-rt", "run", "--config", ["missing.toml"], "missing.toml"),
    ("ehs-rt", "demo", "--duration", ["0", "-1", "nan", "inf", "abc"], "duration"),
    ("ehs-rt", "demo", "--case", ["3", "0", "x"], "--case"),
    ("ehs-rt", "demo", "--rate", ["0", "nan", "abc"], "rate"),
    ("ehs-plant", None, "--period", ["0", "-1", "nan", "abc", "2"], "period"),
    ("ehs-plant", None, "--latency", ["-1", "nan", "inf"], "latency"),
    ("ehs-plant", None, "--duration", ["0", "nan", "inf", "abc"], "--duration"),
    ("ehs-plant", None, "--seed", ["-1", "abc"], "seed"),
    ("ehs-plant", None, "--mode", ["x"], "--mode"),
    ("ehs-plant", None, "--json", ["no/such/x.json"], "x.json"),
]


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=st.sampled_from(FLAGS).flatmap(
    lambda c: st.tuples(st.just(c), st.sampled_from(c[3]))))
def test_any_bad_flag_is_one_line_naming_it(case, tmp_path, capsys, caplog, monkeypatch):
    (prog, sub, flag, _values, needle), value = case
    monkeypatch.chdir(tmp_path)
    head = [sub] if sub else []
    bus = BUS if sub != "demo" else []
    short = [] if flag == "--duration" else SHORT
    given_as = [f"{flag}={value}"] if flag.startswith("--") else [flag, value]
    check_one_line(capsys, caplog, prog, [*head, *bus, *short, *given_as], needle)


def test_the_generators_cover_every_table_and_field():
    covered = {(t, k) for t, k, _ in CASES}
    for table in TABLES:
        for f in _fields(table):
            assert (table, f.name) in covered, (table, f.name)
    assert {k for t, k, _ in CASES if t == "model"} >= {"m", "damping", "spool_model"}
    assert len(CASES) > 300
    assert Path(DEFAULT_DBC).exists()
