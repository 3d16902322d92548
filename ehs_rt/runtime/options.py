"""What a run on a CAN bus is asked to do, as the command line gave it: typed options the
CLI layer builds (library code never sees an argparse Namespace)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ehs_rt.can.bus import BusOptions
from ehs_rt.timing.rt import RtOptions

__all__ = ["BusRunOptions", "DaemonOptions"]


@dataclass(frozen=True)
class BusRunOptions:
    """A loop on a CAN bus: which bus, the loop thread's RT settings, the axis file, a
    rate that overrides its ``[loop] rate_hz``, the DBC (None: the shipped one)."""

    bus: BusOptions = field(default_factory=BusOptions)
    rt: RtOptions = field(default_factory=RtOptions)
    config: str | None = None
    rate: float | None = None
    dbc: str | None = None


@dataclass(frozen=True)
class DaemonOptions(BusRunOptions):
    """``ehs-rt run``: also the controller, the base gains, the time scale, how long, and
    the outputs (each None: not written)."""

    controller: str = "cfvftc-adc"
    gains: str = "default"
    time_scale: float | None = None
    duration: float | None = None   #: [s] of control time; None: until stopped
    json: str | None = None
    record: str | None = None
    candump: str | None = None
    run_marker: str | None = None
    profile: str | None = None      #: the bus profile; None: the file's [bus] profile
