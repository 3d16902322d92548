"""The loop's peers on the bus, one object per node it talks to (in the shape of
python-can's listeners and canopen's per-node objects): :class:`SensorInputs` (LVDT and
pressure transducers), :class:`ValveLink` (the valve driver), :class:`Telemetry` (any
monitor: status, estimates, heartbeat), :class:`SupervisorInputs` (EStop, Setpoint) and the
:class:`SyncProducer`. Each owns its codecs and signal indices and registers a handler per
frame id it consumes in the loop's :class:`~ehs_rt.runtime.bus_port.FrameTable`.

A *profile* builds the set of peers from a :class:`PeerContext`; it is chosen once at
start-up, like the sampling mode. :func:`dbc_profile` is the DBC's (``dbc/ehs.dbc``);
another bus contract (e.g. a CANopen device profile) is another function of the same
signature whose peers have the same methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from ehs_rt.can.codec import Codecs
from ehs_rt.can.validator import FrameValidator
from ehs_rt.runtime.bus_port import BusPort, FrameTable
from ehs_rt.runtime.events import StallTable
from ehs_rt.runtime.peers.sensors import SENSOR_NEEDS, SensorInputs, SensorValidate
from ehs_rt.runtime.peers.supervisor_inputs import (SUPERVISOR_NEEDS, SetpointSink,
                                                    SupervisorInputs)
from ehs_rt.runtime.peers.sync import SYNC_NEEDS, SyncProducer
from ehs_rt.runtime.peers.telemetry import TELEMETRY_NEEDS, Telemetry
from ehs_rt.runtime.peers.valve import VALVE_NEEDS, ValveLink
from ehs_rt.runtime.reference_source import ControlTime
from ehs_rt.runtime.samples import SampleCycles
from ehs_rt.runtime.settings import DaemonSettings
from ehs_rt.runtime.stats import LoopStats
from ehs_rt.runtime.supervisor import Supervisor

if TYPE_CHECKING:
    from ehs_rt.runtime.contracts import Controller

__all__ = ["CODEC_NEEDS", "PeerContext", "Peers", "Profile", "SensorInputs",
           "SupervisorInputs", "SyncProducer", "Telemetry", "ValveLink", "dbc_profile"]

#: messages and signals the DBC profile's peers bind; the daemon checks a DBC for them at
#: start-up (``load_codecs(path, CODEC_NEEDS)``)
CODEC_NEEDS: dict[str, tuple[str, ...]] = {**SYNC_NEEDS, **SENSOR_NEEDS, **VALVE_NEEDS,
                                           **TELEMETRY_NEEDS, **SUPERVISOR_NEEDS}


@dataclass(frozen=True)
class PeerContext:
    """What a profile builds its peers from (all of it set up by the loop)."""

    codecs: Codecs
    port: BusPort
    validator: FrameValidator
    sv: Supervisor
    ctrl: Controller
    stats: LoopStats
    settings: DaemonSettings
    now: Callable[[], int]
    x3_per_pa: float               #: the nominal model's A / m
    cycles: SampleCycles           #: shared with the sampling strategy
    sensor_validate: SensorValidate  #: the sampling strategy's rule for a sensor frame
    setpoints: SetpointSink        #: the reference source
    stalls: StallTable
    time: ControlTime              #: the loop's control time


@dataclass(frozen=True)
class Peers:
    """The nodes the loop talks to."""

    sync: SyncProducer
    sensors: SensorInputs
    valve: ValveLink
    telemetry: Telemetry
    inputs: SupervisorInputs

    def register(self, table: FrameTable) -> None:
        """Every consumed frame id -> its peer's handler."""
        self.sensors.register(table)
        self.valve.register(table)
        self.inputs.register(table)

    def warm_up(self) -> None:
        """One pack of every frame the loop sends."""
        self.sync.warm_up()
        self.valve.warm_up()
        self.telemetry.warm_up()


#: a bus contract: builds the peers from the loop's context
Profile = Callable[[PeerContext], Peers]


def dbc_profile(ctx: PeerContext) -> Peers:
    """The peers of ``dbc/ehs.dbc`` (E2E CRC + counter on every 8-byte frame)."""
    lp = ctx.settings.loop
    return Peers(
        sync=SyncProducer(ctx.codecs, ctx.port, ctx.now),
        sensors=SensorInputs(ctx.codecs, ctx.x3_per_pa, ctx.cycles, ctx.sensor_validate),
        valve=ValveLink(ctx.codecs, ctx.port, ctx.validator, ctx.sv, ctx.now,
                        ctx.settings.safety.hold_setpoint, ctx.stalls, ctx.time),
        telemetry=Telemetry(ctx.codecs, ctx.port, ctx.sv, ctx.ctrl, ctx.stats,
                            lp.status_every, lp.period_s * lp.time_scale),
        inputs=SupervisorInputs(ctx.codecs, ctx.validator, ctx.sv, ctx.setpoints),
    )
