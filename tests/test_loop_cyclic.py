"""Cyclic mode: sensors on their own timers (their own counters, no SYNC answer). The loop
takes the newest valid sample, innovates only with a sample new in the cycle, and treats
one older than ``stale_periods`` as missing (then SENSOR_TIMEOUT). The sensors' timer
runs on the loop's ``VirtualClock`` in the loop's thread (``ScriptedRig(synchronous=True)``):
the same samples in the same cycles under any load."""

from __future__ import annotations

import numpy as np

from ehs_rt.harness.responder import ScriptedRig
from ehs_rt.runtime.supervisor import Fault, State
from ehs_rt.timing.clock import VirtualClock

TS = 5.0


def test_cyclic_sensors_close_the_loop_and_go_stale():
    cfg = {"loop": {"mode": "cyclic", "stale_periods": 3.0, "time_scale": TS,
                    "stats_interval_s": 0},
           "safety": {"ready_cycles": 5, "max_missing": 5, "valve_status_timeout_s": 100.0,
                      "overrun_budget": 1000}}
    # the sensors' own period: a little faster than the loop's, so the counters never match k
    rig = ScriptedRig(cfg, cyclic_period_s=0.9e-3 * TS, clock=VirtualClock(), synchronous=True)
    marks = {}

    def hook(loop, nodes):
        if loop.sv.state == State.ACTIVE and "active" not in marks:
            marks["active"] = loop.k
        if "active" in marks and loop.k >= marks["active"] + 100 and "silent" not in marks:
            marks["silent"] = loop.k
            nodes.silent = True
        if loop.sv.state == State.FAULT and "fault" not in marks:
            marks["fault"] = loop.k
            loop.stop()

    rig.run(max_cycles=1000, hook=hook)
    d = rig.close()
    assert "silent" in marks, marks
    active = (d["state"] == int(State.ACTIVE)) & (d["k"] < marks["silent"])
    assert active.sum() >= 80
    assert d["have_y"][active].mean() > 0.9 and d["have_p"][active].mean() > 0.9
    assert rig.validator.rejected_total == 0  # own counters, continuity-checked
    # silent after cycle s: fresh for stale_periods, then max_missing predicted, then fault
    assert rig.loop.sv.last_fault == Fault.SENSOR_TIMEOUT
    run = np.sum((d["k"] > marks["silent"]) & (d["k"] <= marks["fault"]))
    assert 3 + 1 <= run <= 3 + 5 + 2
