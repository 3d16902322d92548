"""The plant of the paper (eq. 1-6, Table 1) behind its servo valve: parameters, model
functions, spool dynamics, integrator.

Pure: no I/O, no clock, no CAN. Units are SI throughout (m, m/s, Pa, N, V, s).
"""

from ehs_rt.physics.params import DisturbanceParams, PlantParams, pack_params
from ehs_rt.physics.model import f1, f2, f3, s, chamber_pressures, load_pressure, x3_from_pressures
from ehs_rt.physics.valve import ValveParams, pack_valve
from ehs_rt.physics.plant import Plant

__all__ = [
    "DisturbanceParams",
    "PlantParams",
    "ValveParams",
    "pack_params",
    "pack_valve",
    "f1",
    "f2",
    "f3",
    "s",
    "chamber_pressures",
    "load_pressure",
    "x3_from_pressures",
    "Plant",
]
