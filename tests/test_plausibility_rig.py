"""The plausibility monitors on the lockstep rig (issue 20's acceptance): every value fault
the emulator injects (frames packed by the project's codecs: CRC and counter valid) is
caught in its bound, named in the summary and in ``fault_events``; and none fires on a
healthy axis with the real sensor's noise (0.5 um RMS position, 10 kPa RMS per pressure,
LSB 10 nm / 500 Pa) over every corner of the valve robustness grid, both paper cases, the
offline runs and the identification experiment."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.runtime.plausibility import Plausibility
from ehs_rt.runtime.settings import SafetySettings
from ehs_rt.runtime.supervisor import PLAUSIBILITY, ControlWord
from test_sim_valve import CORNERS as VALVE_CORNERS

pytestmark = pytest.mark.slow

#: the real sensor ([sensors] of ehs_rt.physics.sensor): white noise of 0.5 um RMS on the
#: position and 10 kPa RMS on each pressure, quantised to the DBC's LSBs, on top of the
#: paper's noise signal
NOISE = {"position_noise_m": 0.5e-6, "pressure_noise_pa": 10e3, "position_lsb_m": 1e-8,
         "pressure_lsb_pa": 500.0}
PLAUSIBLE_NAMES = {f.name for f in PLAUSIBILITY}
ONSET = 2.0  # s of plant time (the emulator's clock: SYNCs x T)


def _lockstep(duration: float, cfg: dict | None = None, faults=(), case: int = 1,
              latency: float | None = None):
    cfg = {"sensors": NOISE, **(cfg or {})}
    opts = LoopbackOptions(mode="lockstep", synchronous=True, config=cfg, faults=list(faults),
                           case=case)
    if latency is not None:
        opts = LoopbackOptions(mode="lockstep", synchronous=True, config=cfg,
                               faults=list(faults), case=case, latency_s=latency)
    return run_loopback(duration, opts)


@pytest.mark.parametrize("spec, names, bound_s", [
    ("lvdt:freeze@2+0.3", {"POSITION_FROZEN", "POSITION_INNOVATION"}, 0.010),
    ("lvdt:replay@2+0.3", {"POSITION_INNOVATION"}, 0.010),
    ("lvdt:jump=0.001@2", {"POSITION_INNOVATION"}, 0.010),
    ("pressure:freeze@2", {"PRESSURE_FROZEN"}, 0.050),
    ("pressure:zero@2", {"PRESSURE_IMPLAUSIBLE"}, 0.050),
])
def test_a_value_fault_is_caught_in_its_bound_and_named(spec, names, bound_s):
    res = _lockstep(2.2, faults=[spec])
    s = res.summary
    assert s["state"] == "FAULT" and s["faults"] == 1, s["fault_events"]
    ev = s["fault_events"][0]
    assert ev["fault"] in names, ev
    assert s["last_fault"] == ev["fault"]
    assert s["rx_rejects"] == 0  # the frames themselves were valid: CRC, counter, range
    delay = ev["t_s"] - ONSET
    assert -1e-9 <= delay <= bound_s + 1e-9, (spec, delay)
    # the safe command went out in the detection cycle: every row from there is FAULT
    d = res.data
    i = int(np.argmax(d["state"] == 3))
    assert np.all(d["state"][i:] == 3) and np.all(d["u"][i:] == 0.0)
    assert np.all(d["control_word"][i:] == int(ControlWord.HOLD))  # from the detection on
    assert d["state"][i - 1] == 2  # the row before was still closed-loop
    # the true rod never ran away while the loop was closed
    active = d["state"] == 2
    assert np.max(np.abs(d["x1"] - d["x1d"])[active]) <= 5e-3


def test_a_freeze_at_a_slow_phase_is_caught_by_the_repeat_count():
    """At 27 mm/s the innovation of a freeze (27 um a cycle) stays below its bound: the
    exact repeats of the raw value catch it, frozen_position_cycles after the onset."""
    res = _lockstep(3.0, faults=["lvdt:freeze@2.95"])
    ev = res.summary["fault_events"]
    assert [e["fault"] for e in ev] == ["POSITION_FROZEN"]
    n = SafetySettings().frozen_position_cycles
    assert 0.0 <= ev[0]["t_s"] - 2.95 <= (n + 1) * 1e-3 + 1e-9


#: the valve robustness grid of tests/test_sim_valve.py (the true plant changes, the
#: controller's [model] stays nominal), over the lockstep rig with the sensors' noise
CORNERS = {"nominal": {}, **VALVE_CORNERS}


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("name", list(CORNERS))
def test_no_plausibility_fault_on_a_healthy_axis_in_any_corner(name, case):
    spec = {t: dict(v) for t, v in CORNERS[name].items() if t != "latency"}
    spec["model"] = {"natural_frequency_hz": 150.0, "damping": 0.7, "m": 40.0, "Ct": 7e-12}
    # timing budgets out of the way: the lockstep plant does not move with the wall clock;
    # the valve's spool monitor too: with this pressure noise the gains before the
    # sensor-aware design chattered past it in case 2 (SPOOL_STUCK at 0.72 s, monitors
    # off as well), which ends the run before the monitors have seen it
    spec["safety"] = {"overrun_budget": 100000, "valve_status_timeout_s": 100.0}
    spec.setdefault("valve", {})["deviation_time_s"] = 0.0
    res = _lockstep(4.0, spec, case=case, latency=CORNERS[name].get("latency"))
    faults = [e["fault"] for e in res.summary["fault_events"]]
    assert not set(faults) & PLAUSIBLE_NAMES, (name, case, res.summary["fault_events"])
    assert res.summary["state"] == "ACTIVE", (name, case, faults)


def _scan_offline(res) -> list[str]:
    """The position monitors over an offline run (``ehs-rt sim``: its measured y, the
    observer's x2^ before each step, the reference): the names they would trip."""
    p = Plausibility(SafetySettings(), 1.0 / res.rate_hz)
    p.start()
    y, x2 = res.channel("y"), res.channel("x2_hat")
    hits = []
    for k in range(1, len(y)):
        name = p.position(k, float(y[k]), float(y[k]), float(x2[k - 1]), float(res.x1d[k]),
                          float(res.x1d_dot[k]))
        if name:
            hits.append(f"{name} at t = {res.t[k]:.3f} s: {p.detail}")
            p.start()
    return hits


@pytest.mark.parametrize("sensors", ["golden", "real"])
@pytest.mark.parametrize("controller", ["cfvftc-adc", "cfvftc-dc", "cftc", "pid"])
@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("valve", ["ideal", "second_order"])
def test_no_plausibility_fault_over_the_golden_offline_runs(controller, case, valve, sensors):
    """The golden figures' runs (their [sensors] defaults), and the same with the real
    sensor's noise."""
    from ehs_rt.axis.config import axis_config
    from ehs_rt.sim import simulate

    cfg = {"valve": {"spool_model": valve}}
    if sensors == "real":
        cfg["sensors"] = dict(NOISE)
    res = simulate(controller, case=case, duration=10.0, latency=0.4e-3,
                   config=axis_config(cfg))
    assert _scan_offline(res) == []


def test_no_plausibility_fault_in_the_identification_experiment():
    from ehs_rt.commission.experiment import emulated_experiment, identify_settings

    raw = {"sensors": NOISE}
    exp = emulated_experiment(raw, identify_settings(raw))
    assert exp.fault is None, exp.message
