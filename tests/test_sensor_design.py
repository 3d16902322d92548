"""The shipped controller on the real sensor (issue 19): the default design at the default
sensor (0.5 um + 10 kPa RMS, the DBC's LSBs) tracks and keeps the valve command quiet, on
the nominal axis, other sensors, the robustness grid and faster true valves; and
``design_gains`` (the shipped defaults, tune's start) stays smooth over spool +-10 %,
latency +-20 %, mass +20 %, leakage x3 around the nominal it was derived from, for the
default axis, examples/rig.toml's rig and issue 22's rig.

Figures: ``ehs-rt sim --case C --latency-us 400 [--white-noise-um S --pressure-noise-kpa P]``
(docs/control.md, "Sensor noise"). The grids run as batches (``ehs_rt.sim.batch``: each
axis is exactly what ``ehs-rt sim`` computes for it)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.control.gains import SPOOL_DESIGNS, design_gains, sensor_noise_m
from ehs_rt.physics import DisturbanceParams, PlantParams
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim import simulate
from ehs_rt.sim.batch import BatchSim, Corner
from ehs_rt.sim.robustness import FASTER_HZ, GRID, faster_corner, grid_corner
from ehs_rt.sim.tracking import Tracking

LATENCY = 0.4e-3
DEFAULT = SensorParams()


def _sim(case, sensors=None, config=None, latency=LATENCY):
    return simulate("cfvftc-adc", case=case, latency=latency, config=config,
                    sensors=sensors).metrics


def _late_saturation_free(m):
    return m["saturated_fraction"] == 0.0


@pytest.fixture(scope="module")
def nominal():
    return {case: _sim(case) for case in (1, 2)}


@pytest.mark.parametrize("case, limit", [(1, 4.0e-6), (2, 4.5e-6)])
def test_default_sensor_tracks_and_the_command_is_quiet(nominal, case, limit):
    m = nominal[case]
    assert m["rms"] <= limit, m["rms"]
    assert m["du_rms_after_1s"] <= 0.06, m["du_rms_after_1s"]
    assert m["saturated_fraction"] == 0.0


@pytest.mark.parametrize("sigma_um, limits, du_max", [
    (0.5, (4.0e-6, 4.4e-6), 0.05), (1.0, (5.0e-6, 5.5e-6), 0.10), (0.0, (3.8e-6, 4.2e-6), 0.01)])
def test_position_noise_alone(sigma_um, limits, du_max):
    """``--white-noise-um S --pressure-noise-kpa 0``: the default design on other sensors."""
    s = DEFAULT.replace(position_noise_m=sigma_um * 1e-6, pressure_noise_pa=0.0)
    for case, limit in zip((1, 2), limits):
        m = _sim(case, s)
        assert m["rms"] <= limit, (case, m["rms"])
        assert m["du_rms_after_1s"] <= du_max, (case, m["du_rms_after_1s"])
        assert m["saturated_fraction"] == 0.0


def _batch(corners, case, sensors, gains=None):
    """``gains`` (None: the default design; nominal model and valve at the defaults) on
    ``corners``."""
    g = axis_config({}).gains if gains is None else gains
    batch = BatchSim("cfvftc-adc", PlantParams(), ValveParams(),
                     [Corner("nominal", PlantParams(), ValveParams(), LATENCY)] + corners,
                     Tracking(case=case, sensors=sensors))
    return batch.run([g])


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_robust_over_the_grid_on_the_real_sensor(case):
    """Every corner smooth (du <= 0.07 V, no saturation after 0.5 s), RMS <= 2.5x the
    nominal's, at the default sensor (measured: at most 0.052 V, 2.29x / 2.24x)."""
    _check_grid(case, DEFAULT, du_max=0.07, ratio=2.5)


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_smooth_over_the_grid_with_1_um_of_position_noise(case):
    """With 1 um RMS of position noise (and the default 10 kPa): every corner smooth at the
    1 um line's 0.10 V (the nominal itself has 0.077 V there), within 2.7x of nominal."""
    _check_grid(case, DEFAULT.replace(position_noise_m=1e-6), du_max=0.10, ratio=2.7)


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_a_1_um_sensors_own_design_is_within_2_5x_over_the_grid(case):
    """A 1 um sensor's own design (``[sensors] position_noise_m = 1e-6``: design_gains picks
    SPOOL_DESIGNS[1e-6], tools/design_search.py's): every corner smooth at the 1 um line's
    0.10 V and within 2.5x of nominal (the default design reaches 2.51x / 2.65x there)."""
    own = axis_config({"sensors": {"position_noise_m": 1e-6}}).gains
    _check_grid(case, DEFAULT.replace(position_noise_m=1e-6), du_max=0.10, ratio=2.5, gains=own)


def _check_grid(case, sensors, du_max, ratio, gains=None):
    corners = [grid_corner(n, LATENCY) for n in GRID]
    r = _batch(corners, case, sensors, gains)
    for j, name in enumerate(["nominal"] + list(GRID)):
        assert r.completed[0, j] and r.finite[0, j], name
        assert r.saturated_after[0, j] == 0.0, name
        assert r.du_rms_after_1s[0, j] <= du_max, (name, r.du_rms_after_1s[0, j])
        assert r.rms[0, j] <= ratio * r.rms[0, 0], (name, r.rms[0, j], r.rms[0, 0])


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_a_faster_true_valve_never_hurts(case):
    """``[model]`` at the default 150 Hz, true spool 210 Hz to 5 kHz, default sensor:
    smooth, RMS <= 1.5x the default axis's."""
    faster = [faster_corner(hz, LATENCY) for hz in FASTER_HZ]
    r = _batch(faster, case, DEFAULT)
    for j, name in enumerate(["nominal"] + [c.name for c in faster]):
        assert r.completed[0, j] and r.saturated_after[0, j] == 0.0, name
        assert r.du_rms_after_1s[0, j] <= 0.07, (name, r.du_rms_after_1s[0, j])
        assert r.rms[0, j] <= 1.5 * r.rms[0, 0], (name, r.rms[0, j], r.rms[0, 0])


#: (true plant = the nominal the design is derived from, its valve, its latency, disturbance):
#: the default axis, examples/rig.toml's rig, issue 22's rig
AXES = {
    "default axis": (PlantParams(), ValveParams(), 0.4e-3, DisturbanceParams()),
    "examples/rig.toml": (PlantParams(m=46.0, Ct=2.03e-11, kt=8.7875e-08),
                          ValveParams(natural_frequency_hz=170.0, damping=0.65), 0.5e-3,
                          DisturbanceParams()),
    "issue 22's rig": (PlantParams(m=52.0, B=150.0, beta_e=1.5e8, Ct=1.5e-11, kt=9.2e-8),
                       ValveParams(natural_frequency_hz=125.0, damping=0.55), 0.6e-3,
                       DisturbanceParams(d1_amplitude=300.0, d1_frequency=2.5)),
}


def _around(plant, valve, latency, dist):
    """The nominal, then every vertex of spool x0.9/x1.1, latency x0.8/x1.2, mass x1/x1.2,
    leakage x1/x3."""
    out = [Corner("nominal", plant, valve, latency, dist)]
    for fs, fl, fm, fc in itertools.product((0.9, 1.1), (0.8, 1.2), (1.0, 1.2), (1.0, 3.0)):
        out.append(Corner(f"spool x{fs} latency x{fl} mass x{fm} leakage x{fc}",
                          dataclasses.replace(plant, m=plant.m * fm, Ct=plant.Ct * fc),
                          dataclasses.replace(valve, natural_frequency_hz=valve.natural_frequency_hz * fs),
                          latency * fl, dist))
    return out


def _on_its_set(axis: str, case: int, sensors: SensorParams):
    """design_gains of ``axis``'s nominal (valve, latency) and ``sensors`` on the nominal and
    every vertex of its +-10 % set: (corners, BatchResult)."""
    plant, valve, latency, dist = AXES[axis]
    corners = _around(plant, valve, latency, dist)
    r = BatchSim("cfvftc-adc", plant, valve, corners, Tracking(case=case, sensors=sensors)).run(
        [design_gains(valve, latency, sensors)])
    return corners, r


def _assert_smooth(axis: str, corners, r, du_max: float) -> None:
    """Every corner ran to the end, finite, no saturation after 0.5 s, du <= ``du_max`` [V]."""
    for j, c in enumerate(corners):
        assert r.completed[0, j] and r.finite[0, j], (axis, c.name)
        assert r.saturated_after[0, j] == 0.0, (axis, c.name)
        assert r.du_rms_after_1s[0, j] <= du_max, (axis, c.name, r.du_rms_after_1s[0, j])


_RIG22_NOISY = pytest.mark.xfail(
    strict=True, reason="issue 22's rig (beta_e 1.5e8, m 52 kg: 0.57x the default's flow gain "
                        "per volt) turns the default sensor into up to 0.097 V of command noise "
                        "over its set: smooth (no limit cycle, no saturation) but over 0.07 V")


@pytest.mark.slow
@pytest.mark.parametrize("axis", [a if a != "issue 22's rig" else
                                  pytest.param(a, marks=_RIG22_NOISY) for a in AXES])
@pytest.mark.parametrize("case", [1, 2])
def test_design_gains_survive_their_uncertainty_set(axis, case):
    """Issue 22 item 3: design_gains of a nominal (valve, latency, the default sensor) is
    smooth on every vertex of the +-10 % set around it (du <= 0.07 V, no saturation after
    0.5 s, ran to the end)."""
    _assert_smooth(axis, *_on_its_set(axis, case, DEFAULT), 0.07)


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_design_gains_of_issue_22s_rig_do_not_limit_cycle(case):
    """What holds on issue 22's rig: every vertex of its +-10 % set runs to the end without
    saturating, command noise at most 0.10 V (measured: up to 0.097 V)."""
    _, r = _on_its_set("issue 22's rig", case, DEFAULT)
    assert np.all(r.completed[0]) and np.all(r.saturated_after[0] == 0.0)
    assert np.nanmax(r.du_rms_after_1s[0]) <= 0.10, np.nanmax(r.du_rms_after_1s[0])


#: a sensor without white noise (the paper's signal and the DBC's LSBs): the quietest
#: design (SPOOL_DESIGNS' first row) and the corners' limit of tune for such a sensor
QUIET = DEFAULT.replace(position_noise_m=0.0, pressure_noise_pa=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("axis", list(AXES))
@pytest.mark.parametrize("case", [1, 2])
def test_design_gains_of_a_quiet_sensor_survive_their_uncertainty_set(axis, case):
    """Issue 22 item 3 on a sensor without white noise: the quiet design is smooth on every
    vertex of the +-10 % set (du <= 0.02 V, no saturation, ran to the end) and tracks
    (<= 1e-5 m everywhere). Its k4 is the default design's: the search's 1246 /s put
    issue 22's rig (125 Hz, zeta 0.55, 0.6 ms) into a 4.5 V limit cycle on its nominal
    model, 1.74e-4 m (measured: the quiet design with each of its keys from the default
    design in turn, only k4 cures it; on the default valve it costs nothing: 3.11e-6 ->
    3.12e-6 m nominal)."""
    corners, r = _on_its_set(axis, case, QUIET)
    _assert_smooth(axis, corners, r, 0.02)
    assert np.nanmax(r.rms[0]) <= 1e-5, (axis, np.nanmax(r.rms[0]))


def test_the_design_follows_the_sensor():
    """A quieter sensor gets its own design (a faster loop: it tracks better on that sensor
    than the default design does, at no more command noise than the default design's on the
    default sensor); between two searched designs the gains are interpolated; a noisier
    sensor than the noisiest searched gets that design."""
    quiet_sensor = DEFAULT.replace(position_noise_m=2.5e-7)
    base = design_gains(ValveParams(), LATENCY, DEFAULT)
    quiet = design_gains(ValveParams(), LATENCY, quiet_sensor)
    between = design_gains(ValveParams(), LATENCY, DEFAULT.replace(position_noise_m=3.5e-7))
    assert quiet.k1 > between.k1 > base.k1 and quiet.k4 >= between.k4 >= base.k4
    noisiest = design_gains(ValveParams(), LATENCY, DEFAULT.replace(position_noise_m=1e-6))
    assert design_gains(ValveParams(), LATENCY, DEFAULT.replace(position_noise_m=2e-6)) == noisiest
    for g, key in ((base, 5e-7), (quiet, 2.5e-7), (noisiest, 1e-6)):  # a searched noise: exactly
        d = SPOOL_DESIGNS[key]
        assert (g.k1, g.k4, g.lookahead) == (d["k1"], d["k4"],
                                             LATENCY + d["lookahead_lag"] / d["tau3"]), key
    assert base.latency == quiet.latency == LATENCY  # the bus's; the lag is the horizon's
    assert axis_config({}).gains == base
    assert axis_config({"sensors": {"position_noise_m": 2.5e-7}}).gains == quiet
    assert sensor_noise_m(DEFAULT) > sensor_noise_m(DEFAULT.replace(pressure_noise_pa=0.0))
    own = _sim(1, quiet_sensor, axis_config({"sensors": {"position_noise_m": 2.5e-7}}))
    shipped = _sim(1, quiet_sensor)
    assert own["rms"] < 0.95 * shipped["rms"], (own["rms"], shipped["rms"])
    assert own["du_rms_after_1s"] <= 0.05


@pytest.mark.parametrize("case", [1, 2])
def test_the_ideal_valve_paper_design_still_beats_the_paper(case):
    """The paper's setup (examples/paper.toml: its static valve, its noise alone) at 0.4 ms."""
    cfg = axis_config({"valve": {"spool_model": "ideal"},
                       "sensors": {"position_noise_m": 0.0, "pressure_noise_pa": 0.0,
                                   "position_lsb_m": 0.0, "pressure_lsb_pa": 0.0}})
    m = _sim(case, config=cfg)
    assert m["rms"] <= {1: 4.315e-6, 2: 8.065e-6}[case], m["rms"]
    assert m["du_rms_after_1s"] <= 0.05
    assert np.isfinite(m["rms"])
