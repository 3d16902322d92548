"""docs/canopen.md's start-up log is what the code sends: the controller's CANopen start-up
against the emulated rig on a virtual bus, every frame decoded (NMT, boot-ups, SDO
request and response, EMCY; periodic heartbeats left out). ``python
tests/test_canopen_doc.py`` prints the block again after a change of the start-up."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parent))

from canopen_rig_fixtures import channel, close, rig_on  # noqa: E402
from ehs_rt.can import load_codecs  # noqa: E402
from ehs_rt.can.canopen.trace import describe  # noqa: E402
from ehs_rt.runtime.canopen_settings import canopen_settings  # noqa: E402
from ehs_rt.runtime.canopen_startup import make_plan, start_canopen  # noqa: E402

DOC = Path(__file__).resolve().parent.parent / "docs" / "canopen.md"
MARK = "startup-log"


def startup_log() -> list[str]:
    """The decoded frames of one start-up at the defaults (valve watchdog 10 ms, status
    every 10 SYNCs, hold set-point 0 %)."""
    ch = channel()
    rig = rig_on(ch)
    spy = can.Bus(interface="virtual", channel=ch)
    try:
        while spy.recv(0.2) is not None:  # the power-on boot-ups
            pass
        plan = make_plan(canopen_settings({}), status_every=10, watchdog_s=0.01, hold_pct=0.0)
        link = start_canopen(can.Bus(interface="virtual", channel=ch), load_codecs(), plan)
        link.close()
        frames = []
        while (m := spy.recv(0.0)) is not None:
            frames.append(m)
    finally:
        close(rig)
        spy.shutdown()
    return describe(frames)


def doc_block() -> list[str]:
    text = DOC.read_text()
    m = re.search(rf"<!-- {MARK} -->\n```text\n(.*?)```\n<!-- /{MARK} -->", text, re.S)
    assert m, f"no {MARK} block in {DOC.name}"
    return [re.sub(r"^\s*\d+  ", "", line) for line in m.group(1).splitlines()]


def numbered(lines: list[str]) -> str:
    return "\n".join(f"{i:3d}  {line}" for i, line in enumerate(lines, 1))


def test_the_docs_start_up_log_is_what_the_code_sends():
    assert doc_block() == startup_log()


if __name__ == "__main__":
    print(f"<!-- {MARK} -->\n```text\n{numbered(startup_log())}\n```\n<!-- /{MARK} -->")
