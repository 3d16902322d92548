"""The daemon's tables: defaults, whole-file validation naming key and range, setpoint
reference limits (range, rate, timeout)."""

from __future__ import annotations

import pytest

from ehs_rt.config import ConfigError
from ehs_rt.runtime.settings import SetpointSettings, load_settings, settings_from_dict
from ehs_rt.runtime.setpoint import SetpointReference


def test_defaults_are_the_design_values():
    s = settings_from_dict({})
    assert s.loop.rate_hz == 1000.0 and s.loop.period_s == pytest.approx(1e-3)
    assert s.loop.window_ns == 400_000
    assert s.safety.max_missing == 3
    assert s.loop.status_every == 10


def test_time_scale_stretches_wall_clock_not_the_law():
    s = settings_from_dict({"loop": {"time_scale": 5, "rate_hz": 1000}})
    assert s.loop.period_s == pytest.approx(1e-3)
    assert s.loop.wall_period_ns == 5_000_000
    assert s.loop.window_ns == 2_000_000


@pytest.mark.parametrize("doc, needle", [
    ({"loop": {"rate_hz": 0}}, "[loop] rate_hz = 0.0 is out of range; valid: >= 1 and <= 10000 Hz"),
    ({"loop": {"sample_window": 1.5}}, "[loop] sample_window"),
    ({"loop": {"mode": "async"}}, "valid: one of 'sync', 'cyclic'"),
    ({"loop": {"rate": 1000}}, "unknown key 'rate'"),
    ({"safety": {"max_missing": -1}}, "[safety] max_missing = -1"),
    ({"safety": {"safe_state": "open"}}, "[safety] safe_state = 'open'"),
    ({"safety": {"auto_start": "yes"}}, "must be true or false"),
    ({"limits": {"stroke_min": 0.5, "stroke_max": 0.1}}, "stroke_min = 0.5 must be below"),
    ({"setpoint": {"max_velocity": 0}}, "[setpoint] max_velocity"),
    ({"plnat": {"m": 1}}, "unknown table [plnat]"),
    ({"loop": 3}, "[loop] must be a table"),
    ({"loop": {"spin_us": -5}}, "[loop] spin_us = -5.0 is out of range"),
    ({"loop": {"spin_us": 1000}}, "[loop] spin_us = 1000 must be below the wall-clock period (1000 us)"),
])
def test_bad_values_name_key_and_range(doc, needle):
    with pytest.raises(ConfigError) as exc:
        settings_from_dict(doc, "axis.toml")
    assert needle in str(exc.value)


def test_spin_is_bounded_by_the_wall_clock_period():
    """The busy-wait before a deadline must leave the thread a sleep in every cycle; a
    time-scaled cycle is longer, so it allows a longer spin."""
    assert settings_from_dict({}).loop.spin_ns == 100_000
    assert settings_from_dict({"loop": {"time_scale": 2, "spin_us": 1500}}).loop.spin_ns == 1_500_000


def test_control_and_emulator_tables_are_accepted(tmp_path):
    p = tmp_path / "axis.toml"
    p.write_text('[plant]\nm = 40.0\n[controller]\n[emulator]\nmode = "lockstep"\n'
                 '[valve]\n[sensors]\n[loop]\nrate_hz = 500\n')
    s = load_settings(p)
    assert s.loop.rate_hz == 500 and s.raw["emulator"]["mode"] == "lockstep"


def test_cli_overrides_replace_the_file(tmp_path):
    p = tmp_path / "axis.toml"
    p.write_text("[loop]\nrate_hz = 500\n")
    assert load_settings(p, {"rate_hz": 200.0}).loop.rate_hz == 200.0


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_settings(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop\nrate_hz = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(bad)


def test_setpoint_reference_clamps_rate_limits_and_times_out():
    cfg = SetpointSettings(position_min=-0.1, position_max=0.1, max_velocity=0.5, timeout_s=0.02)
    ref = SetpointReference(cfg, T=1e-3, wall_cycle_s=1e-3)
    ref.start(0, y0=0.01)
    ref.advance()
    assert ref.x1d == 0.01 and ref.x1d_dot == 0.0  # holds the measured position
    ref.receive(1, 5.0, 9.0)  # far out of range: clamped to 0.1 m, velocity to 0.5 m/s
    assert ref.target == 0.1 and ref.velocity == 0.5
    xs = []
    for _ in range(400):
        ref.advance()
        xs.append(ref.x1d)
    steps = [b - a for a, b in zip([0.01] + xs, xs)]
    assert max(steps) <= 0.5e-3 + 1e-15  # never faster than max_velocity
    assert xs[-1] == 0.1
    assert not ref.timed_out(21)
    assert ref.timed_out(22)


def test_a_stretched_cycle_counts_reference_time_in_cycles_run():
    assert settings_from_dict({}).loop.reference_time == "deadline"
    assert settings_from_dict({"loop": {"time_scale": 5}}).loop.reference_time == "cycle"
    s = settings_from_dict({"loop": {"time_scale": 5, "reference_time": "deadline"}})
    assert s.loop.reference_time == "deadline"
