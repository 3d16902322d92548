"""RT options: validation, clear capability errors without privilege, best effort, gc section."""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import shutil
import subprocess
import sys
import textwrap
import threading

import pytest

from ehs_rt.config import ConfigError
from ehs_rt.flags import add_rt_arguments
from ehs_rt.flags import rt_options as rt_options_from_args
from ehs_rt.timing.rt import (RtError, RtOptions, apply_rt,
                               rt_section, rt_state)

_PROBE = textwrap.dedent("""
    import json, sys
    from ehs_rt.timing.rt import RtError, RtOptions, apply_rt, rt_state
    opts = RtOptions(**json.loads(sys.argv[1]))
    try:
        applied = apply_rt(opts)
    except RtError as exc:
        print(json.dumps({"error": str(exc)}))
    else:
        print(json.dumps({"applied": list(applied), "warnings": applied.warnings,
                          "state": rt_state()}))
""")


def _unprivileged() -> tuple[list[str], object]:
    """Command prefix and preexec hook that run a child without CAP_SYS_NICE/CAP_IPC_LOCK
    and with RLIMIT_RTPRIO 0 and a 1 MiB RLIMIT_MEMLOCK (lowering limits needs no privilege)."""
    def limits() -> None:
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_MEMLOCK, (1 << 20, 1 << 20))

    if os.geteuid() != 0:
        return [], limits
    setpriv = shutil.which("setpriv")
    assert setpriv, "running as root: this test needs setpriv (util-linux) to drop capabilities"
    return [setpriv, "--bounding-set=-sys_nice,-ipc_lock", "--inh-caps=-sys_nice,-ipc_lock"], \
        limits


def _probe(opts: dict, unprivileged: bool) -> dict:
    prefix, hook = _unprivileged() if unprivileged else ([], None)
    out = subprocess.run(prefix + [sys.executable, "-c", _PROBE, json.dumps(opts)],
                         capture_output=True, text=True, timeout=60, preexec_fn=hook)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_sched_fifo_without_privilege_names_cap_sys_nice() -> None:
    r = _probe({"priority": 80}, unprivileged=True)
    assert "CAP_SYS_NICE" in r["error"] and "RLIMIT_RTPRIO is 0" in r["error"]
    assert "--rt-best-effort" in r["error"] and "\n" not in r["error"]


def test_mlockall_without_privilege_names_cap_ipc_lock() -> None:
    r = _probe({"mlock": True}, unprivileged=True)
    assert "CAP_IPC_LOCK" in r["error"] and "RLIMIT_MEMLOCK is 1048576" in r["error"]


def test_best_effort_warns_instead_and_keeps_the_rest() -> None:
    r = _probe({"priority": 80, "mlock": True, "best_effort": True}, unprivileged=True)
    assert "error" not in r
    assert r["applied"][0] == "timer slack 1 ns"
    assert len(r["warnings"]) == 2
    assert any("CAP_SYS_NICE" in w for w in r["warnings"])
    assert any("CAP_IPC_LOCK" in w for w in r["warnings"])
    assert r["state"]["policy"] == "SCHED_OTHER" and r["state"]["timer_slack_ns"] == 1


def test_with_privilege_the_settings_take_effect() -> None:
    """As root (CI, this machine) SCHED_FIFO and mlockall apply; otherwise they must fail
    with the capability error (never silently)."""
    r = _probe({"priority": 10, "mlock": True, "cpu": 0}, unprivileged=False)
    if os.geteuid() == 0:
        assert "SCHED_FIFO priority 10" in r["applied"]
        assert "mlockall(MCL_CURRENT | MCL_FUTURE)" in r["applied"]
        assert r["state"]["policy"] == "SCHED_FIFO" and r["state"]["priority"] == 10
        assert r["state"]["cpus"] == [0]
    else:
        assert "CAP_" in r["error"]


def test_timer_slack_is_per_thread() -> None:
    seen: dict[str, int] = {}

    def worker() -> None:
        apply_rt(RtOptions(timer_slack_ns=1))
        seen["thread"] = rt_state()["timer_slack_ns"]

    main_before = rt_state()["timer_slack_ns"]
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen["thread"] == 1
    assert rt_state()["timer_slack_ns"] == main_before


def test_unavailable_cpu_is_an_error_naming_the_valid_ones() -> None:
    bad = max(os.sched_getaffinity(0)) + 64
    with pytest.raises(RtError, match=rf"cpu {bad} is not available.*valid: "):
        apply_rt(RtOptions(cpu=bad, timer_slack_ns=None))
    warn = apply_rt(RtOptions(cpu=bad, best_effort=True, timer_slack_ns=None))
    assert warn.warnings and warn[0].startswith("warning: cpu")


@pytest.mark.parametrize(("kwargs", "text"), [
    ({"priority": 0}, r"priority = 0 is out of range; valid: >= 1 and <= 99"),
    ({"priority": 100}, r"priority = 100 is out of range"),
    ({"priority": 5.5}, r"priority = 5.5 must be an integer"),
    ({"cpu": -1}, r"cpu = -1 is out of range; valid: >= 0"),
    ({"timer_slack_ns": 0}, r"timer_slack_ns = 0 is out of range"),
])
def test_options_are_validated(kwargs, text) -> None:
    with pytest.raises(RtError, match=text):
        RtOptions(**kwargs)
    assert issubclass(RtError, ConfigError)


def test_cli_flags_map_to_options_and_errors_name_the_flag() -> None:
    p = argparse.ArgumentParser()
    add_rt_arguments(p)
    o = rt_options_from_args(p.parse_args(["--rt-priority", "80", "--cpu", "1", "--mlock",
                                           "--rt-best-effort"]))
    assert o == RtOptions(priority=80, cpu=1, mlock=True, best_effort=True)
    assert rt_options_from_args(p.parse_args([])) == RtOptions()
    with pytest.raises(RtError, match=r"^--rt-priority 120 is out of range; valid: >= 1"):
        rt_options_from_args(p.parse_args(["--rt-priority", "120"]))


def test_rt_section_freezes_and_disables_gc_and_restores() -> None:
    assert gc.isenabled()
    interval = sys.getswitchinterval()
    with rt_section(switch_interval_s=0.0005):
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
        assert sys.getswitchinterval() == pytest.approx(0.0005)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == interval
    with pytest.raises(ValueError), rt_section():
        raise ValueError("loop crashed")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_cli_without_privilege_exits_2_naming_the_capability() -> None:
    prefix, hook = _unprivileged()
    out = subprocess.run(prefix + [sys.executable, "-m", "ehs_rt", "bench", "jitter", "--bare",
                                   "--duration", "0.2", "--no-cyclictest", "--rt-priority", "80"],
                         capture_output=True, text=True, timeout=120, preexec_fn=hook)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ehs-rt bench: error: SCHED_FIFO priority 80")
    assert "CAP_SYS_NICE" in lines[0] and "Traceback" not in out.stderr
