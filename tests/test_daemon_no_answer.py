"""``ehs-rt run`` on a bus where a node it waits for never answers: after a few seconds
(here shortened) one line names the silent node(s) and the run exits 2 (the summary is
still printed: nothing is lost); a node that answers is not named."""

from __future__ import annotations

import os

import can
import pytest

import ehs_rt.runtime.daemon as daemon
from ehs_rt.can import load_codecs
from ehs_rt.cli import main
from ehs_rt.harness.responder import ScriptedNodes


@pytest.fixture
def short_wait(monkeypatch):
    monkeypatch.setattr(daemon, "NO_ANSWER_S", 0.3)
    monkeypatch.setattr(daemon, "NO_ANSWER_PERIODS", 1)


def _channel(name: str) -> str:
    return f"ehs-no-answer-{name}-{os.getpid()}"


def test_no_node_answering_names_them_all_and_exits_2(short_wait, capsys):
    rc = main(["run", "-i", "virtual", "-c", _channel("all"), "--duration", "30"])
    err = capsys.readouterr().err
    assert rc == daemon.EXIT_NO_ANSWER == 2
    (line,) = [ln for ln in err.splitlines() if "error: no answer" in ln]
    for node in ("the LVDT node (LVDT_Position 0x190", "the pressure node (Pressure 0x191",
                 "the valve node (Valve_Status 0x1A0"):
        assert node in line, line
    assert "final state" in err and "INIT" in err  # the summary is there too
    assert "Traceback" not in err


def test_only_the_silent_node_is_named(short_wait, capsys):
    ch = _channel("valve")
    bus = can.Bus(interface="virtual", channel=ch)
    nodes = ScriptedNodes(bus, load_codecs(), status_every=10**9).start()  # no Valve_Status
    try:
        rc = main(["run", "-i", "virtual", "-c", ch, "--duration", "30"])
    finally:
        nodes.stop()
        bus.shutdown()
    line = next(ln for ln in capsys.readouterr().err.splitlines() if "error: no answer" in ln)
    assert rc == 2
    assert "the valve node" in line and "LVDT node" not in line and "pressure node" not in line


def test_a_run_that_gets_going_is_not_stopped(capsys):
    """A run whose nodes answer reaches READY and is never given up on."""
    ch = _channel("ok")
    bus = can.Bus(interface="virtual", channel=ch)
    nodes = ScriptedNodes(bus, load_codecs()).start()
    try:
        rc = main(["run", "-i", "virtual", "-c", ch, "--duration", "0.5"])
    finally:
        nodes.stop()
        bus.shutdown()
    assert rc == 0
    assert "no answer" not in capsys.readouterr().err
