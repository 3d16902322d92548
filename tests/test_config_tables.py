"""Each package registers the top-level tables it reads as entry points
(``[project.entry-points."ehs_rt.config_tables"]`` in pyproject.toml), and
``ehs_rt.config.known_tables`` lists them for every program's check of unknown tables:
the registration is the packages' own lists, the installed metadata is the pyproject's
(a stale editable install fails here), the names are read without importing a reader."""

from __future__ import annotations

import importlib
import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ehs_rt import config as config_mod
from ehs_rt.config import ConfigError, known_tables

ROOT = Path(__file__).resolve().parent.parent


def _pyproject_tables() -> dict[str, str]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return doc["project"]["entry-points"][config_mod.TABLES_GROUP]


def test_the_registered_tables_are_the_packages_own():
    from ehs_rt.axis.config import AXIS_TABLES
    from ehs_rt.commission import COMMISSION_TABLES
    from ehs_rt.runtime.canopen_settings import PROFILE_TABLES
    from ehs_rt.runtime.settings import DAEMON_TABLES
    from firmware_sim.config import TABLES as EMULATOR_TABLES

    own = (set(DAEMON_TABLES) | set(AXIS_TABLES) | set(EMULATOR_TABLES) | set(COMMISSION_TABLES)
           | set(PROFILE_TABLES))
    assert set(_pyproject_tables()) == own


def test_the_installed_metadata_is_the_pyprojects():
    """A table added to pyproject.toml but not reinstalled (pip install -e .) fails here."""
    assert known_tables() == tuple(sorted(_pyproject_tables()))
    installed = {ep.name: ep.value for ep in importlib.metadata.distribution(
        config_mod.DISTRIBUTION).entry_points if ep.group == config_mod.TABLES_GROUP}
    assert installed == _pyproject_tables()


@pytest.mark.parametrize("name", sorted(_pyproject_tables()))
def test_each_registration_names_what_reads_the_table(name):
    module, _, attr = _pyproject_tables()[name].partition(":")
    assert callable(getattr(importlib.import_module(module), attr))


def test_known_tables_imports_no_reader():
    code = ("import sys; from ehs_rt.config import known_tables; known_tables(); "
            "print(sorted(m for m in sys.modules if m.startswith(('ehs_rt.', 'firmware_sim'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "['ehs_rt.config']"


def test_missing_metadata_says_how_to_install(monkeypatch):
    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    with pytest.raises(ConfigError, match=r"ehs-rt is not installed: pip install -e \."):
        known_tables()


def test_every_program_refuses_an_unregistered_table():
    with pytest.raises(ConfigError, match=r"unknown table \[plnat\]; valid tables: \[bus\], "
                                          r"\[canopen\], "
                                          r"\[controller\], \[disturbance\]"):
        config_mod.check_known_tables({"plant": {}, "plnat": {}}, "axis.toml")
