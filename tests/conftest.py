"""Shared fixtures and the vcan gate.

* ``virtual_channel``: a python-can ``virtual`` channel name unique to the test, so tests
  (and pytest-xdist workers) never hear each other's frames.
* ``artifacts_dir``: the folder for test artifacts (reports, plots, logs):
  ``$EHS_ARTIFACTS_DIR`` when set (tools/vcan-vm points it at its writable results share),
  else ``artifacts/`` at the repository root.
* ``vcan0``: the name of the kernel SocketCAN interface for ``@pytest.mark.vcan`` tests.
* the real-clock tests (``@pytest.mark.timing``) state the machine's load in their
  verdict: a failed or skipped one carries a "load" section (the load average before and
  after it), and the run ends on one line with their counts and the load they ran at.

Every test marked ``vcan`` (and every test under ``tests/vcan/``, which is marked
automatically) FAILS, never skips, when vcan0 is absent, with a message that says how to
run it: ``tools/vcan-vm -- python -m pytest -m vcan`` on a kernel without CAN, or
``tools/vcan-up`` on a Linux box with the vcan module.
"""

from __future__ import annotations

import itertools
import os
import socket
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
VCAN_IFNAME = "vcan0"
_VCAN_DIR = Path(__file__).resolve().parent / "vcan"
_channel_ids = itertools.count()

HOW_TO_RUN_VCAN = (
    "this test needs the kernel SocketCAN interface vcan0, which is absent here. "
    "On a kernel without CAN support run the vcan suite in the micro-VM: "
    "sudo tools/vcan-vm -- python -m pytest -m vcan ; on a Linux box with the vcan module: "
    "tools/vcan-up && python -m pytest -m vcan (tools/test does the right one)"
)


def vcan_problem(ifname: str = VCAN_IFNAME) -> str | None:
    """Why SocketCAN on ``ifname`` cannot be used here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((ifname,))
    except OSError as exc:
        return f"cannot bind a CAN_RAW socket to {ifname}: {exc.strerror} (errno {exc.errno})"
    return None


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--no-own-slow", action="store_true",
                     help="leave out the tests marked slow by their own decorator (whole "
                          "runs: subprocesses, searches); a module's blanket slow mark does "
                          "not count, so its unit tests stay (tools/mutate's selection)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test under tests/vcan/ with ``vcan`` so ``-m "not vcan"`` never runs it;
    with ``--no-own-slow`` deselect the tests whose own decorator marks them slow."""
    for item in items:
        if _VCAN_DIR in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.vcan)
    if config.getoption("--no-own-slow"):
        slow = [i for i in items if any(m.name == "slow" for m in i.own_markers)]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [i for i in items if i not in slow]


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Fail (never skip) a vcan test when vcan0 cannot be used."""
    if item.get_closest_marker("vcan") is None:
        return
    problem = vcan_problem()
    if problem is not None:
        pytest.fail(f"{problem}: {HOW_TO_RUN_VCAN}", pytrace=False)


_timing_outcomes: dict[str, int] = {}
_timing_loads: list[float] = []
_LOAD_BEFORE = pytest.StashKey[str]()


def _load() -> str:
    """The 1-minute load average and this machine's CPU count, as one phrase."""
    return f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> object:
    """A real-clock test's failure or skip says the load it ran at."""
    if item.get_closest_marker("timing") is None:
        yield
        return
    if call.when == "setup":
        item.stash[_LOAD_BEFORE] = _load()
    outcome = yield
    report = outcome.get_result()
    if call.when == "call" or (call.when == "setup" and not report.passed):
        _timing_outcomes[report.outcome] = _timing_outcomes.get(report.outcome, 0) + 1
        _timing_loads.append(os.getloadavg()[0])
        if not report.passed:
            report.sections.append(("load", f"before: {item.stash.get(_LOAD_BEFORE, '?')}; "
                                            f"after: {_load()}"))


def pytest_terminal_summary(terminalreporter: object) -> None:
    """One line: how the real-clock tests did and at what load."""
    if not _timing_outcomes:
        return
    counts = ", ".join(f"{n} {outcome}" for outcome, n in sorted(_timing_outcomes.items()))
    terminalreporter.write_line(  # type: ignore[attr-defined]
        f"real-clock (timing) tests: {counts}, at load average "
        f"{min(_timing_loads):.2f}-{max(_timing_loads):.2f} on {os.cpu_count()} CPUs")


@pytest.fixture
def vcan0() -> str:
    """Name of the kernel vcan interface (``"vcan0"``); fails the test when it is absent."""
    problem = vcan_problem()
    if problem is not None:
        pytest.fail(f"{problem}: {HOW_TO_RUN_VCAN}", pytrace=False)
    return VCAN_IFNAME


@pytest.fixture
def virtual_channel() -> str:
    """A python-can ``virtual`` channel name no other test (or process) uses."""
    return f"ehs-test-{os.getpid()}-{next(_channel_ids)}"


@pytest.fixture
def artifacts_dir() -> Path:
    """Folder for test artifacts (created): ``$EHS_ARTIFACTS_DIR`` or ``<repo>/artifacts``."""
    path = Path(os.environ.get("EHS_ARTIFACTS_DIR") or REPO_ROOT / "artifacts")
    path.mkdir(parents=True, exist_ok=True)
    return path
