"""One test per fault kind through the real loop on the virtual bus: the fault is detected,
the valve's safe command is on the bus in the cycle of detection (the scripted valve node
logs every Valve_Command with the SYNC it followed), the state stays latched until a
reset, and after the reset the loop closes again (bumpless). Plus: killing the emulator
mid-run is a SENSOR_TIMEOUT within the configured cycles.

The loops run on a ``VirtualClock`` with the scripted nodes served in the loop's own
thread (``ScriptedRig(synchronous=True)``; time scale 5: 5 ms cycles), so a busy machine
runs the same cycles as a quiet one: no scheduling delay turns into a sensor timeout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_rt.control import make_controller
from ehs_rt.harness.responder import ScriptedRig
from ehs_rt.runtime.supervisor import ControlWord, EStopCommand, Fault, State
from ehs_rt.timing.clock import VirtualClock

TS = 5.0  # time scale of these tests
SAFE = {"hold": int(ControlWord.HOLD), "disabled": int(ControlWord.DISABLED)}


class NanController:
    """A real controller whose step returns NaN while ``poison`` is set."""

    def __init__(self) -> None:
        self.inner = make_controller("cfvftc-adc")
        self.poison = False

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, y0, x3_0, t0=0.0):
        self.inner.reset(y0, x3_0, t0)

    def step_in_place(self):
        u = self.inner.step_in_place()
        if self.poison:
            u[0] = math.nan
        return u


class SlowController(NanController):
    """Takes ``delay_s`` in the step (advances ``clock``) while ``slow`` is set (an
    injected slow step)."""

    def __init__(self, delay_s: float, clock: VirtualClock) -> None:
        super().__init__()
        self.delay_s = delay_s
        self.clock = clock
        self.slow = False

    def step_in_place(self):
        if self.slow:
            self.clock.advance(round(self.delay_s * 1e9))
        return self.inner.step_in_place()


def _rig(config: dict, clock: VirtualClock | None = None, **kw) -> ScriptedRig:
    """The scripted rig on a virtual clock, its nodes answering in the loop's thread."""
    return ScriptedRig(config, clock=clock or VirtualClock(), synchronous=True, **kw)


def _config(safe_state: str, **safety) -> dict:
    # max_missing 25: only the sensor tests lose samples on purpose
    safety = {"safe_state": safe_state, "ready_cycles": 5, "max_missing": 25,
              "valve_status_timeout_s": 2.0, **safety}
    return {"loop": {"time_scale": TS, "stats_interval_s": 0}, "safety": safety}


INJECT = {
    "SENSOR_TIMEOUT": ("drop_lvdt", True, False),
    "E2E_BUDGET": ("corrupt_lvdt", True, False),
    "STROKE_LIMIT": ("y", 1.5, 0.0),
    "PRESSURE_LIMIT": ("p_a", 12e6, 3.5e6),
    "VALVE_FAULT": ("valve_fault", 3, 0),
}


def _run_fault(kind: str, safe_state: str, rig: ScriptedRig, inject, clear, reset,
               tick=None) -> None:
    """Run: ACTIVE for 20 cycles, inject, 25 cycles later clear the cause, 5 cycles later
    reset, then run until ACTIVE again. Counted in cycles run (rows), not deadlines: a
    deadline a loaded machine skips is no row, so the latched stretch is 30 rows on any
    machine."""
    marks: dict[str, int] = {}  # row index of each event
    k_of: dict[str, int] = {}   # its cycle index k

    def hook(loop, nodes):
        if tick is not None:
            tick(loop, nodes)
        row = loop.cycles - 1  # this cycle's row
        sv = loop.sv

        def mark(name: str) -> None:
            marks[name], k_of[name] = row, loop.k

        if sv.state == State.ACTIVE and "active" not in marks:
            mark("active")
        if "active" in marks and row >= marks["active"] + 20 and "inject" not in marks:
            mark("inject")
            inject(loop, nodes)
        if sv.state == State.FAULT and "fault" not in marks:
            mark("fault")
        if "fault" in marks and row >= marks["fault"] + 25 and "clear" not in marks:
            mark("clear")
            clear(loop, nodes)  # the cause goes away; the fault stays latched
        if "clear" in marks and row >= marks["clear"] + 5 and "reset" not in marks:
            mark("reset")
            reset(loop, nodes)
        if "reset" in marks and sv.state == State.ACTIVE and "again" not in marks:
            mark("again")
            loop.stop()

    rig.run(max_cycles=1000, hook=hook)
    data = rig.close()
    sv = rig.loop.sv
    assert "fault" in marks, f"{kind}: no fault; marks {marks}"
    assert sv.last_fault == Fault[kind], f"expected {kind}, got {Fault(sv.last_fault).name}"
    # the cycle the fault was detected in already commanded the safe state on the bus
    k_det = k_of["fault"]
    assert data["k"][marks["fault"]] == k_det
    cmds = [c for c in rig.nodes.commands if c[0] == (k_det & 0xFF)]
    assert cmds, f"no Valve_Command after SYNC({k_det})"
    assert cmds[-1][1] == SAFE[safe_state], (kind, cmds[-1])  # (-1: counters wrap at 256)
    if safe_state == "hold":
        assert cmds[-1][3] == 0.0  # hold setpoint
    # latched until the reset: every row from detection to the reset's is FAULT + safe
    assert "reset" in marks, f"{kind}: run ended before the reset; marks {marks}"
    latched = slice(marks["fault"], marks["reset"] + 1)
    assert marks["reset"] - marks["fault"] == 30
    assert np.all(data["state"][latched] == int(State.FAULT))
    assert np.all(data["fault"][latched] == int(Fault[kind]))
    assert np.all(data["control_word"][latched] == SAFE[safe_state])
    assert np.all(data["u"][latched] == 0.0)
    assert data["state"][marks["fault"] - 1] != int(State.FAULT)  # it was detected there
    # after the reset the loop closes again (READY -> ACTIVE, bumpless: e1 starts at 0)
    assert "again" in marks, f"{kind}: not ACTIVE again after reset; marks {marks}"
    assert sv.state == State.ACTIVE and sv.fault_count == 1


@pytest.mark.parametrize("safe_state", ["hold", "disabled"])
@pytest.mark.parametrize("kind", sorted(INJECT))
def test_node_side_faults(kind, safe_state):
    attr, bad, good = INJECT[kind]
    safety = {"e2e_budget": 2, "max_missing": 50} if kind == "E2E_BUDGET" else {}
    if kind == "SENSOR_TIMEOUT":
        safety = {"max_missing": 3}
    rig = _rig(_config(safe_state, **safety))
    # a limit is an operator's (SIGUSR1) to clear, not an EStop RESET frame's (safety.md)
    limit = kind in ("STROKE_LIMIT", "PRESSURE_LIMIT")
    _run_fault(kind, safe_state, rig,
               inject=lambda loop, nodes: setattr(nodes, attr, bad),
               clear=lambda loop, nodes: setattr(nodes, attr, good),
               reset=(lambda loop, nodes: loop.request_reset()) if limit else
               (lambda loop, nodes: nodes.send_estop(EStopCommand.RESET)))


def test_estop_frame_latches_and_estop_reset_clears():
    rig = _rig(_config("hold"))
    _run_fault("ESTOP", "hold", rig,
               inject=lambda loop, nodes: nodes.send_estop(EStopCommand.STOP),
               clear=lambda loop, nodes: None,
               reset=lambda loop, nodes: nodes.send_estop(EStopCommand.RESET))


def test_non_finite_step_and_cli_reset():
    ctrl = NanController()
    rig = _rig(_config("disabled"), controller=ctrl)
    _run_fault("NON_FINITE", "disabled", rig,
               inject=lambda loop, nodes: setattr(ctrl, "poison", True),
               clear=lambda loop, nodes: setattr(ctrl, "poison", False),
               reset=lambda loop, nodes: loop.request_reset())  # what SIGUSR1 does


def test_consecutive_overruns_over_budget():
    P = 1e-3 * TS
    clock = VirtualClock()
    ctrl = SlowController(1.6 * P, clock)
    rig = _rig(_config("hold", overrun_budget=3), clock, controller=ctrl)
    _run_fault("OVERRUN_BUDGET", "hold", rig,
               inject=lambda loop, nodes: setattr(ctrl, "slow", True),
               clear=lambda loop, nodes: setattr(ctrl, "slow", False),
               reset=lambda loop, nodes: nodes.send_estop(EStopCommand.RESET))
    assert rig.loop.stats.overruns >= 4


def test_setpoint_timeout():
    cfg = _config("hold")
    cfg["trajectory"] = {"kind": "setpoint"}
    cfg["setpoint"] = {"timeout_s": 0.05}
    rig = _rig(cfg)
    streaming = {"on": True}

    def stream(loop, nodes):  # the supervisor's stream, one frame a cycle while on
        if streaming["on"]:
            nodes.send_setpoint(0.001, 0.0)

    def inject(loop, nodes):
        streaming["on"] = False

    def clear(loop, nodes):
        streaming["on"] = True

    _run_fault("SETPOINT_TIMEOUT", "hold", rig, inject=inject, clear=clear,
               reset=lambda loop, nodes: nodes.send_estop(EStopCommand.RESET), tick=stream)
    ref = rig.setup.reference
    assert ref.frames > 20
    # the frames were followed: the reference slewed from the measured 0 to 1 mm, at
    # most max_velocity T = 0.5 mm a cycle
    x1d = rig.close()["x1d"]
    assert np.max(x1d) == pytest.approx(0.001)
    assert np.max(np.diff(x1d)) <= 0.5e-3 + 1e-12


def test_killing_the_emulator_is_a_sensor_timeout_within_max_missing():
    from ehs_rt.harness.loopback import LoopbackOptions, run_loopback

    MISSING = 6
    kill: dict[str, int] = {}

    class Dead:
        """The emulator after the kill: it hears nothing and answers nothing."""

        sync_id = -1

        def handle(self, msg, now) -> None:
            pass

    def hook(loop, emu):
        if loop.sv.state == State.ACTIVE and "k" not in kill and loop.k > 30:
            kill["k"] = loop.k
            loop.port.bus.emulator = Dead()  # (the emulator runs in the loop's thread)
        if "k" in kill and loop.k > kill["k"] + 30:
            loop.stop()

    # the emulator in the loop's thread on a virtual clock: no starved emulator thread
    # can miss answers before the kill
    res = run_loopback(2.0, LoopbackOptions(
        mode="lockstep", time_scale=2 * TS, on_cycle=hook, synchronous=True,
        clock=VirtualClock(),
        config={"safety": {"max_missing": MISSING, "ready_cycles": 5}}))
    sv = res.loop.sv
    assert "k" in kill
    assert sv.last_fault == Fault.SENSOR_TIMEOUT
    # killed after cycle k: the next MISSING cycles run are predicted, the one after is the
    # fault
    d = res.data
    k_fault = res.loop.log.faults[-1].k  # (sv.fault_cycle counts cycles run: a lockstep plant)
    run_between = np.sum((d["k"] > kill["k"]) & (d["k"] <= k_fault))
    assert run_between == MISSING + 1
    after = d["k"] >= k_fault
    assert np.all(d["control_word"][after] == int(ControlWord.HOLD))


def test_bus_errors_are_counted_not_raised():
    """A bus that refuses sends (ENOBUFS, interface down): the loop goes on, counts the
    errors, and the missing answers become a SENSOR_TIMEOUT with the safe command."""
    import can

    rig = _rig(_config("hold", max_missing=3))
    real_send = rig.loop.port.bus.send
    state = {"broken": False}

    def send(msg, timeout=None):
        if state["broken"]:
            raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space")
        real_send(msg, timeout)

    rig.loop.port.bus.send = send

    def hook(loop, nodes):
        if loop.sv.state == State.ACTIVE and loop.k > 40:
            state["broken"] = True
        if loop.sv.state == State.FAULT:
            loop.stop()

    rig.run(max_cycles=600, hook=hook)
    rig.close()
    assert state["broken"], f"{Fault(rig.loop.sv.last_fault).name} before the bus broke"
    assert rig.loop.port.tx_errors >= 4
    assert rig.loop.sv.last_fault == Fault.SENSOR_TIMEOUT


def test_junk_on_a_sensor_id_is_a_reject_not_a_late_frame():
    """A frame with a sensor's id that is not this cycle's answer is a late answer only
    when it is intact: the CRC is checked first, junk counts as a reject (E2E budget)."""
    import can

    from ehs_rt.can import Reject, load_codecs

    rig = ScriptedRig(_config("hold"), start_nodes=False)
    try:
        loop = rig.loop
        lvdt = load_codecs()["LVDT_Position"]
        lvdt.set(Position=0.01)
        lvdt.pack(3)  # the answer to SYNC(3), seen in cycle 4
        old = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False,
                          data=bytes(lvdt.data))
        junk = can.Message(arbitration_id=lvdt.frame_id, is_extended_id=False,
                           data=bytes(lvdt.data[:7]) + bytes([lvdt.data[7] ^ 0xA5]))
        loop.sampling.recent[0] = 3
        for queued_before_sync in (True, False):
            assert loop.frames.dispatch(old, 4, 0, before_sync=queued_before_sync) == 0
            assert loop.frames.dispatch(junk, 4, 0, before_sync=queued_before_sync) == 0
        assert loop.sampling.late_frames == 2
        assert rig.validator.rejects[Reject.CRC] == 2 and rig.validator.rejected_total == 2
        assert loop.sensors.cycles.y < 0  # neither one was used as a sample
    finally:
        rig.close()
