"""Configuration loading: every bad input names the key and what would be valid."""

from dataclasses import dataclass

import pytest

from ehs_rt.config import ConfigError, check_sections, from_table, load_toml, param, validate
from ehs_rt.physics import PlantParams


@dataclass(frozen=True)
class Example:
    gain: float = param(1.0, "1/s", gt=0)
    mode: str = param("a", choices=("a", "b"))
    count: int = param(3, ge=1, le=10)
    enabled: bool = param(True)

    def __post_init__(self) -> None:
        validate(self, "example")


def test_from_table_coerces_ints_to_floats_and_keeps_defaults():
    ex = from_table(Example, {"gain": 2}, "example")
    assert ex == Example(gain=2.0)
    assert isinstance(ex.gain, float)


@pytest.mark.parametrize(
    "table,pattern",
    [
        ({"gian": 1.0}, r"\[example\] unknown key 'gian'; valid keys: count, enabled, gain, mode"),
        ({"gain": -1.0}, r"\[example\] gain = -1.0 is out of range; valid: > 0 1/s"),
        ({"gain": "fast"}, r"\[example\] gain = 'fast' must be a number"),
        ({"mode": "c"}, r"\[example\] mode = 'c' is invalid; valid: one of 'a', 'b'"),
        ({"count": 11}, r"\[example\] count = 11 is out of range; valid: >= 1 and <= 10"),
        ({"count": 2.5}, r"\[example\] count = 2.5 must be an integer"),
        ({"enabled": 1}, r"\[example\] enabled = 1 must be true or false"),
    ],
)
def test_bad_values_are_refused_with_key_and_valid_range(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        from_table(Example, table, "example")


def test_load_toml_reports_parse_position(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nm = = 3\n")
    with pytest.raises(ConfigError, match=r"bad.toml.*not valid TOML.*line 2"):
        load_toml(bad)


def test_load_toml_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "nope.toml")


def test_plant_table_round_trip(tmp_path):
    f = tmp_path / "axis.toml"
    f.write_text("[plant]\nm = 55\nPs = 21e6\n")
    plant = from_table(PlantParams, load_toml(f)["plant"], "plant")
    assert plant.m == 55.0 and plant.Ps == 21e6 and plant.A == PlantParams().A


def test_unknown_section_is_named():
    with pytest.raises(ConfigError, match=r"unknown table \[plnat\]; valid tables: \[plant\], \[model\]"):
        check_sections({"plnat": {}}, ("plant", "model"), "axis.toml")
