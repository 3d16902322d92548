"""Bus-load arithmetic: worst-case stuffed frame lengths, the schedule from the DBC, the 70 %
refusal with the arithmetic, and the `ehs-rt busload` command."""

from __future__ import annotations

import json

import pytest

from ehs_rt.can import BusLoadError, check_bus_load, compute_bus_load, frame_bits, load_codecs
from ehs_rt.cli import main
from ehs_rt.config import ConfigError

CODECS = load_codecs()


def test_worst_case_frame_bits() -> None:
    # 47 + 8n + floor((34 + 8n - 1) / 4): 8 bytes 135, 1 byte 65, 0 bytes 55
    assert [frame_bits(n) for n in (0, 1, 2, 8)] == [55, 65, 75, 135]
    assert frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError, match="0..8"):
        frame_bits(9)


def test_schedule_at_1khz_1mbit() -> None:
    r = compute_bus_load(CODECS, rate_hz=1000, bitrate=1_000_000)
    rows = {m.name: m for m in r.per_message}
    assert r.sync_bits_per_cycle == 65 + 3 * 135  # SYNC + LVDT + Pressure + Valve_Command
    assert rows["Valve_Status"].frames_per_s == 100  # cyclic 10 ms, independent of rate
    assert rows["Heartbeat_Valve"].frames_per_s == 10
    assert rows["EStop"].frames_per_s == 0  # event
    assert r.bits_per_s == 470 * 1000 + 4 * 135 * 100 + 4 * 65 * 10
    assert r.fraction == pytest.approx(0.5266)
    assert r.bits_per_cycle == pytest.approx(526.6)
    text = str(r)
    assert "52.66%" in text and "LVDT_Position" in text and "0x190" in text
    # the OnSync part scales with the control rate, the cyclic part does not
    half = compute_bus_load(CODECS, rate_hz=500, bitrate=1_000_000)
    assert half.bits_per_s == 470 * 500 + 56600


def test_refusal_shows_the_arithmetic() -> None:
    assert check_bus_load(CODECS, 1000, 1_000_000).fraction < 0.70
    with pytest.raises(BusLoadError) as exc:
        check_bus_load(CODECS, 1000, 500_000)
    msg = str(exc.value)
    for part in ("105.3 %", "70 %", "470 bit/cycle x 1000 Hz", "56600 bit/s cyclic",
                 "526600 bit/s", "/ 500000 bit/s", "<= 624 Hz"):
        assert part in msg, (part, msg)
    assert isinstance(exc.value, ConfigError)
    assert check_bus_load(CODECS, 624, 500_000).fraction <= 0.70
    with pytest.raises(BusLoadError):
        check_bus_load(CODECS, 625, 500_000)
    with pytest.raises(ConfigError, match="rate"):
        compute_bus_load(CODECS, 0, 1_000_000)
    with pytest.raises(ConfigError, match="limit"):
        check_bus_load(CODECS, 1000, 1_000_000, limit=1.5)


def test_busload_command(capsys, tmp_path) -> None:
    out_json = tmp_path / "load.json"
    assert main(["busload", "--rate", "1000", "--bitrate", "1000000", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "52.66%" in out and "ok: 52.7 %" in out
    doc = json.loads(out_json.read_text())
    assert doc["fraction"] == pytest.approx(0.5266) and len(doc["messages"]) == len(CODECS)
    assert main(["busload", "--bitrate", "500000"]) == 2
    captured = capsys.readouterr()
    assert "ehs-rt busload: error: bus load 105.3 % exceeds the 70 % limit" in captured.err
    assert "Traceback" not in captured.err
    assert main(["busload", "--dbc", str(tmp_path / "none.dbc")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--rate", "0"], ["--rate", "fast"], ["--bitrate", "-5"],
                                  ["--limit", "2"]])
def test_busload_bad_arguments_exit_2(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["busload", *argv])
    assert exc.value.code == 2
    assert "ehs-rt busload: error: argument" in capsys.readouterr().err
