"""Offline closed-loop simulation (physics + control, no CAN): the paper's two cases,
any controller, any rate, bus latency, metrics and plots."""

from ehs_rt.sim.config import AXIS_TABLES, AxisConfig, axis_config, load_axis_config
from ehs_rt.sim.run import DEFAULT_DURATION, SimResult, simulate

__all__ = ["AXIS_TABLES", "AxisConfig", "axis_config", "load_axis_config", "DEFAULT_DURATION",
           "SimResult", "simulate"]
