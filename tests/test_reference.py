"""Trajectories: exact derivatives, tables, CSV, and errors that name the key."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_rt.config import ConfigError
from ehs_rt.reference import make_reference, paper_reference


@pytest.mark.parametrize("table", [
    {"kind": "case1"}, {"kind": "case2"},
    {"kind": "sine", "amplitude": 0.02, "frequency": 1.5, "offset": 0.01, "ramp": 0.3},
    {"kind": "sine", "ramp": 0.0},
    {"kind": "step", "amplitude": -0.03, "start": 0.4, "rise": 0.25},
])
def test_derivative_is_exact(table):
    ref = make_reference(table)
    t = np.linspace(0.0, 6.0, 600_001)
    x, v = ref.sample(t)
    num = np.gradient(x, t)
    assert np.max(np.abs(num[1:-1] - v[1:-1])) < 1e-6 * max(1.0, np.max(np.abs(v)))
    assert np.max(np.abs(v)) > 0.0


def test_paper_cases_values():
    x, v = paper_reference(1).evaluate(0.0)
    assert x == 0.0 and v == 0.0  # the paper starts at rest at 0
    x, _ = paper_reference(1).evaluate(2.5)  # atan(sin(pi/2)) (1 - e^-1.25) / 0.7854
    assert x == pytest.approx(np.arctan(1.0) * (1 - np.exp(-1.25)) / 0.7854)
    x, _ = paper_reference(2).evaluate(0.5)
    assert x == pytest.approx(0.1 * (1 - np.exp(-1.0)))
    out = np.zeros(2)
    paper_reference(2).evaluate_into(0.5, out)
    assert out[0] == pytest.approx(x)


def test_step_is_smooth_and_reaches_the_amplitude():
    ref = make_reference({"kind": "step", "amplitude": 0.01, "start": 0.5, "rise": 0.2, "offset": 0.002})
    assert ref.evaluate(0.0) == (0.002, 0.0)
    assert ref.evaluate(1.0)[0] == pytest.approx(0.012)
    assert ref.evaluate(0.6)[1] > 0.0


def test_csv_trajectory(tmp_path):
    path = tmp_path / "ref.csv"
    t = np.linspace(0, 2, 201)
    rows = "\n".join(f"{a:.6f},{0.01 * a:.8f}" for a in t)
    path.write_text("# a ramp\nt,x1d\n" + rows + "\n")
    ref = make_reference({"kind": "csv", "path": "ref.csv"}, base_dir=tmp_path)
    x, v = ref.evaluate(1.005)
    assert x == pytest.approx(0.01005, rel=1e-6) and v == pytest.approx(0.01, rel=1e-6)
    assert ref.evaluate(5.0)[0] == pytest.approx(0.02)  # held after the end


@pytest.mark.parametrize("table, words", [
    ({"kind": "zigzag"}, ["kind", "zigzag", "case1", "csv"]),
    ({"kind": "sine", "amplitud": 0.1}, ["amplitud", "amplitude"]),
    ({"kind": "sine", "amplitude": -1.0}, ["amplitude", ">= 0"]),
    ({"kind": "step", "rise": 0.0}, ["rise", "> 0"]),
    ({"kind": "csv"}, ["path"]),
    ({"kind": "csv", "path": "/nonexistent/ref.csv"}, ["not found"]),
])
def test_bad_tables_name_the_key(table, words):
    with pytest.raises(ConfigError) as err:
        make_reference(table)
    for w in words:
        assert w in str(err.value)


def test_bad_csv_content(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("0,0\n0.1,abc\n")
    with pytest.raises(ConfigError, match="not numbers"):
        make_reference({"kind": "csv", "path": str(p)})
    p.write_text("0,0\n0,1\n")
    with pytest.raises(ConfigError, match="increasing"):
        make_reference({"kind": "csv", "path": str(p)})
