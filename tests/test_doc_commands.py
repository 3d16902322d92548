"""Docs that run: every command in the code blocks of README.md and docs/*.md
(tests/doc_commands.py finds them and says what happens to each).

* ``host``: run here, in a scratch folder with the repository's ``dbc/`` and ``examples/``
  and the recordings the docs' commands read (``run.npz``, ``run.csv``, ``run.log``), with
  the exit code the doc gives it (0 unless it says ``exit N``);
* ``slow`` (real time, tens of seconds): the same, in the end-to-end suite;
* ``synopsis`` and ``not here`` (with the rule's reason: kernel SocketCAN, root, a test
  runner, a database): what can be checked here is, i.e. its program, subcommand and
  flags are accepted by the program's own parser, and a tool or module it names exists.

A doc that gains a command needs nothing here when the command runs in seconds; one that
cannot run here gets a rule in tests/doc_commands.py with its reason.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from doc_commands import ROOT, DocCommand, argv, doc_commands, verdict

COMMANDS = doc_commands()
BY_VERDICT = {v: [c for c in COMMANDS if verdict(c)[0] == v]
              for v in ("host", "slow", "synopsis", "not here")}


def _ids(commands: list[DocCommand]) -> list[str]:
    return [c.id for c in commands]


def test_the_docs_have_commands_and_every_one_has_a_verdict():
    assert len(COMMANDS) >= 50, len(COMMANDS)
    assert sum(len(v) for v in BY_VERDICT.values()) == len(COMMANDS)
    assert len(BY_VERDICT["host"]) >= 10  # most of what can run here, runs


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A folder like the repository's root for the docs' commands, with the recordings
    they read: a short lockstep demo's (npz and csv) and a candump log of its first frames."""
    import can
    import cantools

    from ehs_rt.cli import main

    d = tmp_path_factory.mktemp("docs")
    for name in ("dbc", "examples"):
        os.symlink(ROOT / name, d / name)
    for rec in ("run.npz", "run.csv"):
        assert main(["demo", "--lockstep", "--duration", "0.3", "--record", str(d / rec)]) == 0
    db = cantools.database.load_file(ROOT / "dbc" / "ehs.dbc")
    msg = db.get_message_by_name("Valve_Command")
    data = msg.encode({s.name: 0 for s in msg.signals}, strict=False)
    with can.Logger(str(d / "run.log")) as log:
        for i in range(3):
            log(can.Message(timestamp=1000.0 + i * 1e-3, arbitration_id=msg.frame_id,
                            data=data, is_extended_id=False, channel="vcan0"))
    return d


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env


def _run(command: DocCommand, cwd: Path, capsys, timeout: float) -> tuple[int, str]:
    """Run ``command`` as the doc shows it: ehs-rt in this process, the rest in a shell."""
    words = argv(command)
    if words[0] == "ehs-rt" and not re.search(r"[<>|&;]", command.text):
        from ehs_rt.cli import main

        here = os.getcwd()
        os.chdir(cwd)
        try:
            rc = main(words[1:])
        except SystemExit as exc:
            rc = int(exc.code or 0)
        finally:
            os.chdir(here)
        out, err = capsys.readouterr()
        return rc, err[-2000:]
    text = re.sub(r"^\.venv/bin/python\b", shlex.quote(sys.executable), command.text)
    res = subprocess.run(text, shell=True, cwd=cwd, env=_env(), capture_output=True,
                         text=True, timeout=timeout)
    return res.returncode, (res.stderr or res.stdout)[-2000:]


def _where(command: DocCommand, scratch: Path) -> Path:
    """Tools and tests/ run from the repository (they find their own root); the rest in
    the scratch folder (they write their outputs there)."""
    return ROOT if re.match(r"^(tools/|python tests/)", command.text) else scratch


@pytest.mark.parametrize("command", BY_VERDICT["host"], ids=_ids(BY_VERDICT["host"]))
def test_a_doc_command_runs_as_written(command, scratch, capsys):
    rc, err = _run(command, _where(command, scratch), capsys, timeout=120)
    assert rc == command.exit_code, (command.id, err)
    assert "Traceback" not in err, err


def _stalled(outcome: tuple[int, str]) -> str | None:
    """A real-time demo that ended in FAULT after stalls of this process (exit 1 and the
    fault's line naming the stall): the machine's doing, not the command's."""
    rc, err = outcome
    lines = [line for line in err.splitlines() if "stall of this process" in line]
    return lines[-1].strip() if rc == 1 and lines else None


@pytest.mark.slow
@pytest.mark.timing
@pytest.mark.parametrize("command", BY_VERDICT["slow"], ids=_ids(BY_VERDICT["slow"]))
def test_a_slow_doc_command_runs_as_written(command, scratch, capsys):
    """Real time on this machine: a demo that a stalled machine faulted is run again with
    its line as a warning (tests/realclock.py); the last such run skips with it."""
    from realclock import retry_when_spoiled

    rc, err = retry_when_spoiled(
        lambda: _run(command, _where(command, scratch), capsys, timeout=600), _stalled)
    assert "Traceback" not in err, err
    if rc != command.exit_code and _stalled((rc, err)):
        pytest.skip(f"not checkable on this machine now: {_stalled((rc, err))}")
    assert rc == command.exit_code, (command.id, err)


def _segments(text: str) -> list[list[str]]:
    """The simple commands of a shell line (pipes, &&, ;, & and redirections dropped)."""
    lex = shlex.shlex(text, posix=True, punctuation_chars=True)
    lex.whitespace_split = True
    out: list[list[str]] = [[]]
    skip = False
    for tok in lex:
        if skip:
            skip = False
        elif tok in ("<", ">", ">>", "2>", "&>"):
            skip = True
        elif tok in ("|", "||", "&&", ";", "&"):
            out.append([])
        else:
            out[-1].append(tok)
    segments = []
    for words in out:
        while words and words[0] in ("sudo", "exec"):
            words = words[1:]
        if words:
            segments.append(words)
    return segments


def _check_here(words: list[str]) -> None:
    """What can be checked of one simple command without running it."""
    prog, rest = words[0], words[1:]
    if prog == "ehs-rt":
        from ehs_rt.cli import build_parser

        build_parser().parse_args(rest)  # exits 2 on an unknown flag or subcommand
    elif prog == "ehs-plant":
        from firmware_sim.cli import build_parser as plant_parser

        plant_parser().parse_args(rest)
    elif prog.startswith("tools/"):
        tool = ROOT / prog
        assert tool.is_file() and os.access(tool, os.X_OK), prog
    elif prog in ("python", "python3") and rest[:1] == ["-m"]:
        assert importlib.util.find_spec(rest[1]) is not None, rest[1]
    elif prog == ".":
        assert (Path(sys.prefix) / "bin" / "activate").is_file(), sys.prefix
    elif prog in ("candump", "ip"):
        pass  # can-utils / iproute2: system tools of the rig
    else:
        raise AssertionError(f"no check for {prog!r}")


@pytest.mark.parametrize("command", BY_VERDICT["not here"], ids=_ids(BY_VERDICT["not here"]))
def test_a_doc_command_that_cannot_run_here_is_still_valid(command):
    """Not run here (the rule's reason); its program accepts every flag the doc gives it,
    and the tools and modules it names exist."""
    what, why = verdict(command)
    assert why
    for words in _segments(command.text):
        _check_here(words)


@pytest.mark.parametrize("command", BY_VERDICT["synopsis"], ids=_ids(BY_VERDICT["synopsis"]))
def test_a_synopsis_names_a_program_and_subcommand_that_exist(command, capsys):
    words = argv(command)
    sub = [w for w in words[1:3] if not w.startswith(("-", "["))]
    if words[0] == "ehs-rt":
        from ehs_rt.cli import main

        with pytest.raises(SystemExit) as exc:
            main([*sub, "--help"])
    else:
        from firmware_sim.cli import main as plant_main

        with pytest.raises(SystemExit) as exc:
            plant_main(["--help"])
    assert exc.value.code == 0
    capsys.readouterr()


def test_the_scratch_folder_tools_are_there():
    assert shutil.which("ehs-rt", path=str(Path(sys.executable).parent)), \
        "ehs-rt is not installed next to this interpreter (pip install -e .)"
