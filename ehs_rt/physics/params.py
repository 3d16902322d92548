"""Plant parameters (Table 1) and the lumped disturbances of section 4.

``PlantParams`` is used twice: as ``[plant]`` (the true plant the simulator and the
emulator integrate) and as ``[model]`` (the nominal parameters the controller believes).
Numba kernels take the parameters packed into a float64 array of shape ``(n_axes, NP)``
with the column indices below (:func:`pack_params`).
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, fields

import numpy as np

from ehs_rt.config import ConfigError, param, validate

# Column indices into the packed parameter array (n_axes, NP).
P_M, P_A, P_B, P_VT, P_BETA, P_PS, P_PR, P_KT, P_CT, P_UMAX = range(10)
NP = 10


@dataclass(frozen=True)
class PlantParams:
    """Hydraulic axis parameters, Table 1 of the paper (defaults) in SI units."""

    m: float = param(40.0, "kg", gt=0, doc="moving mass")
    A: float = param(2e-4, "m^2", gt=0, doc="piston area (symmetric cylinder)")
    B: float = param(80.0, "N s/m", ge=0, doc="viscous friction")
    Vt: float = param(2e-3, "m^3", gt=0, doc="total chamber volume")
    beta_e: float = param(200e6, "Pa", gt=0, doc="effective bulk modulus")
    Ps: float = param(7e6, "Pa", gt=0, doc="supply pressure")
    Pr: float = param(0.0, "Pa", ge=0, doc="return pressure")
    kt: float = param(9.25e-8, "m^4/(s V N^0.5)", gt=0, doc="total flow gain kq kv")
    Ct: float = param(7e-12, "m^5/(N s)", ge=0, doc="internal leakage coefficient")
    u_max: float = param(10.0, "V", gt=0, doc="valve input limit (G761 signal-conditioned)")

    def __post_init__(self) -> None:
        validate(self, "plant")
        if self.Pr >= self.Ps:
            raise ConfigError(
                f"[plant] Pr = {self.Pr!r} must be below Ps = {self.Ps!r} (return < supply pressure)"
            )

    @property
    def theta1(self) -> float:
        """4 beta_e A^2 / (m Vt) in 1/s^2 (eq. 6; 400 for Table 1)."""
        return 4.0 * self.beta_e * self.A**2 / (self.m * self.Vt)

    @property
    def leakage_gain(self) -> float:
        """Delta2 = Ct P_L enters as d2 = -(4 beta_e Ct / Vt) x3, in 1/s (2.8 for Table 1)."""
        return 4.0 * self.beta_e * self.Ct / self.Vt


@dataclass(frozen=True)
class DisturbanceParams:
    """Lumped matched disturbance Delta1 = d1_amplitude sin(d1_frequency t) (section 4).

    The mismatched disturbance Delta2 = Ct P_L is the plant's internal leakage.
    """

    d1_amplitude: float = param(200.0, "N", ge=0)
    d1_frequency: float = param(2.0, "rad/s", ge=0)

    def __post_init__(self) -> None:
        validate(self, "disturbance")


assert len(fields(PlantParams)) == NP


def pack_params(params: PlantParams | list[PlantParams], n_axes: int = 1) -> np.ndarray:
    """Pack parameters into a C-contiguous float64 array ``(n_axes, NP)`` for the kernels.

    A single ``PlantParams`` is repeated on every axis; a list gives one row per axis.
    """
    if isinstance(params, PlantParams):
        rows = [astuple(params)] * n_axes
    else:
        rows = [astuple(p) for p in params]
    return np.ascontiguousarray(np.array(rows, dtype=np.float64))


def pack_disturbance(dist: DisturbanceParams | list[DisturbanceParams], n_axes: int = 1) -> np.ndarray:
    """Pack disturbances into ``(n_axes, 2)``: amplitude [N], frequency [rad/s]."""
    if isinstance(dist, DisturbanceParams):
        rows = [astuple(dist)] * n_axes
    else:
        rows = [astuple(d) for d in dist]
    return np.ascontiguousarray(np.array(rows, dtype=np.float64))
