"""`ehs-rt demo --record`: the file carries the emulator's true state (x1, x2, x3_true),
as docs/realtime.md says and `ehs-rt plot` draws it ("true x1" in tracking.png and e1.png)."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.cli import main
from ehs_rt.runtime.recorder import Recorder


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_the_demo_recording_has_the_emulators_true_state(tmp_path, capsys, suffix):
    rec = tmp_path / f"demo{suffix}"
    js = tmp_path / "demo.json"
    assert main(["demo", "--lockstep", "--duration", "0.5", "--record", str(rec),
                 "--json", str(js)]) == 0
    capsys.readouterr()
    d = Recorder.load(rec)
    for name in ("x1", "x2", "x3_true"):
        assert name in d and len(d[name]) == len(d["t"]), name
    # the true position is not the LVDT's (its noise and 10 nm steps) but close to it
    active = d["state"] == 2
    assert not np.array_equal(d["x1"][active], d["y"][active])
    assert np.max(np.abs(d["x1"][active] - d["y"][active])) < 5e-6
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([rec.name, js.name])
