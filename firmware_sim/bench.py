"""``ehs-rt bench plant``: the emulator's own work per SYNC (integrate + sample + pack + send).

The emulator runs in real-time mode on python-can's ``virtual`` bus at 1 kHz, configured as
``ehs-plant`` runs it (trace on): SYNC(k) on absolute deadlines (``clock_nanosleep``),
Valve_Command(k) 0.3 T later (ACTIVE, a slow sine), as the daemon would send them. The
figure is the emulator's own histogram of its handling of each SYNC (integrate, sample,
pack, send both sensor frames), measured with ``perf_counter_ns`` inside
:meth:`Emulator.handle`; the valve node's 100 Hz Valve_Status and the heartbeats run on
their own wall-clock timers right after it and are not part of the figure.

``--driver inline`` (default): one thread wakes on the deadlines and calls
``emu.handle(frame, now)``, so the figure is the emulator's work right after a wake-up,
with nothing else competing for the GIL (as ``ehs-plant`` in its own process).
``--driver back-to-back``: the same frames without sleeping, the clock advanced by T per
cycle: the warm figure (code right after a wake-up runs slower: cold caches, a CPU that
clocked down; the two side by side in docs/firmware_sim.md).
``--driver thread``: the emulator serves the bus in its own thread (``emu.start()``) and a
scripted controller in the main thread talks to it, as in ``ehs-rt demo``; the figure then
includes waiting for the GIL held by the other thread.
On the virtual bus each send deep-copies the frame per receiver (the emulator's
``TxFrame`` copies cheaply, a plain ``can.Message`` does not: docs/firmware_sim.md); on
socketcan a send is a syscall.

``--spin-us N``: the inline driver wakes N us before each frame and busy-waits the rest
(default 100); with N >= the period the thread never gives up its CPU, as on a CPU reserved
for the emulator (``isolcpus``, ``idle=poll``): the same code without the after-wake cost.

``--reference`` times a fixed pure-Python workload (not the emulator; about as long as the
emulator's warm work) on the same schedule: what this machine does to any code of that
size right after a wake-up (caches and branch predictors refilled after other processes
and guests ran), the part of the figure that is not the emulator's.

Examples::

    ehs-rt bench plant                      # 10 s at 1 kHz, real time, default spool
    ehs-rt bench plant --duration 30 --json plant.json
    ehs-rt bench plant --driver thread --spool ideal
    ehs-rt bench plant --reference          # the machine: a fixed workload after each wake
    ehs-rt bench plant --spin-us 1000       # never sleep: the CPU stays with the emulator
    sudo ehs-rt bench plant --rt-priority 70 --cpu 1
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from ehs_rt.timing.rt import RtOptions

HELP = "emulator work per SYNC (integrate + pack + send): p50/p99/max"


class _Cell:
    __slots__ = ("a", "b", "c")

    def __init__(self, i: int) -> None:
        self.a, self.b, self.c = 1.0 + i, 1e-3 * i, 0.0


_CELLS = [_Cell(i) for i in range(400)]


def reference_work() -> float:
    """A fixed workload (attribute reads and writes, float arithmetic over 400 objects):
    about the emulator's warm work per SYNC, the same every call."""
    s = 0.0
    for c in _CELLS:
        s += c.a * c.b + c.c
        c.c = s * 1e-12
    return s


def _cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from /proc/stat, or None (not Linux)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


@dataclass(frozen=True)
class Options:
    """The benchmark's settings (``ehs-rt bench plant``'s flags; the defaults are theirs)."""

    duration: float = 10.0
    rate: float = 1000.0
    mode: str = "realtime"
    spool: str = "second_order"
    driver: str = "inline"
    spin_us: float = 100.0
    reference: bool = False
    json: str | None = None
    rt: RtOptions = field(default_factory=RtOptions)


def run(opts: Options) -> int:
    import can

    from ehs_rt.can import load_codecs
    from ehs_rt.config import ConfigError
    from ehs_rt.timing.clock import monotonic_ns, sleep_until_ns
    from ehs_rt.timing.rt import apply_rt, reset_rt, rt_section, rt_state
    from firmware_sim.config import EmulatorConfig, ValveConfig
    from firmware_sim.emulator import Emulator

    if not (opts.duration > 0 and math.isfinite(opts.duration)):
        raise ConfigError(f"--duration {opts.duration!r} must be > 0")
    if not 1 <= opts.rate <= 10_000:
        raise ConfigError(f"--rate {opts.rate!r} is out of range; valid: 1..10000 Hz")
    if not 0 <= opts.spin_us <= 1e6:
        raise ConfigError(f"--spin-us {opts.spin_us!r} is out of range; valid: 0..1000000")
    spin_ns = int(opts.spin_us * 1000)
    if opts.reference and opts.driver == "thread":
        raise ConfigError("--reference runs on the inline or back-to-back schedule, not --driver thread")
    period = 1.0 / opts.rate
    rt = opts.rt
    channel = f"ehs-bench-plant-{os.getpid()}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    ctl_bus = can.Bus(interface="virtual", channel=channel)
    cfg = EmulatorConfig(mode=opts.mode, period_s=period, latency_s=min(4e-4, 0.4 * period),
                         valve=ValveConfig(spool_model=opts.spool))
    emu = Emulator(emu_bus, config=cfg)
    codecs = load_codecs()
    sync, cmd = codecs["SYNC"], codecs["Valve_Command"]
    i_cw, i_sp = cmd.index("ControlWord"), cmd.index("SpoolSetpoint")
    lvdt_id, pres_id = codecs["LVDT_Position"].frame_id, codecs["Pressure"].frame_id
    n = int(round(opts.duration * opts.rate))
    period_ns = int(round(period * 1e9))
    missing = 0
    cmd_offset_ns = int(0.3 * period_ns)

    def command(k: int) -> None:
        cmd.values[i_cw] = 7 if k > 2 else 1
        cmd.values[i_sp] = 5.0 * math.sin(2 * math.pi * 0.5 * k * period)
        cmd.pack(k)

    from ehs_rt.timing.histogram import Histogram
    ref = Histogram(hi_us=10_000.0, bin_us=1.0)
    clock = time.perf_counter_ns
    reference_work()

    def handle(msg, now: float) -> None:
        if opts.reference:
            if msg is sync.msg:
                t_ref = clock()
                reference_work()
                ref.add((clock() - t_ref) * 1e-3)
            return
        emu.handle(msg, now)

    applied = apply_rt(rt)  # this thread; an emulator thread started below inherits it
    ticks0 = _cpu_ticks()
    section = rt_section()
    section.__enter__()
    try:
        if opts.driver == "thread":
            emu.start()
            time.sleep(0.05)
        t0 = monotonic_ns() + period_ns
        for k in range(n):
            deadline = t0 + k * period_ns
            sync.values[0] = k & 0xFF
            sync.pack(k)
            if opts.driver == "back-to-back":
                handle(sync.msg, deadline * 1e-9)
                command(k)
                handle(cmd.msg, (deadline + cmd_offset_ns) * 1e-9)
                while ctl_bus.recv(0.0) is not None:
                    pass
                continue
            sleep_until_ns(deadline, spin_ns)
            if opts.driver == "inline":
                handle(sync.msg, monotonic_ns() * 1e-9)
                sleep_until_ns(deadline + cmd_offset_ns, spin_ns)
                command(k)
                handle(cmd.msg, monotonic_ns() * 1e-9)
                while ctl_bus.recv(0.0) is not None:  # keep the receiver's queue short
                    pass
                continue
            ctl_bus.send(sync.msg)
            got = 0
            window_end = deadline + int(0.6 * period_ns)
            while got < 2:
                left = (window_end - monotonic_ns()) * 1e-9
                if left <= 0:
                    break
                msg = ctl_bus.recv(left)
                if msg is not None and msg.arbitration_id in (lvdt_id, pres_id):
                    got += 1
            missing += 2 - got
            command(k)
            ctl_bus.send(cmd.msg)
    finally:
        section.__exit__(None, None, None)
        state = rt_state()
        reset_rt()
        emu.stop()
        emu_bus.shutdown()
        ctl_bus.shutdown()
    ticks1 = _cpu_ticks()
    steal = None
    if ticks0 and ticks1 and ticks1[1] > ticks0[1]:
        steal = (ticks1[0] - ticks0[0]) / (ticks1[1] - ticks0[1])
    print(f"scheduling: {state['policy']} priority {state['priority']}, cpus {state['cpus']}"
          + (f"; hypervisor steal {100 * steal:.0f} % of all CPU time during the run "
             "(inflates wall and thread CPU times alike)" if steal is not None else "")
          + "".join(f"; {a}" for a in applied if a.startswith("warning")))
    if emu.error is not None:
        print(f"ehs-rt bench plant: emulator failed: {emu.error}")
        return 1
    if opts.reference:
        r = ref.summary()
        print(f"reference workload (fixed, not the emulator; {opts.driver} schedule, {opts.rate:g} Hz, "
              f"{r['count']} runs): min {r['min']:.1f}  p50 {r['p50']:.0f}  p99 {r['p99']:.0f}  "
              f"p99.9 {r['p999']:.0f}  max {r['max']:.1f} us")
        if opts.json:
            Path(opts.json).write_text(json.dumps(
                {"reference": True, "driver": opts.driver, "rate_hz": opts.rate, "work_us": r,
                 "rt": state, "steal_fraction": steal}, indent=2) + "\n")
        return 0
    w = emu.stats.work.summary()
    spin = f", spin {opts.spin_us:g} us" if opts.driver == "inline" else ""
    print(f"emulator work per SYNC ({opts.mode}, {opts.spool} spool, {opts.driver} driver{spin}, {opts.rate:g} Hz, "
          f"{w['count']} SYNCs, virtual bus): min {w['min']:.1f}  p50 {w['p50']:.0f}  "
          f"p99 {w['p99']:.0f}  p99.9 {w['p999']:.0f}  max {w['max']:.1f} us")
    if opts.driver == "thread":
        print(f"sensor frames missing in the 0.6 T window: {missing}")
    print(f"emulator rejects: {emu.stats.rejected_total}; valve {emu.valve.state.name}")
    c = emu.stats.work_cpu.summary()
    print(f"the same as thread CPU time (no preemption, no GIL waits): min {c['min']:.1f}  "
          f"p50 {c['p50']:.0f}  p99 {c['p99']:.0f}  p99.9 {c['p999']:.0f}  max {c['max']:.1f} us")
    goal = w["p99"] is not None and w["p99"] <= 100.0
    print(f"goal p99 <= 100 us at 1 kHz: {'met' if goal else 'NOT met'}")
    if opts.json:
        Path(opts.json).write_text(json.dumps(
            {"mode": opts.mode, "spool": opts.spool, "driver": opts.driver, "rate_hz": opts.rate,
             "work_us": w, "work_cpu_us": c, "rt": state, "steal_fraction": steal,
             "missing_sensor_frames": missing, "stats": emu.stats.as_dict()}, indent=2) + "\n")
    return 0
