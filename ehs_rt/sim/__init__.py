"""Offline closed-loop simulation (physics + control, no CAN): the paper's two cases,
any controller, any rate, bus latency, metrics and plots. The axis it simulates is an
:class:`ehs_rt.axis.config.AxisConfig`."""

from ehs_rt.sim.run import DEFAULT_DURATION, SimResult, simulate

__all__ = ["DEFAULT_DURATION", "SimResult", "simulate"]
