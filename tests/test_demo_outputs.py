"""What `ehs-rt demo` writes and says, without the real clock: the recording carries the
emulator's true state (x1, x2, x3_true), as docs/realtime.md says and `ehs-rt plot` draws
it; the summary compares a real-time run with the offline figure and says plainly when
stalls spoiled the tracking."""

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


def _summary(rms_after_3s, mode="realtime", stalls=()):
    return {"rms_after_3s": rms_after_3s, "emulator_mode": mode, "stall_ms": 5.0,
            "stalls": list(stalls), "stalls_total": len(stalls), "missed_cycles": 123}


def _args(**kw):
    import argparse

    base = dict(controller="cfvftc-adc", case=1, duration=4.0, gains="default")
    return argparse.Namespace(**{**base, **kw})


def test_a_run_within_twice_the_offline_figure_is_compared_not_flagged():
    from ehs_rt.cli.demo import compare_offline
    from ehs_rt.sim import simulate

    offline = simulate("cfvftc-adc", case=1, duration=4.0, latency=0.4e-3).metrics["rms_after_3s"]
    out = compare_offline(_summary(1.5 * offline), _args(), {})
    assert out["offline_rms_after_3s"] == offline and out["offline_latency_us"] == 400.0
    assert out["offline_ratio"] == pytest.approx(1.5) and out["spoiled"] is None
    # lockstep is its own offline figure; a run shorter than 3 s has nothing to compare
    assert compare_offline(_summary(9 * offline, mode="lockstep"), _args(), {})["spoiled"] is None
    assert compare_offline(_summary(None), _args(), {})["offline_ratio"] is None


def test_a_run_over_twice_the_offline_figure_names_its_stalls():
    from ehs_rt.cli.demo import compare_offline

    stalls = [{"t_s": 1.5, "length_ms": 22.0, "skipped": 21},
              {"t_s": 3.25, "length_ms": 10.5, "skipped": 10}]
    d = _summary(1e-4, stalls=stalls)
    out = compare_offline(d, _args(), {})
    assert out["offline_ratio"] > 2.0
    assert out["spoiled"].startswith("the tracking was spoiled by this machine: e1 RMS after "
                                     "3 s 1.000e-04 m is ")
    assert ("(2 stalls over 5 ms, 32.5 ms in all, the longest 22.0 ms at t = 1.500 s; 123 "
            "deadlines missed)") in out["spoiled"]
    quiet = compare_offline(_summary(1e-4), _args(), {})
    assert "(no stall over 5 ms, 123 deadlines missed)" in quiet["spoiled"]
