"""tools/design_search.py (the search behind SPOOL_DESIGNS) is reproducible: the same
arguments give the same design, another seed another one; bad arguments exit 2."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("design_search",
                                                  ROOT / "tools" / "design_search.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _design(capsys, *args):
    assert _tool().main(["--noise-um", "0.25", "--du-max", "0.1", "--nominal-iterations", "2",
                         "--iterations", "0", "--step", "0.3", *args]) == 0
    out = capsys.readouterr().out.splitlines()
    return out[-1]  # the SPOOL_DESIGNS row


@pytest.mark.slow
def test_two_runs_give_the_same_design(capsys):
    first = _design(capsys)
    assert first.startswith("2.5e-07: {") and '"tau3": 60.4' in first
    assert _design(capsys) == first
    assert _design(capsys, "--seed", "1") != first


@pytest.mark.parametrize("args", [["--noise-um", "1", "--start", "3e-7"],
                                  ["--noise-um", "-1"]])
def test_bad_arguments_exit_2(args, capsys):
    assert _tool().main(args) == 2
    assert "design_search:" in capsys.readouterr().err
