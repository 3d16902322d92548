"""``ehs-rt bench loop`` runs the real cycle in ACTIVE and reports its figures (no speed
assert: speed targets are the benchmark's output, not a test)."""

from __future__ import annotations

import json

from ehs_rt.cli import main


def test_bench_loop_reports_both_modes(tmp_path, capsys):
    js = tmp_path / "loop.json"
    assert main(["bench", "loop", "--cycles", "300", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    d = json.loads(js.read_text())
    assert d["state"] == "ACTIVE"
    for mode in ("back_to_back", "after_wake"):
        r = d[mode]
        assert r["late_frames"] == 0  # every answer was taken in its own cycle
        # ... and every cycle took both of its samples: what is timed is the work on
        # answers that were there when SYNC went out, never a receive timeout
        assert r["missing_samples"] == 0
        for series in ("cycle_us", "compute_us", "s2c_us", "rx_wait_us"):
            assert 0 < r[series]["median"] <= r[series]["p99"] <= r[series]["max"]
    assert "after_wake" in out and "back_to_back" in out
    assert d["mean_abs_u"] > 0  # the controller did step


def test_bench_loop_rejects_too_few_cycles(capsys):
    assert main(["bench", "loop", "--cycles", "5"]) == 2
    assert "--cycles 5 is invalid" in capsys.readouterr().err


def test_bench_loop_survives_a_wake_up_a_period_late():
    """On a machine that freezes, a wake-up can come a period or more late; the loop then
    runs that cycle as a later one (a later SYNC counter). The bench's answers follow the
    SYNC counter, so the loop still gets its own samples and stays ACTIVE."""
    from ehs_rt.bench.loop import measure
    from ehs_rt.timing import clock

    class LateWakes(clock.SystemClock):
        """The real clock; every 50th wake-up says it came 2.5 periods late."""

        calls = 0

        def sleep_until_ns(self, deadline_ns, spin_ns=clock.DEFAULT_SPIN_NS):
            self.calls += 1
            late = clock.sleep_until_ns(deadline_ns, spin_ns)
            return late + 2_500_000 if self.calls % 50 == 0 else late

    d = measure(200, clock=LateWakes())
    assert d["state"] == "ACTIVE"
    assert d["after_wake"]["late_frames"] == 0 and d["back_to_back"]["late_frames"] == 0
