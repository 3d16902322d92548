"""Offline closed-loop simulation (physics + control, no CAN): the paper's two cases,
any controller, any rate, bus latency, metrics and plots. The axis it simulates is an
:class:`ehs_rt.axis.config.AxisConfig`."""

from ehs_rt.physics.sensor import SensorParams
from ehs_rt.sim.run import SimBackend, SimResult, simulate
from ehs_rt.sim.tracking import DEFAULT_DURATION, Tracking

__all__ = ["DEFAULT_DURATION", "SensorParams", "SimBackend", "SimResult", "Tracking",
           "simulate"]
