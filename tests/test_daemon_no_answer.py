"""``ehs-rt run`` on a bus where a node it waits for never answers: after a few seconds
(here shortened) one line names the silent node(s) and the run exits 2 (the summary is
still printed: nothing is lost); a node that answers is not named."""

from __future__ import annotations

import itertools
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


@pytest.mark.timing  # real clock: the scripted nodes answer from a thread of their own
def test_only_the_silent_node_is_named(short_wait, capsys, monkeypatch):
    """The LVDT and pressure nodes answer (from their own thread, on the real clock), the
    valve node sends no Valve_Status: only the valve node is named. The answering nodes
    have 1 s to get one answer into a sample window; a machine that starved their thread
    for all of it (each answer late: no valid frame) spoils the attempt, which is then run
    once more with its figures and the load (tests/realclock.py)."""
    from realclock import retry_when_spoiled

    monkeypatch.setattr(daemon, "NO_ANSWER_S", 1.0)

    def attempt():
        ch = _channel(f"valve-{next(_attempts)}")
        bus = can.Bus(interface="virtual", channel=ch)
        nodes = ScriptedNodes(bus, load_codecs(), status_every=10**9).start()  # no Valve_Status
        try:
            rc = main(["run", "-i", "virtual", "-c", ch, "--duration", "30"])
        finally:
            nodes.stop()
            bus.shutdown()
        lines = [ln for ln in capsys.readouterr().err.splitlines() if "error: no answer" in ln]
        return rc, lines, nodes.syncs

    def spoiled(outcome):
        rc, lines, syncs = outcome
        if rc == 2 and lines and ("LVDT node" in lines[0] or "pressure node" in lines[0]) \
                and syncs > 0:
            return f"the nodes answered {syncs} SYNCs, none in its window: {lines[0]}"
        return None

    rc, lines, _ = retry_when_spoiled(attempt, spoiled, attempts=2)
    assert rc == 2 and len(lines) == 1, (rc, lines)
    line = lines[0]
    assert "the valve node" in line and "LVDT node" not in line and "pressure node" not in line


_attempts = itertools.count()


def test_a_run_that_gets_going_is_not_stopped(capsys, tmp_path):
    """A run whose nodes answer reaches READY and is never given up on."""
    ch = _channel("ok")
    bus = can.Bus(interface="virtual", channel=ch)
    nodes = ScriptedNodes(bus, load_codecs()).start()
    cfg = tmp_path / "axis.toml"  # the scripted position stands still: no plausibility
    cfg.write_text("[safety]\nplausibility = false\n")
    try:
        rc = main(["run", "-i", "virtual", "-c", ch, "--duration", "0.5", "--config", str(cfg)])
    finally:
        nodes.stop()
        bus.shutdown()
    # (a stall of a loaded machine may fault the real-time run: exit 1; never the 2 of a
    # give-up)
    assert rc in (0, 1)
    assert "no answer" not in capsys.readouterr().err


def test_quiet_keeps_the_error_and_the_summary_and_drops_the_info(short_wait, capsys):
    rc = main(["-q", "run", "-i", "virtual", "-c", _channel("quiet"), "--duration", "30"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "error: no answer" in err and "final state" in err
    assert "ehs-rt run: cfvftc-adc at" not in err  # the start-up line is INFO


def test_under_systemd_each_line_carries_its_priority(short_wait, capsys, monkeypatch):
    """journald reads a leading <N> as the line's syslog priority (sd-daemon)."""
    monkeypatch.setenv("JOURNAL_STREAM", "8:12345")
    rc = main(["run", "-i", "virtual", "-c", _channel("journal"), "--duration", "30"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 2
    assert any(ln.startswith("<6>ehs-rt run: cfvftc-adc at") for ln in lines), lines
    assert any(ln.startswith("<3>ehs-rt run: error: no answer") for ln in lines), lines
