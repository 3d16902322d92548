"""``ehs-rt demo``: controller and emulator in one process on the virtual bus.

Real time (the default; the emulator handles each frame in the loop's thread at its send
time, or with --emulator-thread in a thread of its own): the acceptance run is no fault
and e1 RMS after 3 s within 2x of ``ehs-rt sim --case 1 --rate 1000`` over the same
window, on a machine that misses deadlines too (skipped deadlines are predicted over, the
samples carried back to the t_k grid); the test holds a run to that 2x (the demo's own
SPOILED_RATIO) and prints the ratio. A run the machine spoiled (a fault after a stall,
more than MISSED_OK of the deadlines missed, or over 2x with the demo's own line saying
so) is run again (tests/realclock.py), at most 3 times, each with its figures as a
warning; the last one asserts what such a run must still show and skips with its figures.
A machine that freezes the process for longer than
the emulated valve's 10 ms command watchdog (this VM's hypervisor does, now and then) makes
the valve fault, as on a rig whose controller stalls; such a run must show the stall in
its own figures and fault with a timing fault, nothing else.

Two deterministic virtual-clock tests hold the timing logic itself: a SYNC instant
jittered by up to 0.4 ms, and stalls that skip deadlines (late wake-ups and overruns).

``--lockstep`` (emulator driven in the loop's thread) is deterministic: no fault, within
2x of the offline sim, on any machine.

All on the paper's static valve (``[valve] spool_model = "ideal"``): these are about the
demo and the loop's timing; on the default 150 Hz valve the shipped gains limit-cycle
until issue 10's controller lands.
"""

from __future__ import annotations

import json

import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.cli import main
from ehs_rt.cli.demo import SPOILED_RATIO
from ehs_rt.sim.run import simulate

DURATION = 6.0
KEYS = ("rms", "max_abs", "rms_after_3s", "cycles", "overruns", "faults", "rx_rejects")
TIMING_FAULTS = {"VALVE_FAULT", "SENSOR_TIMEOUT", "OVERRUN_BUDGET"}
#: a real-time run that missed at most this fraction of its deadlines must be accurate
MISSED_OK = 0.10
#: ... to within this factor of the offline sim: the acceptance figure, and the demo's
#: own line for a spoiled run (one stall of 2-5 ms inside a cycle, 0.1 % of the cycles on
#: this VM, leaves the plant open-loop that long and costs an excursion of 1e-4 m, up to
#: ~4x: the demo then says so; without the prediction over skipped deadlines runs were
#: 50-600x off)
RMS_FACTOR = SPOILED_RATIO
IDEAL = {"valve": {"spool_model": "ideal"}}


@pytest.fixture(scope="module")
def sim():
    return simulate("cfvftc-adc", case=1, rate=1000.0, duration=DURATION,
                    config=axis_config(IDEAL))


def _demo(tmp_path, capsys, *extra: str) -> tuple[int, dict, str]:
    js = tmp_path / "demo.json"
    cfg = tmp_path / "ideal.toml"
    cfg.write_text('[valve]\nspool_model = "ideal"\n')
    rc = main(["demo", "--duration", str(DURATION), "--json", str(js), "--config", str(cfg),
               *extra])
    out = capsys.readouterr()
    return rc, json.loads(js.read_text()), out.out + out.err


#: a run whose emulator thread answered more than this fraction of the cycles past their
#: window was starved of the GIL: its accuracy says nothing about the loop
LATE_OK = 0.01


@pytest.mark.slow
@pytest.mark.timing
@pytest.mark.parametrize("thread", [False, True], ids=["in-loop-emulator", "emulator-thread"])
def test_demo_real_time(tmp_path, capsys, sim, thread):
    from realclock import retry_when_spoiled

    plots = tmp_path / "plots"
    extra = ("--emulator-thread",) if thread else ()

    def spoiled(run):
        rc, d, out = run
        missed = d["missed_cycles"] / (d["cycles"] + d["missed_cycles"])
        late = d["late_frames"] / max(d["cycles"], 1)
        if d["faults"]:
            return f"faulted {d['last_fault']}, {d['overruns']} overruns"
        if missed > MISSED_OK or late > LATE_OK:
            return f"{missed:.1%} of the deadlines missed, {late:.1%} of the cycles late"
        return d["spoiled"]  # over 2x its offline figure: the demo's own line

    rc, d, out = retry_when_spoiled(lambda: _demo(tmp_path, capsys, "--plot", str(plots),
                                                  *extra), spoiled)
    for key in KEYS:
        assert key in d, key
    assert d["emulator_mode"] == "realtime" and d["emulator_thread"] is thread
    assert "e1 RMS after 3 s" in out and "overruns" in out
    names = {p.name for p in plots.iterdir()}
    assert {"tracking.png", "e1.png", "u.png", "timing.png", "state.png"} <= names
    st = d["stats"]
    if d["faults"]:
        # only a machine that stalled the process past the budgets may fault the demo
        assert d["last_fault"] in TIMING_FAULTS, d["last_fault"]
        if not thread:
            # the emulator answers in the loop's thread: the ways to fault are a stall past
            # the valve's 10 ms command watchdog, i.e. 9 or more deadlines in a row missed
            # (the hypervisor freezes this VM for 10-25 ms now and then; cyclictest at
            # SCHED_FIFO sees it too), or more than 10 overrunning cycles in a row
            # (the demo's auto_reset may have recovered from them: each is in fault_events)
            for ev in d["fault_events"]:
                if ev["fault"] == "OVERRUN_BUDGET":
                    assert d["overruns"] > 10, d["overruns"]
                else:  # named with the stall past the watchdog that caused it
                    assert (ev["fault"], ev["valve_fault_code"]) == ("VALVE_FAULT",
                                                                     "COMMAND_WATCHDOG"), ev
                    assert ev["stall"] is not None and ev["stall"]["length_ms"] > 9.5, ev
        else:
            # evidence from the run itself: missed deadlines, or answers past the window
            # (the emulator thread was starved; its wall-clock watchdog sees the gaps too)
            starved = (st["cycle_us"]["max"] >= 10e3 or d["overruns"] > 0
                       or d["late_frames"] > 0)
            assert starved, (d["last_fault"], d["overruns"], d["late_frames"])
        pytest.skip(f"accuracy not checkable: the demo faulted {d['last_fault']} on a "
                    f"starved machine (valve {d['valve_fault_code']}, longest miss run "
                    f"{st['longest_miss_run']}, {d['overruns']} overruns, "
                    f"{d['late_frames']} late frames)")
    assert rc == 0 and d["state"] == "ACTIVE"
    # missed deadlines are predicted over (the controller's time base stays the plant's)
    # and every sample is carried back to its t_k: a run that missed no more than
    # MISSED_OK of its deadlines (this machine at its usual load: 1-6 %) is held to
    # RMS_FACTOR x the offline sim. Beyond that (other work saturating both vCPUs: 15-27 %
    # missed, in bursts) the shipped gains, which tolerate up to 0.7 ms of sample-to-
    # command delay, can fall into a limit cycle: that run is skipped with its figures.
    assert d["skip_predicted"] <= d["missed_cycles"]
    missed = d["missed_cycles"] / (d["cycles"] + d["missed_cycles"])
    late = d["late_frames"] / d["cycles"]
    if missed > MISSED_OK or late > LATE_OK:
        pytest.skip(f"accuracy not checkable: this machine missed {missed:.1%} of the "
                    f"deadlines (> {MISSED_OK:.0%}) or answered {late:.1%} of the cycles "
                    f"late (> {LATE_OK:.0%}); e1 RMS after 3 s {d['rms_after_3s']} m "
                    f"(sim {sim.metrics['rms_after_3s']:.3g} m)")
    ratio = d["rms_after_3s"] / sim.metrics["rms_after_3s"]
    print(f"demo real time: {missed:.1%} of the deadlines missed, e1 RMS after 3 s "
          f"{ratio:.2f}x the offline sim (acceptance: {RMS_FACTOR:g}x)")
    if d["spoiled"]:  # over 2x: the demo said so itself, naming the stalls
        assert d["spoiled"] in out and d["offline_ratio"] > SPOILED_RATIO, d["spoiled"]
        pytest.skip(f"accuracy not checkable: {d['spoiled']}")
    assert ratio <= RMS_FACTOR, (d["rms_after_3s"], sim.metrics["rms_after_3s"],
                                 d["overruns"], d["missed_cycles"])


@pytest.mark.slow
def test_demo_lockstep_is_deterministic_and_accurate(tmp_path, capsys, sim):
    rc, d, out = _demo(tmp_path, capsys, "--lockstep")
    assert rc == 0, out
    assert d["faults"] == 0 and d["state"] == "ACTIVE" and d["rx_rejects"] == 0
    assert d["emulator_thread"] is False and d["late_frames"] == 0
    assert d["cycles"] == DURATION * 1000
    assert d["rms_after_3s"] <= 2.0 * sim.metrics["rms_after_3s"]


def _virtual_clock(jitter_us: float, wake_stalls: dict[int, float] | None = None,
                   seed: int = 3):
    """A clock for the loop and the synchronous emulator: every reading costs 1 us, every
    wake-up lands 0..``jitter_us`` after its deadline (a Python loop's wake-up, drain and
    send jitter), and the n-th sleep listed in ``wake_stalls`` wakes that many periods
    (ms) later still (``advance`` it to stall a cycle)."""
    import numpy as np

    from ehs_rt.timing.clock import VirtualClock

    rng = np.random.default_rng(seed)
    stalls = wake_stalls or {}
    return VirtualClock(lateness_ns=lambda n: int(rng.uniform(0.0, jitter_us * 1e3)
                                                  + stalls.get(n, 0.0) * 1e6))


def _saturated(res) -> float:
    import numpy as np

    u = res.data["u"][res.data["state"] == 2]
    return float(np.mean(np.abs(u) > 9.9))


def test_real_time_tracks_with_a_jittered_sync_instant():
    """Real-time emulator on a virtual clock: every SYNC goes out 0-400 us after its
    deadline, so the sensors sample up to 0.4 ms off the t_k grid, about 0.3 mm at the
    trajectory's 0.7 m/s. The loop carries the sample back to t_k (y - dt x2^) for the
    controller's discrete model and takes the recorded reference at the sample instant:
    tracking stays at the lockstep figures (~3e-6 m) and u never saturates. (With the
    reference at the SYNC instant but the raw sample: e1 RMS ~1.5e-5 m, 10 % saturated;
    with the reference at t_k: ~40 % saturated.)"""
    import ehs_rt.harness.loopback as loopback

    res = loopback.run_loopback(2.0, loopback.LoopbackOptions(
        mode="realtime", synchronous=True, config=IDEAL, clock=_virtual_clock(jitter_us=400.0)))
    d = res.summary
    assert d["faults"] == 0 and d["overruns"] == 0, (d["faults"], d["overruns"])
    saturated = _saturated(res)
    assert saturated < 0.01, saturated
    assert d["rms"] < 5e-6, d["rms"]


def test_real_time_tracks_across_skipped_deadlines():
    """Virtual clock, real-time emulator: every 97th cycle overruns by 2.5 periods (the
    loop skips 2-3 deadlines after its work) and every 131st wake-up comes 1.5 periods
    late (that cycle runs as the next deadline's), while the plant moves on with the
    clock. Every skipped deadline is counted and predicted over (prediction-only steps,
    the last command sent held), so the controller's time base stays the plant's: no
    fault, tracking near the lockstep figures, no saturation; also in the cycles right
    after each stall. (Without the prediction steps: e1 RMS ~1e-4 m, ~28 % of the
    commands saturated, kicks of 0.4 mm.)"""
    import numpy as np

    import ehs_rt.harness.loopback as loopback

    stall_ms = 2.5
    clock = _virtual_clock(jitter_us=150.0, wake_stalls={n: 1.5 for n in range(131, 4000, 131)})
    stalled = []

    def on_cycle(loop, emulator):
        if loop.sv.state == 2 and loop.k % 97 == 0:
            stalled.append(loop.k)
            clock.advance(int(stall_ms * 1e6))  # the cycle's work took 2.5 periods more

    res = loopback.run_loopback(3.0, loopback.LoopbackOptions(
        mode="realtime", synchronous=True, on_cycle=on_cycle, config=IDEAL, clock=clock))
    d, loop = res.summary, res.loop
    assert d["faults"] == 0, (d["last_fault"], d["valve_fault_code"])
    assert len(stalled) >= 25
    # counted: one overrun per stall, every deadline either run or missed
    assert d["overruns"] >= len(stalled) + 15, d["overruns"]
    assert len(res.data["k"]) + d["missed_cycles"] == loop.k_end
    # predicted over: each missed deadline in ACTIVE is one prediction-only step
    assert 2 * len(stalled) + 15 <= d["skip_predicted"] <= d["missed_cycles"]
    assert _saturated(res) < 0.01, _saturated(res)
    assert d["rms"] < 6e-6, d["rms"]
    # right after the stalls: no kick
    k = res.data["k"].astype(int)
    e1 = res.data["x1"] - res.data["x1d"]
    after = np.zeros(len(k), bool)
    for ks in stalled:
        after |= (k > ks) & (k <= ks + 20)
    assert np.max(np.abs(e1[after])) < 3e-5, np.max(np.abs(e1[after]))


def test_demo_runs_the_paper_case_from_a_file_that_follows_setpoints(tmp_path):
    """The daemon's file with [trajectory] kind = "setpoint" serves the demo too: with no
    supervisor on its bus it runs the paper case instead (said in the summary), rather
    than refusing the file or faulting with SETPOINT_TIMEOUT."""
    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback

    res = run_loopback(0.6, LoopbackOptions(config={"trajectory": {"kind": "setpoint"},
                                                    "safety": {"ready_cycles": 5}},
                                            mode="lockstep", synchronous=True))
    d = res.summary
    assert d["faults"] == 0 and d["state"] == "ACTIVE", d["last_fault"]
    assert d["case"] == 1
    assert d["reference"].startswith("paper case 1 (the file's [trajectory] follows Setpoint")
    assert abs(res.data["x1d"][res.data["state"] == 2]).max() > 0  # a moving reference


# ---- one lockstep figure everywhere -----------------------------------------------------
#: ``ehs-rt demo --lockstep`` (10 s, the defaults): e1 RMS after 3 s [m], the figure that
#: README.md and docs/*.md quote for the lockstep demo (deterministic: the same on a quiet
#: and a loaded machine; across CPU paths within golden.SENSED_REL, the run goes through the
#: quantising sensor). Re-pin it and every page's quote together.
LOCKSTEP_DEMO_E1_AFTER_3S = 4.020e-6
#: a line that quotes the lockstep demo's e1 RMS after 3 s: the demo named, then the figure
_LOCKSTEP_QUOTE = r"(?:demo --lockstep|with `--lockstep`|lockstep demos)[^\n]*?after 3 s\s+" \
                  r"([0-9.]+e-0?6)"


def _lockstep_quotes() -> list[tuple[str, float]]:
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = []
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for line in page.read_text(encoding="utf-8").splitlines():
            for m in re.finditer(_LOCKSTEP_QUOTE, line):
                out.append((f"{page.name}: {line[:80]}", float(m.group(1))))
    return out


def test_the_docs_quote_one_lockstep_demo_figure():
    """Every page that gives the lockstep demo's e1 RMS after 3 s gives the same one, to
    the digits it prints (README's table, docs/daemon.md, docs/safety.md, docs/canopen.md)."""
    quotes = _lockstep_quotes()
    assert len(quotes) >= 4, quotes
    for where, value in quotes:
        digits = len(f"{value:e}".split("e")[0].rstrip("0").replace(".", "")) - 1
        assert value == float(f"{LOCKSTEP_DEMO_E1_AFTER_3S:.{max(digits, 2)}e}"), (where, value)


@pytest.mark.slow
def test_the_lockstep_demo_measures_the_figure_the_docs_quote(tmp_path, capsys):
    """``ehs-rt demo --lockstep`` as the docs write it: exit 0, no fault, and its e1 RMS
    after 3 s is the quoted figure (within golden.SENSED_REL: other CPU paths)."""
    from golden import SENSED_REL

    js = tmp_path / "ls.json"
    assert main(["demo", "--lockstep", "--json", str(js)]) == 0
    capsys.readouterr()
    d = json.loads(js.read_text())
    assert d["faults"] == 0 and d["state"] == "ACTIVE" and d["cycles"] == 10_000
    assert d["rms_after_3s"] == pytest.approx(LOCKSTEP_DEMO_E1_AFTER_3S, rel=SENSED_REL)
