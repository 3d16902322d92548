"""What the loop puts on the bus, decoded with cantools straight from the DBC (not the
loop's own codecs), against what it recorded in the same cycle:

- Valve_Command: spool percent = clip(10 u, +-100) (u in V, 10 V = 100 % of the G761
  input), the control word and the hold setpoint of the row;
- x3 = A (P_A - P_B) / m from the Pressure frame the loop took in that cycle;
- Controller_Status: state, fault code, e1 saturated to the signal's range, overruns;
  sent in the cycles k = 0 mod ``status_every`` (the DBC's 10 ms at 1 kHz);
- Controller_Estimates: the observer's estimates, saturated symmetrically to +-the
  signal's maximum;
- the controller heartbeat: NMT state (5 in ACTIVE, 127 otherwise), every 100 ms of wall
  clock (the DBC's GenMsgCycleTime) = every 50th deadline at time scale 2.

The rig's LVDT stays at 0 while paper case 1 moves away, then jumps to 5 cm, so one run
has small and saturated tracking errors of both signs and commands; the pressures change
every cycle so a sample matched to the wrong cycle shows; three LVDT frames with a bad
CRC are rejected; a valve fault at the end covers FAULT. Nothing here
depends on the machine: the nodes answer in the loop's own thread
(``ScriptedRig(synchronous=True)``) and the loop runs on a ``VirtualClock`` (some
wake-ups late, a few by whole periods: :func:`_late`), so a loaded machine runs the same
cycles as a quiet one.
Each test runs its own rig (under a second), so a test reaches the loop's code itself
(mutation testing selects the tests per function they reach).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cantools
import numpy as np
import pytest

from ehs_rt.can.codec import DEFAULT_DBC
from ehs_rt.harness.responder import ScriptedRig
from ehs_rt.runtime.supervisor import Fault, State
from ehs_rt.timing.clock import VirtualClock

TS = 2.0                 #: time scale: 2 ms wall-clock cycles at 1 kHz
RATE_HZ = 1000.0
DB = cantools.database.load_file(str(DEFAULT_DBC))
ID = {name: DB.get_message_by_name(name).frame_id for name in
      ("SYNC", "Valve_Command", "Pressure", "Controller_Status", "Controller_Estimates",
       "Heartbeat_Controller")}


class Tap:
    """The loop's bus, logging every frame it sends and receives, in order."""

    def __init__(self, bus: Any) -> None:
        self.bus = bus
        self.log: list[tuple[str, int, bytes]] = []

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self.log.append(("tx", msg.arbitration_id, bytes(msg.data)))

    def recv(self, timeout: float | None = None) -> Any:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.log.append(("rx", msg.arbitration_id, bytes(msg.data)))
        return msg


@dataclass
class Cycle:
    """The frames between SYNC(k) and the next SYNC, decoded (one cycle of the loop)."""

    sync: int
    tx: dict[int, list[dict]] = field(default_factory=dict)
    rx: dict[int, list[dict]] = field(default_factory=dict)


def _decode(fid: int, data: bytes) -> dict:
    return DB.decode_message(fid, data, decode_choices=False, scaling=True)


def _cycles(log: list[tuple[str, int, bytes]]) -> list[Cycle]:
    out: list[Cycle] = []
    for way, fid, data in log:
        if way == "tx" and fid == ID["SYNC"]:
            out.append(Cycle(sync=data[0]))
        elif out:
            side = out[-1].tx if way == "tx" else out[-1].rx
            side.setdefault(fid, []).append(_decode(fid, data))
    return out


def _late(n: int) -> int:
    """How late the n-th wake-up is [ns]: every 7th 30 us (the lateness column is not all
    zeros), every 97th 2.5 periods (an overrun that skips deadlines: the Overruns signal
    counts up)."""
    return 5_000_000 if n % 97 == 0 else 30_000 if n % 7 == 0 else 0


@pytest.fixture(scope="module")
def run() -> tuple[dict, list[Cycle], ScriptedRig, dict]:
    """One recorded run that every test reads (none changes it)."""
    rig = ScriptedRig({"loop": {"time_scale": TS, "rate_hz": RATE_HZ, "stats_interval_s": 0},
                       "safety": {"ready_cycles": 5, "max_missing": 1000,
                                  "valve_status_timeout_s": 100.0, "overrun_budget": 10**6}},
                      p_a=3.6e6, p_b=3.4e6, synchronous=True,
                      clock=VirtualClock(lateness_ns=_late))
    tap = Tap(rig.loop.port.bus)
    rig.loop.port.bus = tap
    marks: dict[str, int] = {}

    def hook(loop, nodes):
        nodes.p_a = 3.6e6 + 5e3 * (loop.cycles % 37)   # a new pressure every cycle
        if loop.sv.state == State.ACTIVE and "active" not in marks:
            marks["active"] = loop.cycles
        if "active" in marks:
            n = loop.cycles - marks["active"]
            nodes.corrupt_lvdt = 100 <= n < 103           # three frames with a bad CRC
            if n == 250:
                nodes.y = 0.05    # the rod "jumps" 5 cm: e1 saturates the other way
        if "active" in marks and loop.cycles >= marks["active"] + 400 and "fault" not in marks:
            marks["fault"] = loop.cycles
            nodes.valve_fault = 3
        if "fault" in marks and loop.cycles >= marks["fault"] + 40:
            loop.stop()

    rig.run(max_cycles=3000, hook=hook)
    data = rig.close()
    cycles = _cycles(tap.log)
    assert len(cycles) == len(data["k"])  # one SYNC per recorded cycle
    assert "fault" in marks, marks
    return data, cycles, rig, marks


def test_every_cycle_sends_sync_k_and_one_valve_command(run):
    data, cycles, _, _ = run
    k = data["k"].astype(int)
    assert [c.sync for c in cycles] == list(k & 0xFF)
    # the last cycle's segment also holds the shutdown commands
    assert all(len(c.tx.get(ID["Valve_Command"], [])) == 1 for c in cycles[:-1])


@pytest.mark.parametrize("name", ["Valve_Command", "Controller_Status", "Controller_Estimates"])
def test_the_controllers_frames_count_their_own_sends(name, run):
    """Counter + 1 (mod 256) from each frame of a kind to the next, CRC valid (cantools
    does not check it: the loop's own validator does, on a copy of the codecs)."""
    _, cycles, _, _ = run
    counters = [f["Counter"] for c in cycles for f in c.tx.get(ID[name], [])]
    assert len(counters) > 30
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:])), counters[:20]


def test_valve_command_is_ten_percent_per_volt_of_the_recorded_u(run):
    data, cycles, rig, _ = run
    lsb = 100.0 / 16384  # 16384 counts = 100 %
    u = data["u"]
    for i, c in enumerate(cycles):
        cmd = c.tx[ID["Valve_Command"]][0]
        assert cmd["SpoolSetpoint"] == pytest.approx(np.clip(10.0 * u[i], -100.0, 100.0),
                                                     abs=0.5 * lsb + 1e-9), (i, u[i])
        assert cmd["ControlWord"] == data["control_word"][i]
        assert cmd["HoldSetpoint"] == pytest.approx(rig.settings.safety.hold_setpoint,
                                                    abs=0.5 * lsb)
    active = data["state"] == int(State.ACTIVE)
    # the run covers commands inside the range and saturated ones (the shipped design's
    # slow step-4 command filter, tau3 = 60 /s, holds the 5 cm jump's saturation for 4
    # cycles; the clip is what is checked, once is enough, three leave a margin)
    assert np.sum(active & (np.abs(u) > 0.5) & (np.abs(u) < 9.5)) >= 5
    assert np.sum(active & (np.abs(u) >= 10.0 - 1e-9)) >= 3


def test_x3_is_a_times_the_load_pressure_over_m_from_the_frame_of_the_cycle(run):
    data, cycles, rig, _ = run
    model = rig.setup.axis.model
    matched = 0
    for i, c in enumerate(cycles):
        if not data["have_p"][i]:
            continue
        own = [f for f in c.rx.get(ID["Pressure"], []) if f["Counter"] == c.sync]
        assert own, f"cycle {i}: have_p without Pressure({c.sync})"
        p_a, p_b = own[-1]["P_A"], own[-1]["P_B"]
        assert (data["p_a"][i], data["p_b"][i]) == (p_a, p_b)
        assert data["x3"][i] == pytest.approx(model.A * (p_a - p_b) / model.m, rel=1e-12)
        matched += 1
    # every cycle took its own Pressure frame (the nodes answer in the loop's thread)
    assert matched == len(cycles) > 400, (matched, len(cycles))
    assert len(set(data["x3"][data["have_p"] == 1])) > 10  # the pressures did change
    # Table 1: A / m = 2e-4 / 40 = 5e-6 m^2/kg, 0.2 MPa of load pressure = 1 m/s^2
    assert model.A / model.m == pytest.approx(5e-6, rel=1e-12)


def test_controller_status_carries_state_fault_saturated_e1_and_overruns(run):
    data, cycles, rig, marks = run
    every = rig.settings.loop.status_every
    # the DBC's cycle time of Controller_Status (10 ms) at the nominal 1 kHz
    assert every == DB.get_message_by_name("Controller_Status").cycle_time * RATE_HZ / 1000
    k = data["k"].astype(int)
    lsb = 1e-7
    lo, hi = -0.0032768, 0.0032767
    n_in = n_sat = n_sat_up = n_fault = 0
    for i, c in enumerate(cycles):
        status = c.tx.get(ID["Controller_Status"], [])
        assert len(status) == (1 if k[i] % every == 0 else 0), (i, k[i])
        if not status:
            continue
        s = status[0]
        state = int(data["state"][i])
        assert s["State"] == state
        assert s["FaultCode"] == (data["fault"][i] if state == int(State.FAULT) else 0)
        assert s["Overruns"] == min(data["overruns"][i], 65535)
        e1 = data["e1"][i]
        assert s["TrackingError"] == pytest.approx(min(max(e1, lo), hi), abs=0.5 * lsb + 1e-12)
        n_in += state == int(State.ACTIVE) and 1e-5 < abs(e1) < 3e-3
        n_sat += e1 < -4e-3
        n_sat_up += e1 > 4e-3
        n_fault += s["FaultCode"] == int(Fault.VALVE_FAULT)
        est = c.tx[ID["Controller_Estimates"]][0]
        assert est["x2_hat"] == pytest.approx(np.clip(data["x2_hat"][i], -3.2767, 3.2767),
                                              abs=0.5e-4 + 1e-12)
        assert est["xe1_hat"] == pytest.approx(np.clip(data["xe1_hat"][i], -32.767, 32.767),
                                               abs=0.5e-3 + 1e-12)
        assert est["xe2_hat"] == pytest.approx(np.clip(data["xe2_hat"][i], -327.67, 327.67),
                                               abs=0.5e-2 + 1e-12)
    assert n_in >= 3 and n_sat >= 3 and n_sat_up >= 3 and n_fault >= 1, \
        (n_in, n_sat, n_sat_up, n_fault)
    # the loop saturates before packing: no frame took the codec's slow, saturating path
    loop = rig.loop
    assert [c.saturated for c in (loop.valve.cmd, loop.telemetry.status, loop.telemetry.est,
                                  loop.telemetry.hb)] == [0] * 4


def test_heartbeat_every_100_ms_with_the_nmt_state(run):
    data, cycles, _, _ = run
    period_ms = DB.get_message_by_name("Heartbeat_Controller").cycle_time
    assert period_ms == 100
    every = round(period_ms / (1000.0 / RATE_HZ * TS))  # 100 ms / 2 ms = 50 deadlines
    assert every == 50
    k = data["k"].astype(int)
    sent = []
    for i, c in enumerate(cycles):
        hb = c.tx.get(ID["Heartbeat_Controller"], [])
        assert len(hb) == (1 if k[i] % every == 0 else 0), (i, k[i])
        if hb:
            sent.append(k[i])
            active = data["state"][i] == int(State.ACTIVE)
            assert hb[0]["NMTState"] == (5 if active else 127)
    assert len(sent) >= 7
    assert set(np.diff(sent)) <= set(range(every, 10**6, every))  # whole periods apart


def test_the_row_is_the_cycle_that_ran(run):
    """The recorded row against itself and the cycle: e1 = y - x1d in ACTIVE, u = 0 outside
    it, control time = cycles run x T (a lockstep-style stretched loop), the timing series
    consistent (SYNC-to-command = receive + compute, inside the cycle), the counters."""
    data, cycles, rig, _ = run
    T = 1.0 / RATE_HZ
    active = data["state"] == int(State.ACTIVE)
    assert np.allclose(data["e1"][active], data["y"][active] - data["x1d"][active],
                       rtol=0, atol=1e-15)
    assert np.all(data["u"][~active] == 0.0)
    for name in data:
        if name == "spool_pct":  # NaN until the first Valve_Status reports the spool
            first = int(np.flatnonzero(np.isfinite(data[name]))[0])
            assert first <= 12 and np.all(np.isfinite(data[name][first:])), name
            continue
        assert np.all(np.isfinite(data[name])), name
    # the recorded reference velocity is the reference's: x1d moves by it, one T a cycle
    a = np.flatnonzero(active[:-1] & active[1:])
    step = data["x1d"][a + 1] - data["x1d"][a]
    mean_v = 0.5 * (data["x1d_dot"][a] + data["x1d_dot"][a + 1])
    assert np.max(np.abs(step - mean_v * T)) < 1e-3 * np.max(np.abs(step)) + 1e-12
    assert np.max(np.abs(data["x1d_dot"][active])) > 0.01
    assert np.any(np.abs(data["y"] - 0.05) < 1e-8)  # the LVDT's jump is recorded
    assert np.array_equal(data["t"], np.arange(len(cycles)) * T)
    k = data["k"].astype(int)
    assert np.all(np.diff(k) >= 1)
    s2c, rx, comp = data["s2c_us"], data["rx_wait_us"], data["compute_us"]
    assert np.allclose(s2c, rx + comp, rtol=1e-9, atol=1e-6)
    assert np.all((rx >= 0) & (comp > 0) & (data["wake_late_us"] >= 0))
    assert np.any(data["wake_late_us"] > 0)
    assert np.all(data["cycle_us"] >= s2c)
    assert np.all(np.diff(data["overruns"]) >= 0) and np.all(np.diff(data["rejects"]) >= 0)
    loop = rig.loop
    # the overruns _late made, each counted in its own row (the last cycle has none)
    assert loop.stats.overruns == data["overruns"][-1] >= 3
    assert data["rejects"][-1] == rig.validator.rejected_total >= 3  # the bad CRCs
    # the last row (FAULT: the controller no longer steps) holds the controller's estimates
    c = loop.ctrl
    last = {n: data[n][-1] for n in ("x2_hat", "xe1_hat", "x3_hat", "xe2_hat")}
    assert last == {"x2_hat": c.x2_hat[0], "xe1_hat": c.xe1_hat[0], "x3_hat": c.x3_hat[0],
                    "xe2_hat": c.xe2_hat[0]}
    # a clean run on the virtual bus: nothing refused, no reset asked, nothing predicted
    # over (the loop counts cycles, not deadlines: reference_time = "cycle" at time scale 2)
    assert (loop.port.tx_errors, loop.port.rx_errors, loop.reset_requests, loop.phase.skip_predicted) == \
        (0, 0, 0, 0)
    assert loop.stats.period_s == pytest.approx(TS / RATE_HZ)  # the wall-clock period
