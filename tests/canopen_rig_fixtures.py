"""Shared set-up of the CANopen tests: the emulated rig on a private virtual channel."""

from __future__ import annotations

import itertools
import os
from typing import Any

import can

from firmware_sim.canopen_rig import CanopenRig
from firmware_sim.emulator import Emulator

_n = itertools.count()


def channel() -> str:
    return f"ehs-canopen-test-{os.getpid()}-{next(_n)}"


def rig_on(ch: str, mode: str = "lockstep", **emu_kw: Any) -> CanopenRig:
    """The rig serving ``ch`` in its own thread, powered on (boot-ups sent)."""
    bus = can.Bus(interface="virtual", channel=ch)
    rig = CanopenRig(bus, lambda b: Emulator(b, mode=mode, period=1e-3, **emu_kw))
    rig.start()
    rig.boot()
    return rig


def close(rig: CanopenRig) -> None:
    rig.power_off()
    rig.bus.shutdown()
