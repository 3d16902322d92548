"""The first hour of a new user without a traceback (issue 21, item 5): a top-level key
that is not a table, a flag typo, what each program checks of an axis file. Each is one
line on stderr and exit 2. (`ehs-rt plot --out` into a folder that cannot be written:
tests/test_plot.py.)"""

from __future__ import annotations

import pytest

from ehs_rt.cli import main
from firmware_sim import cli as plant_cli


def _ehs_rt(capsys, *args: str) -> tuple[int, str]:
    try:
        rc = main(list(args))
    except SystemExit as exc:  # argparse's own exits
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


def _ehs_plant(capsys, *args: str) -> tuple[int, str]:
    try:
        rc = plant_cli.main(list(args))
    except SystemExit as exc:
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


def _help(capsys, *command: str) -> str:
    """`ehs-rt [COMMAND] --help`, its words joined by single spaces."""
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("toml, name", [("loop = 5\n", "loop = 5"),
                                        ("plant = 'heavy'\n", "plant = 'heavy'")])
def test_a_top_level_key_that_is_not_a_table_exits_2_in_every_program(tmp_path, capsys,
                                                                     virtual_channel,
                                                                     toml, name):
    """`loop = 5` was a TypeError in `ehs-rt demo`; every program now says what it is."""
    cfg = tmp_path / "axis.toml"
    cfg.write_text(toml)
    runs = {
        "ehs-rt sim": lambda: _ehs_rt(capsys, "sim", "--config", str(cfg), "--duration", "0.05"),
        "ehs-rt demo": lambda: _ehs_rt(capsys, "demo", "--config", str(cfg), "--duration",
                                       "0.05", "--lockstep"),
        "ehs-rt run": lambda: _ehs_rt(capsys, "run", "-i", "virtual", "-c", virtual_channel,
                                      "--config", str(cfg), "--duration", "0.05"),
        "ehs-rt identify": lambda: _ehs_rt(capsys, "identify", "--emulate", "--config", str(cfg)),
        "ehs-plant": lambda: _ehs_plant(capsys, "-i", "virtual", "-c", virtual_channel,
                                        "--config", str(cfg), "--duration", "0.05", "--quiet"),
    }
    for program, run in runs.items():
        rc, err = run()
        assert rc == 2, (program, err)
        line = _one_line(err)
        table = name.split()[0]
        assert line == (f"{program}: error: {cfg}: [{table}] must be a table, got {name}; "
                        f"valid: a [{table}] header and its keys"), (program, line)


@pytest.mark.parametrize("argv, prog, flag, near", [
    (("sim", "--duratoin", "2"), "ehs-rt sim", "--duratoin", "--duration"),
    (("demo", "--lokstep"), "ehs-rt demo", "--lokstep", "--lockstep"),
    (("plot", "run.npz", "--ot", "figs"), "ehs-rt plot", "--ot", "--out"),
    (("bench", "loop", "--cycels", "3"), "ehs-rt bench loop", "--cycels", "--cycles"),
    (("run", "--rt-priorty=80"), "ehs-rt run", "--rt-priorty", "--rt-priority"),
])
def test_a_flag_typo_names_the_subcommands_help_and_the_nearest_flag(capsys, argv, prog,
                                                                       flag, near):
    rc, err = _ehs_rt(capsys, *argv)
    assert rc == 2
    assert _one_line(err) == (f"{prog}: error: unknown option {flag!r}; did you mean {near}? "
                              f"(see {prog} --help)")


def test_a_flag_typo_of_ehs_plant_and_a_word_no_flag_is_near(capsys):
    rc, err = _ehs_plant(capsys, "--quite")
    assert rc == 2 and _one_line(err) == ("ehs-plant: error: unknown option '--quite'; did "
                                          "you mean --quiet? (see ehs-plant --help)")
    rc, err = _ehs_rt(capsys, "sim", "--zzzzzzzzzz")
    line = _one_line(err)
    assert rc == 2 and line.startswith("ehs-rt sim: error: unknown option '--zzzzzzzzzz'; "
                                       "valid: --case, --config, --controller, ")
    rc, err = _ehs_rt(capsys, "sim", "stray")
    assert rc == 2 and _one_line(err) == ("ehs-rt sim: error: unexpected argument 'stray' "
                                          "(see ehs-rt sim --help)")


def test_what_each_program_checks_of_an_axis_file_is_consistent_and_said_in_help(
        tmp_path, capsys):
    """A misspelt key in a table a program reads is refused by it; in a table only other
    programs read, it is left to them (sim does not read [loop]; demo does), and a
    misspelt table is refused by all; `ehs-rt --help` and sim's --config help say so."""
    cfg = tmp_path / "axis.toml"
    cfg.write_text("[loop]\nspin_uss = 3\n")
    rc, err = _ehs_rt(capsys, "demo", "--config", str(cfg), "--duration", "0.05", "--lockstep")
    assert rc == 2 and "[loop] unknown key 'spin_uss'; valid keys: " in _one_line(err)
    rc, err = _ehs_rt(capsys, "sim", "--config", str(cfg), "--duration", "0.05")
    assert rc == 0, err
    cfg.write_text("[plant]\nmass = 40.0\n")
    for argv in (("sim", "--config", str(cfg), "--duration", "0.05"),
                 ("demo", "--config", str(cfg), "--duration", "0.05", "--lockstep")):
        rc, err = _ehs_rt(capsys, *argv)
        assert rc == 2 and "[plant] unknown key 'mass'" in _one_line(err), argv
    cfg.write_text("[lopo]\nspin_us = 3\n")
    for argv in (("sim", "--config", str(cfg), "--duration", "0.05"),
                 ("demo", "--config", str(cfg), "--duration", "0.05", "--lockstep")):
        rc, err = _ehs_rt(capsys, *argv)
        assert rc == 2 and "unknown table [lopo]; valid tables: " in _one_line(err), argv
    top = _help(capsys)
    assert ("checks every key and value of the tables it reads (its --config "
                        "help lists them); the keys of the other programs' tables are "
                        "checked by those programs") in top
    sim = _help(capsys, "sim")
    assert "[controller], each key checked; the other programs' tables are named and left " \
           "to them" in sim
