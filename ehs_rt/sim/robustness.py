"""The robustness grid the shipped design is held to (docs/control.md, "Sensor noise"):
the true plant moved one way at a time around the default axis, then all at once (slow
and fast), while the controller's nominal model stays at the defaults; and true spools
faster than the nominal 150 Hz one. One definition for the tests (tests/test_sim_valve.py,
tests/test_sensor_design.py) and the design search (tools/design_search.py)."""

from __future__ import annotations

from typing import Any

from ehs_rt.physics.params import DisturbanceParams, PlantParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim.batch import Corner

#: name -> the true plant's changes: ``plant``, ``valve``, ``disturbance`` (keyword
#: arguments of PlantParams, ValveParams, DisturbanceParams) and ``latency`` [s] (absent:
#: the nominal latency)
GRID: dict[str, dict[str, Any]] = {
    "spool 105 Hz": {"valve": {"natural_frequency_hz": 105.0}},
    "spool 195 Hz": {"valve": {"natural_frequency_hz": 195.0}},
    "zeta 0.5": {"valve": {"damping": 0.5}},
    "zeta 0.9": {"valve": {"damping": 0.9}},
    "latency 0.2 ms": {"latency": 0.2e-3},
    "latency 0.8 ms": {"latency": 0.8e-3},
    "mass +20 %": {"plant": {"m": 48.0}},
    "leakage x3": {"plant": {"Ct": 21e-12}},
    "d1 x2": {"disturbance": {"d1_amplitude": 400.0}},
    "all, slow": {"valve": {"natural_frequency_hz": 105.0, "damping": 0.5}, "latency": 0.8e-3,
                  "plant": {"m": 48.0, "Ct": 21e-12}, "disturbance": {"d1_amplitude": 400.0}},
    "all, fast": {"valve": {"natural_frequency_hz": 195.0, "damping": 0.9}, "latency": 0.2e-3,
                  "plant": {"m": 48.0, "Ct": 21e-12}, "disturbance": {"d1_amplitude": 400.0}},
}
#: true spools faster than the nominal 150 Hz one [Hz]
FASTER_HZ = (210.0, 250.0, 300.0, 1000.0, 5000.0)


def grid_corner(name: str, latency: float) -> Corner:
    """The batched simulation's corner of ``GRID[name]`` at the nominal ``latency`` [s]."""
    spec = GRID[name]
    return Corner(name, PlantParams(**spec.get("plant", {})),
                  ValveParams(**spec.get("valve", {})), spec.get("latency", latency),
                  DisturbanceParams(**spec.get("disturbance", {})))


def faster_corner(hz: float, latency: float) -> Corner:
    """A true spool of ``hz`` [Hz] on the default plant at ``latency`` [s]."""
    return Corner(f"spool {hz:g} Hz", PlantParams(), ValveParams(natural_frequency_hz=hz),
                  latency)
