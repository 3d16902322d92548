"""The command line as a user meets it: --help in plain text (no reStructuredText markup)
that documents the exit codes, every bench listed at the top, a misspelt table refused
by sim as by run/demo/ehs-plant, and the demo's exit code (0 only when it ends ACTIVE)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_rt.cli import build_parser, main, plain
from ehs_rt.cli.bench import BENCHMARKS

ROOT = Path(__file__).resolve().parent.parent

MARKUP = re.compile(r"``|:[a-z]+:`|:param |::$", re.M)
COMMANDS = [["sim"], ["reproduce"], ["run"], ["demo"], ["plot"], ["busload"], ["bench"]] + [
    ["bench", name] for name in BENCHMARKS]


def _help(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("argv", [[]] + COMMANDS, ids=lambda a: " ".join(a) or "ehs-rt")
def test_help_is_plain_text(capsys, argv):
    text = _help(capsys, argv)
    assert not MARKUP.search(text), MARKUP.search(text).group(0)


def test_plain_drops_roles_backquotes_and_literal_markers():
    assert plain("``ehs-rt run``: see :func:`a.b.c` and :class:`~x.y.Z`, Examples::") == \
        "ehs-rt run: see a.b.c and Z, Examples:"


def test_top_level_help_lists_every_bench_and_the_exit_codes(capsys):
    text = _help(capsys, [])
    assert "benchmarks: " + ", ".join(BENCHMARKS) in text and "plant" in BENCHMARKS
    assert "exit codes: 0 success, 1 " in text and "2 bad input" in text


@pytest.mark.parametrize("command, words", [
    ("demo", ["0 the run ended ACTIVE", "1 it ended in FAULT", "2 bad input", "auto_reset"]),
    ("run", ["0 stopped while not in FAULT", "1 stopped while in", "2 bad input", "auto_reset"]),
])
def test_run_and_demo_help_document_exit_codes_and_auto_reset(capsys, command, words):
    text = " ".join(_help(capsys, [command]).split())
    for w in words:
        assert w in text, w


def test_sim_refuses_a_misspelt_table(tmp_path, capsys):
    cfg = tmp_path / "axis.toml"
    cfg.write_text("[contoller]\nk1 = 100.0\n")
    assert main(["sim", "--config", str(cfg), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown table [contoller]" in err and "[controller]" in err


@pytest.mark.slow
def test_demo_exits_1_when_it_ends_in_fault_and_0_when_active(tmp_path, capsys):
    js = tmp_path / "d.json"
    # the LVDT stops for good at 1 s: SENSOR_TIMEOUT, whose cause never clears
    rc = main(["demo", "--lockstep", "--duration", "1.5", "--fault", "lvdt:stop@1",
               "--json", str(js)])
    d = json.loads(js.read_text())
    assert rc == 1 and d["state"] == "FAULT" and d["auto_reset"] is True
    assert d["fault_events"][0]["fault"] == "SENSOR_TIMEOUT"
    # what auto_reset waits for (the dead LVDT: fresh samples), not only that it waits
    assert d["latched_because"].startswith("auto_reset waits for both sensors fresh")
    # a burst of lost LVDT frames: the same fault, reset once the frames are back
    rc = main(["demo", "--lockstep", "--duration", "1.5", "--fault", "lvdt:stop@0.5+0.05",
               "--json", str(js)])
    d = json.loads(js.read_text())
    assert rc == 0 and d["state"] == "ACTIVE" and d["faults"] == 1
    assert d["recoveries"][0]["fault"] == "SENSOR_TIMEOUT"
    out = capsys.readouterr().out
    assert "recovered in" in out


@pytest.mark.parametrize("code", [0, 1])
def test_a_signal_while_the_interpreter_exits_keeps_the_exit_code(code):
    """A SIGTERM that lands after the run ended (here: from an atexit hook, i.e. while the
    interpreter shuts down) leaves the program's exit code; it used to kill the process
    (-15, 143 in a shell) after ehs-plant had already said why it stopped."""
    script = ("import atexit, os, signal\nfrom ehs_rt.usage import run_program\n"
              "atexit.register(lambda: os.kill(os.getpid(), signal.SIGTERM))\n"
              f"run_program(lambda: {code})\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert res.returncode == code, res


def test_the_console_scripts_keep_their_exit_code_through_teardown():
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"ehs-rt": "ehs_rt.cli:program", "ehs-plant": "firmware_sim.cli:program"}
