"""``ehs-rt bench loop``: the cycle's own work, without waiting for a bus partner.

One cycle of the daemon's loop (:class:`ehs_rt.runtime.loop.ControlLoop`) in ACTIVE:
drain, SYNC send, receive and validate-decode LVDT + Pressure, supervisor, one step of the
controller, Valve_Command encode + send, recorder row, statistics. The sensor answers are
queued on the virtual bus before each cycle, so the receive never waits: what is measured
is the work. Two ways:

- back to back: each cycle starts as soon as the previous one ended (warm caches);
- after a wake: each cycle starts at an absolute deadline 1 ms after the previous one,
  as in the real loop (code right after a wake-up runs slower: cold caches, a CPU that
  clocked down).

Figures: ``cycle`` = wake-up to end of the cycle's work, ``compute`` = samples in to
command sent (supervisor + step + encode + send), ``s2c`` = SYNC sent to command sent,
in us (median, p99, max).

``--profile canopen``: the CANopen profile's codecs (SYNC per CiA 301, the PDOs of the
project's devices as the start-up compiles them) instead of the DBC's; the answers are
the two sensor TPDOs.

examples:
  ehs-rt bench loop
  ehs-rt bench loop --cycles 20000 --json loop.json
  ehs-rt bench loop --controller pid
  ehs-rt bench loop --profile canopen
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HELP = "the loop's cycle work (rx-decode-step-encode-tx), back to back and after a wake"


def measure(n_cycles: int = 5000, controller: str = "cfvftc-adc", clock: Any = None,
            profile: str = "dbc") -> dict[str, Any]:
    """Run ``n_cycles`` ACTIVE cycles back to back and ``n_cycles`` after a wake; returns
    ``{"back_to_back": {...}, "after_wake": {...}}`` with median/p99/max per series.

    :param clock: the loop's :class:`ehs_rt.timing.clock.Clock` (None: the real one; a
        test passes one whose wake-ups come late)."""
    import numpy as np

    from ehs_rt.can import load_codecs
    from ehs_rt.config import ConfigError
    from ehs_rt.harness.responder import ScriptedRig
    from ehs_rt.runtime.supervisor import State

    if n_cycles < 100:
        raise ConfigError(f"--cycles {n_cycles} is invalid; valid: >= 100")
    config = {"loop": {"stats_interval_s": 0},
              "safety": {"ready_cycles": 5, "require_valve_status": False,
                         "max_missing": 1000, "overrun_budget": 10**6}}
    codecs = answers = peers = None
    if profile == "canopen":
        from ehs_rt.runtime.peers.canopen import canopen_profile
        from ehs_rt.runtime.profile import planned_codecs
        from ehs_rt.runtime.settings import settings_from_dict

        codecs = planned_codecs(settings_from_dict(config), load_codecs())
        answers = _Answers(planned_codecs(settings_from_dict(config), load_codecs()))
        peers = canopen_profile
    rig = ScriptedRig(config, controller=controller, start_nodes=False, clock=clock,
                      codecs=codecs, peers=peers)
    loop, node_bus = rig.loop, rig.node_bus
    monotonic_ns = loop.clock.monotonic_ns
    loop.port.bus = _PrimedBus(loop.port.bus, answers or _Answers(load_codecs()))
    out: dict[str, Any] = {"controller": controller, "cycles": n_cycles, "profile": profile}
    try:
        loop.configure()
        k = 0

        def one(k: int, deadline: int) -> None:
            loop.cycle(k, deadline)
            while node_bus.recv(0.0) is not None:  # the other end's queue, outside timing
                pass

        # INIT -> READY -> ACTIVE with answered cycles
        while loop.sv.state != State.ACTIVE and k < 1000:
            one(k, monotonic_ns())
            k += 1
        if loop.sv.state != State.ACTIVE:
            raise RuntimeError(f"loop did not reach ACTIVE ({loop.sv.state.name})")
        rows: dict[str, tuple[int, int]] = {}
        for mode, spacing_ns in (("back_to_back", 0), ("after_wake", 1_000_000)):
            loop.restart_stats()
            late_before = loop.sampling.late_frames
            first_row = loop.cycles
            t = monotonic_ns()
            for _ in range(n_cycles):
                # after a wake: 1 ms after the previous deadline, but never already a period
                # past (a stalled machine): the loop would run that cycle as a later one,
                # and the answers queued here are for cycle k
                t = (monotonic_ns() if spacing_ns == 0
                     else max(t + spacing_ns, monotonic_ns() - spacing_ns // 2))
                one(k, t)
                k += 1
            st = loop.stats
            res: dict[str, Any] = {}
            for name in ("cycle_us", "compute_us", "s2c_us", "rx_wait_us", "wake_late_us"):
                h = st.hist[name]
                p50, p99 = h.percentiles((50.0, 99.0))
                res[name] = {"median": p50, "p99": p99, "max": h.max}
            res["overruns"] = st.overruns
            res["late_frames"] = int(loop.sampling.late_frames - late_before)
            rows[mode] = (first_row, loop.cycles)
            out[mode] = res
        out["state"] = loop.sv.state.name
        out["mean_abs_u"] = float(np.abs(loop.ctrl.u).mean())
    finally:
        data = rig.close()
    for mode, (a, b) in rows.items():
        # cycles without both samples of their own SYNC (the answers are queued at SYNC:
        # any is a loop that did not take what was there)
        both = (data["have_y"][a:b] != 0) & (data["have_p"][a:b] != 0)
        out[mode]["missing_samples"] = int(np.sum(~both))
    return out


class _PrimedBus:
    """The loop's bus; the answers to SYNC(k) enter its receive queue the moment SYNC is
    sent (python-can's virtual bus keeps one ``queue`` per bus object). They are chosen by
    the counter SYNC carries, so a cycle the loop runs as a later one (a wake-up a period
    late on a stalled machine) still gets its own answers."""

    def __init__(self, bus: Any, answers: "_Answers") -> None:
        self.bus = bus
        self.answers = answers

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        if msg.arbitration_id == 0x080:
            put = self.bus.queue.put
            # a CiA 301 SYNC without a counter (DLC 0) is answered by the same TPDOs
            for m in self.answers.by_counter[msg.data[0] if msg.data else 0]:
                put(m)

    def recv(self, timeout: float | None = None) -> Any:
        return self.bus.recv(timeout)


class _Answers:
    """LVDT(k) and Pressure(k) as the sensor nodes would send them, packed once for every
    counter value (outside timing): ``by_counter[k & 0xFF]``."""

    def __init__(self, codecs: Any) -> None:
        import can

        self._can = can
        self.lvdt, self.pres = codecs["LVDT_Position"], codecs["Pressure"]
        self.lvdt.values[self.lvdt.index("Position")] = 1e-3
        v = self.pres.values
        v[self.pres.index("P_A")], v[self.pres.index("P_B")] = 3.6e6, 3.4e6
        v[self.pres.index("P_S")] = 7e6
        self.by_counter = [self.frames(c) for c in range(256)]

    def frames(self, k: int) -> list[Any]:
        out = []
        for c in (self.lvdt, self.pres):
            c.pack(k & 0xFF)
            out.append(self._can.Message(arbitration_id=c.frame_id, is_extended_id=False,
                                         data=bytes(c.data), timestamp=0.0))
        return out


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench loop``'s flags; the defaults are theirs)."""

    cycles: int = 5000
    controller: str = "cfvftc-adc"
    json: str | None = None
    profile: str = "dbc"          #: the bus profile whose codecs and peers the loop runs


def run(opts: Options) -> int:
    res = measure(opts.cycles, opts.controller, profile=opts.profile)
    print(f"ehs-rt bench loop: {res['controller']}, {res['cycles']} ACTIVE cycles per mode "
          f"on the virtual bus (answers queued at SYNC), profile {res['profile']}, us")
    print(f"  {'':14s} {'series':10s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    for mode in ("back_to_back", "after_wake"):
        for name in ("cycle_us", "compute_us", "s2c_us"):
            r = res[mode][name]
            print(f"  {mode:14s} {name[:-3]:10s} {r['median']:8.1f} {r['p99']:8.1f} "
                  f"{r['max']:8.1f}")
    if opts.json:
        Path(opts.json).write_text(json.dumps(res, indent=2))
        print(f"wrote {opts.json}")
    return 0
