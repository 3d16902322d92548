"""The value faults of the emulator's sensor nodes (``firmware_sim.faults``): replay, jump,
drift, zero (and freeze) change the sampled values before the frame is packed, so the
frame keeps a fresh counter and a valid CRC (the rig tests: no reject)."""

from __future__ import annotations

import random

import pytest

from firmware_sim.faults import REPLAY_MAX, FaultSyntaxError, NodeFaults, parse_fault


def node(*specs: str) -> NodeFaults:
    return NodeFaults([parse_fault(s) for s in specs], random.Random(0))


def run(nf: NodeFaults, n: int, width: int = 1) -> list[tuple[float, ...]]:
    """Sample i at t = i ms with the live values (i, 10 i, ...)."""
    return [nf.values(i * 1e-3, tuple(float(i * 10**j) for j in range(width)))
            for i in range(n)]


def test_replay_sends_the_values_of_n_samples_earlier_while_active():
    got = run(node("lvdt:replay=3@0.005+0.004"), 12)
    assert [v[0] for v in got] == [0, 1, 2, 3, 4, 2, 3, 4, 5, 9, 10, 11]


def test_replay_defaults_to_256_syncs_and_covers_every_pressure():
    f = parse_fault("pressure:replay@0.3")
    assert f.value == 256
    got = run(node("pressure:replay@0.3"), 400, width=3)
    assert got[300] == (44.0, 440.0, 4400.0) and got[399] == (143.0, 1430.0, 14300.0)


def test_before_its_history_a_replay_repeats_the_first_sample():
    assert [v[0] for v in run(node("lvdt:replay=5"), 4)] == [0, 0, 0, 0]


def test_jump_and_drift_add_to_the_position():
    got = run(node("lvdt:jump=0.5@0.002+0.002"), 6)
    assert [v[0] for v in got] == [0, 1, 2.5, 3.5, 4, 5]
    got = run(node("lvdt:drift=1000@0.002"), 5)  # 1 m per ms
    assert [round(v[0], 6) for v in got] == [0, 1, 2, 4, 6]


def test_zero_reads_every_value_as_0():
    got = run(node("pressure:zero@0.001+0.001"), 3, width=3)
    assert got == [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (2.0, 20.0, 200.0)]


@pytest.mark.parametrize("spec, needle", [
    ("lvdt:replay=0", "replay"), (f"lvdt:replay={REPLAY_MAX + 1}", "replay"),
    ("lvdt:replay=2.5", "replay"), ("lvdt:jump", "needs a value"),
    ("pressure:jump=1", "does not apply"), ("valve:zero", "does not apply"),
    ("pressure:zero=1", "takes no value"), ("lvdt:drift=x", "not a number"),
])
def test_bad_value_fault_specs_name_the_problem(spec, needle):
    with pytest.raises(FaultSyntaxError, match=needle):
        parse_fault(spec)
