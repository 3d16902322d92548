"""`ehs-rt bench codec` runs, checks fast == cantools bytes for every message and writes the
JSON the issue specifies (figures are printed, not asserted: speed is not a test)."""

from __future__ import annotations

import json

from ehs_rt.can import load_codecs
from ehs_rt.cli import main


def test_bench_codec_json(tmp_path, capsys) -> None:
    out = tmp_path / "sub" / "codec.json"
    assert main(["bench", "codec", "--number", "200", "--repeat", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    for side in ("fast", "cantools"):
        assert doc[side]["pack_median_us"] > 0 and doc[side]["unpack_median_us"] > 0
    assert [r["name"] for r in doc["messages"]] == list(load_codecs())
    assert not any(r.get("mismatch") for r in doc["messages"])
    assert doc["validator_feed_us"] > 0
    text = capsys.readouterr().out
    assert "median" in text and "Valve_Command" in text


def test_bench_codec_bad_arguments(capsys) -> None:
    try:
        main(["bench", "codec", "--number", "0"])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("--number 0 was accepted")
    assert "--number: '0' is out of range" in capsys.readouterr().err
