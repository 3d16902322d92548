"""The CANopen profile on kernel vcan0: ``ehs-plant --profile canopen`` (the rig as CiA 408
/ 406 / 404 devices) and ``ehs-rt run --profile canopen`` as two processes. The daemon
starts the devices up by SDO (NMT reset, boot-ups, identity, PDO configuration and
read-back, NMT start) and closes the loop on SYNC (DLC 0) and the PDOs; its log names
every start-up step. A daemon pointed at a node id nobody has exits 2 naming it, having
sent no PDO. (Runs in the micro-VM; fails, never skips, elsewhere: tests/conftest.py.)"""

from __future__ import annotations

import json
import signal

import pytest
import test_two_process as two_process
from test_two_process import IDEAL_VALVE, RUN_TIMEOUT, START_TIMEOUT, TIME_SCALE, _frames, _log

# the two-process tests' fixtures (processes with their output in files, a run directory)
nodes = two_process.nodes
run_dir = two_process.run_dir

pytestmark = pytest.mark.vcan

#: the guest is slow: generous start-up waits (the cycle's own timing is the time scale's)
CANOPEN = ("[canopen]\nboot_timeout_s = 60\nstate_timeout_s = 60\nheartbeat_factor = 20\n"
           "sdo_timeout_s = 5\n")


def _plant(nodes, vcan0, out):
    config = out / "plant.toml"
    config.write_text(IDEAL_VALVE)
    plant = nodes("ehs-plant", ["ehs-plant", "-i", "socketcan", "-c", vcan0, "--mode", "lockstep",
                                "--profile", "canopen", "--config", str(config),
                                "--json", str(out / "plant.json")], out)
    plant.wait_for_output(r"ehs-plant: lockstep on .*canopen profile", START_TIMEOUT)
    return plant


def _daemon(nodes, vcan0, out, extra=""):
    config = out / "axis.toml"
    config.write_text("[loop]\nsample_window = 0.8\n" + IDEAL_VALVE + CANOPEN + extra)
    return nodes("ehs-rt", ["ehs-rt", "run", "-i", "socketcan", "-c", vcan0, "--profile",
                            "canopen", "--config", str(config), "--duration", "0.8",
                            "--time-scale", f"{TIME_SCALE:g}", "--json", str(out / "run.json"),
                            "--candump", str(out / "run.log")], out)


def test_the_canopen_profile_closes_the_loop_over_vcan0(vcan0, nodes, run_dir):
    plant = _plant(nodes, vcan0, run_dir)
    daemon = _daemon(nodes, vcan0, run_dir)
    rc = daemon.wait(RUN_TIMEOUT)
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.wait(120) == 0, _log(plant.out)
    log = _log(daemon.out)
    run = json.loads((run_dir / "run.json").read_text())
    assert rc == 0, log[-3000:]
    assert run["state"] == "ACTIVE" and run["faults"] == 0, log[-3000:]
    assert run["active_cycles"] >= 400, run
    for step in ("NMT reset communication", "the valve (node 0x20): boot-up",
                 "write 0x6042:00 = 1", "TPDO1 COB-ID 0x1A0, transmission type 10",
                 "the pressure node (node 0x11): OPERATIONAL", "start-up done"):
        assert step in log, f"{step!r} not in the daemon's log:\n{log[-3000:]}"
    ids = {fid for fid, _ in _frames(run_dir / "run.log")}
    assert {0x080, 0x190, 0x191, 0x220, 0x1A0} <= ids, sorted(map(hex, ids))


def test_a_node_nobody_has_stops_the_start_up_before_any_pdo(vcan0, nodes, run_dir):
    plant = _plant(nodes, vcan0, run_dir)
    config = run_dir / "axis.toml"
    config.write_text(IDEAL_VALVE + "[canopen]\nboot_timeout_s = 5\nsdo_timeout_s = 5\n"
                      "lvdt_node = 0x12\n")
    daemon = nodes("ehs-rt", ["ehs-rt", "run", "-i", "socketcan", "-c", vcan0, "--profile",
                              "canopen", "--config", str(config), "--duration", "0.8",
                              "--candump", str(run_dir / "run.log")], run_dir)
    rc = daemon.wait(RUN_TIMEOUT)
    plant.proc.send_signal(signal.SIGTERM)
    plant.wait(120)
    log = _log(daemon.out)
    assert rc == 2, log
    assert "no boot-up" in log and "the position transducer (node 0x12)" in log, log
    ids = {fid for fid, _ in _frames(run_dir / "run.log")}
    assert 0x000 in ids  # the NMT reset went out
    assert not ids & {0x080, 0x190, 0x191, 0x220, 0x1A0}, sorted(map(hex, ids))
