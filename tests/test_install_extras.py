"""The core install works without the extras' libraries, and a command that needs an
extra says which, in one line, exit 2, before any work. Each case runs in a subprocess
where matplotlib, scipy, optuna and sqlalchemy cannot be imported (as after a plain
``pip install ehs-rt``; tools/check-packaging does it for real in a fresh venv)."""

from __future__ import annotations

import subprocess
import sys

import pytest

BLOCKED = ("matplotlib", "scipy", "optuna", "sqlalchemy")

LEAN = f"""
import importlib.abc, sys
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Blocker())
prog = sys.argv[1]
if prog == "ehs-plant":
    from firmware_sim.cli import main
else:
    from ehs_rt.cli import main
try:
    rc = main(sys.argv[2:])
except SystemExit as exc:
    rc = exc.code
sys.exit(rc)
"""


def _lean(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LEAN, *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args", [
    ("ehs-rt", "run", "--help"),
    ("ehs-plant", "--help"),
    ("ehs-rt", "sim", "--case", "1", "--duration", "0.1"),
    ("ehs-rt", "busload"),
], ids=lambda a: " ".join(a))
def test_the_core_install_runs_without_the_extras(args):
    r = _lean(*args)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args, extra", [
    (("tune", "--out", "t"), "commission"),
    (("identify", "--out", "i"), "commission"),
    (("plot", "run.npz"), "plot"),
    (("sim", "--case", "1", "--duration", "0.1", "--plot", "p"), "plot"),
    (("reproduce", "--out", "r"), "plot"),
], ids=lambda a: " ".join(a) if isinstance(a, tuple) else a)
def test_a_command_that_needs_an_extra_names_it(args, extra, tmp_path):
    r = _lean("ehs-rt", *args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert f"pip install 'ehs-rt[{extra}]'" in line, line
    assert not any(tmp_path.iterdir())  # stopped before any work
