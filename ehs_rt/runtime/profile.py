"""The bus profile, chosen once at start-up (``[bus] profile``, ``--profile``), like the
sampling mode: which codecs the loop gets and what runs around it. The cycle's steps are
the same for both.

- ``dbc``: the codecs of dbc/ehs.dbc (E2E CRC and counter); nothing before the loop.
- ``canopen``: the CANopen start-up (:mod:`ehs_rt.runtime.canopen_startup`) on a bus object
  of its own, then the codecs compiled from the devices' read-back mappings, and the
  monitor of EMCYs and heartbeats read by the loop after each cycle (its ``on_cycle``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from ehs_rt.config import ConfigError
from ehs_rt.runtime.canopen_settings import bus_settings, canopen_settings
from ehs_rt.runtime.peers import dbc_profile
from ehs_rt.runtime.peers.canopen import canopen_profile
from ehs_rt.runtime.settings import DaemonSettings, valve_watchdog_s

Hook = Callable[[Any], None]


@dataclass
class BusProfile:
    """What a profile gives the loop: its codecs, its peers (the ``profile`` argument of
    :class:`~ehs_rt.runtime.loop.ControlLoop`), an after-cycle hook, a close."""

    name: str
    #: the DBC's ``Codecs``, or the CANopen profile's ``ProfileCodecs`` (the same interface)
    codecs: Any
    peers: Any = dbc_profile
    on_cycle: Hook | None = None
    close: Callable[[], None] = lambda: None
    details: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The run's figures of the profile: the CANopen monitor's events, each "node:
        cause" (an EMCY with its code's meaning, a lost heartbeat, a wrong NMT state)."""
        monitor = self.details.get("monitor")
        if monitor is None:
            return {}
        return {"canopen_events": [f"{monitor.name(role)}: {cause}"
                                   for role, cause in monitor.events]}


def profile_name(settings: DaemonSettings, override: str | None = None) -> str:
    """``[bus] profile`` of the file, or the command line's ``--profile``."""
    return bus_settings(settings.raw, override).profile


def require_canopen() -> None:
    """The ``canopen`` library is an optional extra: name it when it is missing."""
    try:
        import canopen  # noqa: F401
    except ImportError:
        raise ConfigError("the CANopen profile needs the canopen library: pip install "
                          "'ehs-rt[canopen]'") from None
    # the library logs every SDO transfer at INFO; the start-up's own log (ehs_rt.canopen)
    # names every step
    logging.getLogger("canopen").setLevel(logging.WARNING)


def make_plan(settings: DaemonSettings, base_dir: Path | None = None) -> Any:
    """The CANopen start-up's writes from the axis file's tables."""
    from ehs_rt.runtime.canopen_startup import make_plan as plan

    return plan(canopen_settings(settings.raw), status_every=settings.loop.status_every,
                watchdog_s=valve_watchdog_s(settings.raw),
                hold_pct=settings.safety.hold_setpoint, base_dir=base_dir)


def open_profile(name: str, settings: DaemonSettings, dbc_codecs: Mapping[str, Any],
                 open_bus: Callable[[], Any], base_dir: Path | None = None) -> BusProfile:
    """Start the profile ``name``: for ``canopen`` the whole start-up, on the bus object
    ``open_bus()`` returns (its own: never the loop's).

    :raises ConfigError: a bad ``[canopen]`` table, a missing library, or a start-up error
        (``StartupError``) naming the node and the cause.
    """
    if name == "dbc":
        return BusProfile("dbc", dbc_codecs)
    require_canopen()
    from ehs_rt.runtime.canopen_startup import start_canopen

    plan = make_plan(settings, base_dir)
    link = start_canopen(open_bus(), dbc_codecs, plan)
    return BusProfile("canopen", link.codecs, canopen_profile, link.monitor.on_cycle, link.close,
                      {"identity": link.identity, "monitor": link.monitor})


def planned_codecs(settings: DaemonSettings, dbc_codecs: Mapping[str, Any]) -> Mapping[str, Any]:
    """The CANopen codecs the start-up compiles when the devices read back what it wrote
    (the project's devices; the loop bench and tests use them without a start-up)."""
    require_canopen()
    from ehs_rt.runtime.canopen_startup import planned_codecs as planned

    return planned(make_plan(settings), dbc_codecs)


def chain(*hooks: Hook | None) -> Hook | None:
    """One ``on_cycle`` hook calling each given one in turn."""
    live = [h for h in hooks if h is not None]
    if not live:
        return None
    if len(live) == 1:
        return live[0]

    def both(loop: Any) -> None:
        for h in live:
            h(loop)
    return both
