"""``ehs-rt demo``: controller and emulator in real time in one process on the virtual bus.
The acceptance run: no fault, e1 RMS after 3 s within 2x of ``ehs-rt sim --case 1 --rate
1000`` over the same window, the JSON keys, the plots."""

from __future__ import annotations

import json

from ehs_rt.cli import main
from ehs_rt.sim.run import simulate

DURATION = 6.0


def test_demo_tracks_in_real_time_like_the_offline_sim(tmp_path, capsys):
    js, plots = tmp_path / "demo.json", tmp_path / "plots"
    rc = main(["demo", "--duration", str(DURATION), "--json", str(js), "--plot", str(plots)])
    out = capsys.readouterr()
    d = json.loads(js.read_text())
    assert rc == 0, out.out + out.err
    for key in ("rms", "max_abs", "rms_after_3s", "cycles", "overruns", "faults", "rx_rejects"):
        assert key in d, key
    assert d["faults"] == 0 and d["state"] == "ACTIVE"
    assert d["emulator_mode"] == "realtime" and d["emulator_thread"] is True
    sim = simulate("cfvftc-adc", case=1, rate=1000.0, duration=DURATION)
    assert d["rms_after_3s"] <= 2.0 * sim.metrics["rms_after_3s"], (d["rms_after_3s"],
                                                                    sim.metrics["rms_after_3s"])
    # the table and the figures a user sees
    assert "e1 RMS after 3 s" in out.out and "overruns" in out.out
    names = {p.name for p in plots.iterdir()}
    assert {"tracking.png", "e1.png", "u.png", "timing.png", "state.png"} <= names
