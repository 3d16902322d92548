"""``examples/axis.toml`` is generated (``python tools/axis_toml.py``): it is in sync with
the configuration dataclasses, names every key of every table, and reads back as the
defaults in every program's loader."""

from __future__ import annotations

import dataclasses
import importlib.util
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "axis.toml"


def _generator():
    spec = importlib.util.spec_from_file_location("axis_toml", ROOT / "tools" / "axis_toml.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_example_is_in_sync_with_the_dataclasses():
    assert EXAMPLE.read_text() == _generator().render(), (
        "examples/axis.toml is stale: python tools/axis_toml.py examples/axis.toml")


def test_every_table_and_key_is_in_the_example():
    from ehs_rt.config import known_tables

    text = EXAMPLE.read_text()
    tables = _generator().discover()
    assert sorted(tables) == list(known_tables())
    for name, classes in tables.items():
        assert f"[{name}]" in text, name
        for cls in classes:
            for f in dataclasses.fields(cls):
                if f.init and f.default is not dataclasses.MISSING:
                    assert f"{f.name} = " in text, (name, f.name)


def test_the_example_reads_back_as_the_defaults():
    from ehs_rt.axis.config import axis_config
    from ehs_rt.runtime.settings import settings_from_dict
    from firmware_sim.config import load_emulator_config, load_plant_config

    doc = tomllib.loads(EXAMPLE.read_text())
    assert "model" not in doc and "reference_time" not in doc["loop"]  # commented out
    s, d = settings_from_dict(doc), settings_from_dict({})
    assert (s.loop, s.safety, s.limits, s.setpoint) == (d.loop, d.safety, d.limits, d.setpoint)
    assert axis_config(doc) == axis_config({"trajectory": {"kind": "case1"}})
    assert load_emulator_config(doc) == load_emulator_config({})
    assert load_plant_config(doc) == load_plant_config({})
