"""``ehs-plant``: bad input -> exit 2 with one clear line; a short run; SIGTERM -> exit 0."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from firmware_sim import cli
from firmware_sim.config import load_emulator_config
from ehs_rt.config import ConfigError

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("argv,message", [
    (["--fault", "lvdt:dorp=0.1"], "unknown kind 'dorp'"),
    (["--fault", "valve:stuck=300"], "stuck position 300 must be -100..100 %"),
    (["--fault", "nonsense"], "is not NODE:KIND"),
    (["--period", "0"], "--period 0.0 must be > 0"),
    (["--mode", "lockstep", "--period", "1e-3", "--latency", "2e-3"], "latency_s = 0.002 must be below period_s"),
    (["--config", "/nonexistent/axis.toml"], "config file '/nonexistent/axis.toml' not found"),
    (["--period", "1e-4"], "bus load"),  # 10 kHz does not fit 1 Mbit/s
])
def test_bad_input_exits_2_with_one_line(argv, message, capsys, virtual_channel):
    rc = cli.main(["-i", "virtual", "-c", virtual_channel, *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("ehs-plant: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("toml,message", [
    ("[valve]\ndamping = 5\n", "[valve] damping = 5.0 is out of range; valid: > 0 and <= 2"),
    ("[valve]\nbandwidth = 100\n", "[valve] unknown key 'bandwidth'; valid keys:"),
    ("[sensors]\ntrigger = \"pink\"\n",
     "[sensors] trigger = 'pink' is invalid; valid: one of 'sync', 'cyclic'"),
    ("[sensors]\nposition_noise_m = -1e-6\n",
     "[sensors] position_noise_m = -1e-06 is out of range; valid: >= 0 and <= 0.001 m"),
    ("[sensors]\npressure_lsb_pa = 4e7\n",
     "[sensors] pressure_lsb_pa = 40000000.0 is larger than the range pressure_range_pa"),
    ("[emulator]\nmode = \"fast\"\n", "[emulator] mode = 'fast' is invalid"),
    ("[emulator]\nvalve = 3\n", "[emulator] 'valve' is its own table: write [valve]"),
    ("[plant]\nm = -1\n", "[plant] m = -1.0 is out of range; valid: > 0 kg"),
    ("[plnat]\nm = 40\n", "unknown table [plnat]"),
    ("[valve\n", "is not valid TOML"),
])
def test_bad_config_exits_2(toml, message, tmp_path, capsys, virtual_channel):
    path = tmp_path / "axis.toml"
    path.write_text(toml)
    rc = cli.main(["-i", "virtual", "-c", virtual_channel, "--config", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and message in err, err


def test_config_tables_reach_the_emulator(tmp_path):
    cfg = load_emulator_config({"emulator": {"mode": "lockstep", "latency_s": 2e-4},
                                "valve": {"failsafe_pct": -2.0, "spool_model": "ideal"},
                                "sensors": {"paper_noise": False, "position_noise_m": 1e-7,
                                            "pressure_lsb_pa": 1000.0}})
    assert (cfg.mode, cfg.latency_s) == ("lockstep", 2e-4)
    assert (cfg.valve.failsafe_pct, cfg.valve.spool_model) == (-2.0, "ideal")
    assert (cfg.sensors.paper_noise, cfg.sensors.position_noise_m) == (False, 1e-7)
    assert cfg.sensors.pressure_lsb_pa == 1000.0
    with pytest.raises(ConfigError, match="watchdog_cycles"):
        load_emulator_config({"valve": {"watchdog_cycles": -1}})
    with pytest.raises(ConfigError, match=r"\[sensors\] 'white_sigma_m' is no longer a key; "
                                          "write position_noise_m"):
        load_emulator_config({"sensors": {"white_sigma_m": 1e-7}})


def test_help_shows_fault_syntax_with_examples(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    for text in ("NODE:KIND[=VALUE][@START[+DURATION]]", "--fault lvdt:drop=0.1",
                 "valve:stuck@5", "-i socketcan -c vcan0", "--mode lockstep"):
        assert text in out


@pytest.mark.slow
def test_short_run_answers_syncs_prints_status_and_json(tmp_path, capsys, virtual_channel):
    """ehs-plant in this process (main thread) against a scripted controller thread."""
    out_json = tmp_path / "stats.json"
    stop = threading.Event()
    answered = []

    def controller():
        from firmware_sim.scripted import ScriptedController
        bus = can.Bus(interface="virtual", channel=virtual_channel)
        ctl = ScriptedController(bus)
        time.sleep(0.5)  # let ehs-plant open its bus
        k = 0
        while not stop.is_set():
            ctl.sync(k)
            if ctl.wait_for("LVDT_Position", timeout=0.5, Counter=k & 0xFF) is not None:
                answered.append(k)
            ctl.command(7 if k else 9, 5.0, counter=k)
            k += 1
            time.sleep(0.002)
        bus.shutdown()

    th = threading.Thread(target=controller, daemon=True)
    th.start()
    rc = cli.main(["-i", "virtual", "-c", virtual_channel, "--duration", "3", "--stats",
                   "--json", str(out_json), "--fault", "pressure:drop=0.5",
                   "--config", str(_write(tmp_path, "[valve]\nwatchdog_s = 1.0\n"))])
    stop.set()
    th.join(5)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "ehs-plant: realtime on" in out and "faults: pressure:drop=0.5" in out
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 2 and "work p50/p99/max" in lines[-1]
    assert "valve=ACTIVE" in lines[-1], lines
    assert "work per SYNC (integrate + sample + pack + send)" in out and "thread CPU time" in out
    assert len(answered) > 50
    data = json.loads(out_json.read_text())
    assert data["valve_state"] == "ACTIVE" and data["syncs"] >= len(answered)
    assert data["dropped"] > 0 and data["work_us"]["count"] == data["syncs"]


def _write(tmp_path, text):
    p = tmp_path / "emu.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_sigterm_exits_0_cleanly():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "-i", "virtual", "-c",
                             "sigterm-test"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO, env=env)
    try:
        first = proc.stdout.readline()
        assert first.startswith("ehs-plant: realtime on"), first + proc.stderr.read()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "ehs-plant: stopped at t = " in out and "Traceback" not in err


@pytest.mark.parametrize("driver", ["back-to-back", "inline", "thread"])
def test_bench_plant_prints_work_figures(driver, capsys, tmp_path):
    from ehs_rt.cli import main as ehs_rt_main
    out_json = tmp_path / "bench.json"
    rc = ehs_rt_main(["bench", "plant", "--duration", "0.3", "--driver", driver,
                      "--json", str(out_json)])
    out = capsys.readouterr().out
    assert rc == 0
    assert f"{driver} driver" in out and "p99" in out and "thread CPU time" in out
    data = json.loads(out_json.read_text())
    assert data["work_us"]["count"] >= 250 and data["work_us"]["p50"] > 0


@pytest.mark.parametrize("driver", ["back-to-back", "inline"])
def test_bench_plant_reference_times_the_fixed_workload(driver, capsys):
    from ehs_rt.cli import main as ehs_rt_main
    assert ehs_rt_main(["bench", "plant", "--duration", "0.2", "--driver", driver, "--reference"]) == 0
    out = capsys.readouterr().out
    assert f"reference workload (fixed, not the emulator; {driver} schedule" in out and "p99" in out
    assert ehs_rt_main(["bench", "plant", "--duration", "0.2", "--driver", "thread", "--reference"]) == 2


def test_bench_plant_spin_keeps_the_cpu(capsys):
    from ehs_rt.cli import main as ehs_rt_main
    assert ehs_rt_main(["bench", "plant", "--duration", "0.2", "--spin-us", "1000"]) == 0
    assert "inline driver, spin 1000 us" in capsys.readouterr().out
    assert ehs_rt_main(["bench", "plant", "--duration", "0.2", "--spin-us", "-1"]) == 2


def test_bench_plant_bad_duration_exits_2(capsys):
    from ehs_rt.cli import main as ehs_rt_main
    assert ehs_rt_main(["bench", "plant", "--duration", "-1"]) == 2
    assert "--duration -1.0 must be > 0" in capsys.readouterr().err


@pytest.mark.slow
def test_a_signal_during_shutdown_does_not_kill_ehs_plant(tmp_path):
    """A SIGTERM that arrives while the emulator shuts down (a second Ctrl-C, or a
    supervisor's SIGTERM after the emulator stopped on a bus error) is still handled: the
    run ends as it would have, with its summary and JSON, not killed by the signal."""
    js = tmp_path / "plant.json"
    code = ("import os, signal, sys\n"
            "from firmware_sim import cli, emulator\n"
            "stop = emulator.Emulator.stop\n"
            "def stop_and_signal(self):\n"
            "    os.kill(os.getpid(), signal.SIGTERM)\n"
            "    stop(self)\n"
            "emulator.Emulator.stop = stop_and_signal\n"
            f"sys.exit(cli.main(['-i', 'virtual', '-c', 'late-sig', '--duration', '0.3', "
            f"'--json', {str(js)!r}]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ehs-plant: stopped at t = " in proc.stdout and js.exists()


def test_a_daemon_file_following_setpoints_serves_the_emulator_too(tmp_path):
    """One file for every program: ehs-plant reads the plant of a file whose
    [trajectory] is the daemon's kind = "setpoint" (and still checks the rest of it)."""
    path = tmp_path / "axis.toml"
    path.write_text('[trajectory]\nkind = "setpoint"\n[setpoint]\nmax_velocity = 0.2\n'
                    '[plant]\nm = 44.0\n[emulator]\nmode = "lockstep"\n')
    args = cli.build_parser().parse_args(["-i", "virtual", "-c", "x", "--config", str(path)])
    cfg, plant, _dist, _faults = cli._config(args)
    assert plant.m == 44.0 and cfg.mode == "lockstep"
    path.write_text('[trajectory]\nkind = "setpoint"\nperiod = 3\n')
    with pytest.raises(ConfigError, match="takes no other keys"):
        cli._config(args)
