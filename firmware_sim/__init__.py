"""firmware_sim: the rig on the CAN bus (LVDT node, pressure node, G761 valve-driver node and
the hydraulic physics between them), for the lab (``ehs-plant``) and for tests and the demo
(in-process on python-can's ``virtual`` bus).

Example::

    import can
    from firmware_sim import Emulator, EmulatorConfig, parse_fault
    bus = can.Bus(interface="virtual", channel="rig")
    emu = Emulator(bus, mode="lockstep", period=1e-3, faults=[parse_fault("lvdt:drop=0.1")])
    emu.start()          # own thread; or emu.handle(msg, now) per frame from a test
    ...
    emu.stop()
    print(emu.plant.x, emu.valve.state, emu.stats.as_dict())
"""

from firmware_sim.config import EmulatorConfig, SensorConfig, ValveConfig, load_emulator_config
from firmware_sim.dsm import DeviceState, FaultCode
from firmware_sim.emulator import TRACE_COLUMNS, Emulator
from firmware_sim.faults import Fault, FaultSyntaxError, parse_fault

__all__ = [
    "Emulator",
    "EmulatorConfig",
    "SensorConfig",
    "ValveConfig",
    "load_emulator_config",
    "DeviceState",
    "FaultCode",
    "TRACE_COLUMNS",
    "Fault",
    "FaultSyntaxError",
    "parse_fault",
]
