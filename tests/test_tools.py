"""tools/demo, tools/test and tools/_venv.sh, run against a stand-in interpreter.

The scripts are copied into a temporary tree next to a fake ``python3`` (it creates the
virtual environment's ``bin/python``, prints what this machine's pip prints: warnings
about ignored locations, a setuptools BuildBackendWarning, progress) and a fake
``tools/vcan-vm`` that cannot start (exit 125), so what is checked is the scripts' own
logic: one line per set-up phase with pip's noise in the log it names, no warning on the
terminal, at most 15 lines before the run starts; and tools/test failing when the vcan
suite did not run, unless the developer opted out with EHS_SKIP_VCAN=1 (said loudly).
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FAKE_PYTHON = textwrap.dedent("""\
    #!/usr/bin/env bash
    # a stand-in interpreter: venv creates bin/python (this script), pip is noisy
    case "$1 $2" in
        "-m venv")
            mkdir -p "$3/bin" && cp "$0" "$3/bin/python" && cp "$0" "$3/bin/python3"
            printf '#!/usr/bin/env bash\\necho "RUN ehs-rt $* (in $PWD)"\\n' > "$3/bin/ehs-rt"
            chmod +x "$3/bin/ehs-rt" ;;
        "-m pip")
            echo "WARNING: Location 'file:///opt/wheels' is ignored: it is neither a file nor a directory." >&2
            echo "Collecting numpy"; echo "Installing collected packages: numpy"
            echo "SetuptoolsDeprecationWarning / BuildBackendWarning: Editable installation" >&2
            echo "Successfully installed numpy" ;;
        "-m ehs_rt") echo "ehs-rt demo: warm-up" ;;
        "-m pytest") echo "pytest $*"
            case "$*" in *"${FAKE_PYTEST_FAIL:-(none)}"*) exit 1 ;; esac
            exit "${FAKE_PYTEST_RC:-0}" ;;
        "- ") exit 1 ;;   # tools/test's vcan0 probe (a script on stdin): no vcan0 here
        "-c "*) ;;        # tools/golden-spread's numpy dispatch probe: nothing above baseline
        *) echo "fake python: $*" ;;
    esac
    """)


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the scripts with pyproject.toml, the fake python and a vcan-vm that
    cannot boot."""
    tools = tmp_path / "tools"
    tools.mkdir()
    for name in ("demo", "test", "soak", "golden-spread", "ehs-rt", "_venv.sh"):
        shutil.copy2(ROOT / "tools" / name, tools / name)
    shutil.copy2(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    _executable(tools / "vcan-vm", "#!/usr/bin/env bash\necho 'tools/vcan-vm: error: "
                                   "no qemu' >&2\nexit 125\n")
    _executable(tmp_path / "fake-python3", FAKE_PYTHON)
    return tmp_path


def _run(tree: Path, script: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k not in ("CI", "EHS_SKIP_VCAN", "EHS_VENV")}
    e.update(PYTHON=str(tree / "fake-python3"), **env)
    return subprocess.run(["bash", str(tree / "tools" / script), *args], cwd=tree, env=e,
                          capture_output=True, text=True, timeout=60)


def test_first_demo_run_prints_one_line_per_phase_and_no_pip_warning(tree):
    res = _run(tree, "demo", "--duration", "2")
    assert res.returncode == 0, res.stderr
    before_run = res.stderr.splitlines()
    assert "RUN ehs-rt demo --duration 2" in res.stdout
    assert len(before_run) <= 15, before_run
    assert before_run[-1].startswith("tools/demo: "), before_run  # its real-time line
    assert not any("WARNING" in line or "Warning" in line for line in before_run), before_run
    log = tree / ".venv" / "ehs-rt-setup.log"
    assert f"the log: {log}" in before_run[0]
    phases = [p for p in before_run[1:] if not p.startswith("tools/demo: ")]
    assert [p.split(" ... ")[1].split(" (")[0] for p in phases] == ["done"] * 4, phases
    assert any("installing ehs-rt" in p for p in phases)
    # pip's own output is kept, in the log
    text = log.read_text()
    assert "WARNING: Location 'file:///opt/wheels' is ignored" in text
    assert "BuildBackendWarning" in text and "Successfully installed" in text
    # the second run sets nothing up: its only line is what it asked of real time
    again = _run(tree, "demo")
    assert again.returncode == 0, again.stderr
    assert len(again.stderr.splitlines()) == 1, again.stderr
    assert again.stderr.startswith(("tools/demo: real-time settings: ",
                                    "tools/demo: running without ")), again.stderr


def test_demo_asks_for_the_real_time_settings_this_process_may_have(tree):
    """As root (or with CAP_SYS_NICE / CAP_IPC_LOCK): SCHED_FIFO 80 and mlock; without
    them: one line on what running without costs; the user's own choice is left alone."""
    res = _run(tree, "demo", "--duration", "2")
    if os.geteuid() == 0:
        assert "RUN ehs-rt demo --duration 2 --rt-priority 80 --mlock (in " in res.stdout
        assert res.stderr.splitlines()[-1] == ("tools/demo: real-time settings: "
                                               "--rt-priority 80 --mlock")
    else:
        assert "running without " in res.stderr and "docs/realtime.md" in res.stderr
    own = _run(tree, "demo", "--lockstep")
    assert "RUN ehs-rt demo --lockstep (in " in own.stdout and "real-time" not in own.stderr
    own = _run(tree, "demo", "--rt-priority", "50")
    assert "RUN ehs-rt demo --rt-priority 50 --mlock (in " in own.stdout or os.geteuid() != 0


def test_tools_ehs_rt_runs_the_venvs_ehs_rt_in_the_callers_folder(tree):
    """After tools/demo (or without it: it sets the environment up the same way)."""
    sub = tree / "work"
    sub.mkdir()
    e = {k: v for k, v in os.environ.items() if k not in ("CI", "EHS_VENV")}
    e["PYTHON"] = str(tree / "fake-python3")
    res = subprocess.run(["bash", str(tree / "tools" / "ehs-rt"), "sim", "--case", "1"],
                         cwd=sub, env=e, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert f"RUN ehs-rt sim --case 1 (in {sub})" in res.stdout


def test_a_failed_phase_shows_the_end_of_the_log_and_fails(tree):
    fake = tree / "fake-python3"
    fake.write_text(fake.read_text().replace('echo "Successfully installed numpy" ;;',
                                             'echo "ERROR: no matching numpy" >&2; exit 7 ;;'))
    res = _run(tree, "demo")
    assert res.returncode == 7
    assert "FAILED (exit 7)" in res.stderr and "ERROR: no matching numpy" in res.stderr
    assert "RUN" not in res.stdout


def test_tools_test_fails_when_the_vcan_suite_could_not_run(tree):
    res = _run(tree, "test")
    assert res.returncode != 0
    assert "== host suite: passed" in res.stdout
    assert "== vcan suite: NOT RUN" in res.stderr and "EHS_SKIP_VCAN=1" in res.stderr


def test_tools_test_opt_out_passes_on_the_host_suite_and_says_so(tree):
    res = _run(tree, "test", EHS_SKIP_VCAN="1")
    assert res.returncode == 0, res.stderr
    assert "== vcan suite: NOT RUN (EHS_SKIP_VCAN=1)" in res.stderr
    failed = _run(tree, "test", EHS_SKIP_VCAN="1", FAKE_PYTEST_RC="1")
    assert failed.returncode != 0  # the opt-out never hides a failing host suite
    ci = _run(tree, "test", EHS_SKIP_VCAN="1", CI="true")
    assert ci.returncode != 0 and "NOT RUN: no vcan0" in ci.stderr  # refused in CI


def test_tools_test_runs_the_host_and_end_to_end_suites_and_fails_on_either(tree):
    """The host suite leaves the slow (end-to-end) tests to a suite of their own; both
    run, each is named in the verdict, and a failure of either fails tools/test."""
    res = _run(tree, "test", EHS_SKIP_VCAN="1")
    assert res.returncode == 0, res.stderr
    assert "pytest -m pytest -m not vcan and not slow" in res.stdout
    assert "pytest -m pytest -m slow and not vcan" in res.stdout
    assert "== host suite: passed" in res.stdout and "== end-to-end suite: passed" in res.stdout
    for suite, marker in (("end-to-end suite", "slow and not vcan"),
                          ("host suite", "not vcan and not slow")):
        failed = _run(tree, "test", EHS_SKIP_VCAN="1", FAKE_PYTEST_FAIL=marker)
        assert failed.returncode != 0, suite
        assert f"== {suite}: FAILED (exit 1)" in failed.stderr


def test_tools_soak_runs_the_host_suite_n_times_under_a_busy_loop_and_stops_it(tree):
    res = _run(tree, "soak", "2")
    assert res.returncode == 0, res.stderr
    assert "== tools/soak: 2 of 2 passed" in res.stdout
    assert res.stdout.count("exit 0") == 2
    busy = int(res.stdout.split("(pid ")[1].split(")")[0])
    assert not Path(f"/proc/{busy}").exists()  # the busy loop is gone with the script
    failed = _run(tree, "soak", "2", FAKE_PYTEST_RC="1")
    assert failed.returncode != 0 and "0 of 2 passed" in failed.stdout
    bad = _run(tree, "soak", "x")
    assert bad.returncode == 2 and "N = 'x' is invalid" in bad.stderr


SAMPLE_TESTS = textwrap.dedent("""\
    import pytest

    def test_passes():
        pass

    def test_fails_on_purpose():
        assert 1 == 2

    @pytest.mark.slow
    def test_slow_passes():
        pass
    """)

FAKE_VCAN_VM = textwrap.dedent("""\
    #!/usr/bin/env bash
    # a stand-in micro-VM: boots, runs two vcan tests over ~3 s, reports like pytest -v
    echo "tools/vcan-vm: booting kernel 6.1 under QEMU TCG" >&2
    echo "vcan-vm guest: up after 0.5 s"
    sleep 1.1; echo "tests/vcan/test_a.py::test_one PASSED [ 50%]"
    sleep 1.1; echo "tests/vcan/test_a.py::test_two PASSED [100%]"
    echo "============================== 2 passed in 3.0s ==============================="
    echo "tools/vcan-vm: done in 3.2 s wall clock, exit code 0" >&2
    """)


def test_tools_test_ends_on_a_recap_that_names_the_failing_test(tmp_path):
    """tools/test itself, with the real pytest on a short selection: a deliberately
    failing host test fails the run and shows up by id in the recap, which is the last
    thing printed (each suite with its counts and time); the vcan suite in a stand-in
    micro-VM prints a progress line while it runs (every EHS_PROGRESS_S, 30 s by default)."""
    tools = tmp_path / "tools"
    tools.mkdir()
    for name in ("test", "_venv.sh"):
        shutil.copy2(ROOT / "tools" / name, tools / name)
    pyproject = tmp_path / "pyproject.toml"
    shutil.copy2(ROOT / "pyproject.toml", pyproject)
    os.utime(pyproject, (0, 0))  # older than the venv's stamp: _venv.sh installs nothing
    _executable(tools / "golden-spread", "#!/usr/bin/env bash\nexec python -m pytest -q "
                                         "-p no:cacheprovider tests/test_sample.py -k test_passes\n")
    _executable(tools / "vcan-vm", FAKE_VCAN_VM)
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_sample.py").write_text(SAMPLE_TESTS)
    venv = tmp_path / "venv"  # the running interpreter, behind a venv's layout
    (venv / "bin").mkdir(parents=True)
    _executable(venv / "bin" / "python", f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    (venv / ".ehs-rt-installed").touch()
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "EHS_SKIP_VCAN")}
    env.update(EHS_VENV=str(venv), EHS_PROGRESS_S="1")
    res = subprocess.run(["bash", str(tools / "test"), "-p", "no:cacheprovider",
                          "tests/test_sample.py"], cwd=tmp_path, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=120)
    out = res.stdout
    assert res.returncode == 1, out
    lines = out.rstrip("\n").splitlines()
    recap = lines[next(i for i, line in enumerate(lines) if line.startswith("== recap: ")):]
    text = "\n".join(recap)
    assert re.search(r"^   host suite +FAILED +0m\d\ds +1 failed, 1 passed, 1 deselected "
                     r"\(exit 1\)$", text, re.M), text
    assert "      failed: tests/test_sample.py::test_fails_on_purpose" in text
    assert re.search(r"^   cpu-paths suite +passed +0m\d\ds +1 passed, 2 deselected$", text, re.M)
    assert re.search(r"^   end-to-end suite +passed +0m\d\ds +1 passed, 2 deselected$", text, re.M)
    assert re.search(r"^   vcan suite +passed +0m\d\ds +2 passed$", text, re.M), text
    assert recap[-2] == "== tools/test: FAILED (host suite: FAILED)"
    assert recap[-1] == "total: 5 passed, 1 failed, 0 skipped"
    assert len(recap) == 8, recap  # nothing after the recap
    progress = [line for line in lines if line.startswith("== vcan suite: running")]
    assert progress and re.fullmatch(r"== vcan suite: running, 0m0\ds: \d passed, 0 failed "
                                     r"so far", progress[0]), progress
    assert (tmp_path / "artifacts" / "test" / "host.log").read_text().count("FAILED") >= 1
