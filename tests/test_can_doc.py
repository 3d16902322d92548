"""docs/can.md, "Writing your own node", is what the code does: the start-up sequence
printed there (the first frames of a real run, decoded) is the sequence a lockstep run of
the controller and the emulator puts on python-can's virtual bus, and the table of control
words is what the valve node's state machine does with each of the 16.

Regenerate the blocks after a change of the contract: ``python tests/test_can_doc.py``.
"""

from __future__ import annotations

import re
from pathlib import Path

import cantools

from ehs_rt.can import DEFAULT_DBC
from firmware_sim.dsm import CW_R, DeviceState, FaultCode, ValveDSM

DOC = Path(__file__).resolve().parents[1] / "docs" / "can.md"
N_FRAMES = 25
N_WORDS = 30


def _fmt(value, unit: str) -> str:
    text = f"{value:.10g}" if isinstance(value, float) else str(value)
    return f"{text} {unit}" if unit else text


def capture(n_cycles: int = 40) -> list[tuple[str, int, bytes]]:
    """(sender, id, data) of every frame of a lockstep run of ``ehs-rt demo --lockstep``'s
    rig (controller and emulator driven in one thread), on a clock of its own: every
    deadline met exactly, each clock reading 1 us later (the order of the frames and their
    content are then the code's alone, not the machine's load: a stalled cycle would skip
    a deadline, and SYNC's counter with it)."""
    import ehs_rt.harness.loopback as loopback
    import firmware_sim.emulator as emulator
    from ehs_rt.timing.clock import VirtualClock

    frames: list[tuple[str, int, bytes]] = []
    started = [False]
    def emulator_sends(self, msg):
        if started[0]:
            frames.append(("emulator", msg.arbitration_id, bytes(msg.data)))
        saved["emu"](self, msg)

    def controller_sends(self, msg, timeout=None):
        started[0] = True
        frames.append(("controller", msg.arbitration_id, bytes(msg.data)))
        saved["loop"](self, msg, timeout)

    saved = {"emu": emulator.Emulator._send, "loop": loopback.SynchronousEmulatorBus.send}
    emulator.Emulator._send = emulator_sends
    loopback.SynchronousEmulatorBus.send = controller_sends
    try:
        loopback.run_loopback(n_cycles * 1e-3, loopback.LoopbackOptions(
            mode="lockstep", synchronous=True, clock=VirtualClock()))
    finally:
        emulator.Emulator._send = saved["emu"]
        loopback.SynchronousEmulatorBus.send = saved["loop"]
    return frames


def startup_block(frames) -> list[str]:
    """The first frames, one line each: number, sender node, candump frame, decoded."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    lines = []
    for i, (_who, fid, data) in enumerate(frames[:N_FRAMES], 1):
        msg = db.get_message_by_frame_id(fid)
        values = msg.decode(data, decode_choices=True)
        units = {s.name: s.unit or "" for s in msg.signals}
        text = ", ".join(f"{k}: {_fmt(v, units[k])}" for k, v in values.items()
                         if k not in ("CRC",))
        lines.append(f"{i:2d}  {msg.senders[0]:<13} {fid:03X}#{data.hex().upper():<16}  "
                     f"{msg.name}({text})")
    return lines


def words_block(frames) -> list[str]:
    """The control word of each of the first cycles' Valve_Command, ten per line."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    cmd = db.get_message_by_name("Valve_Command")
    words = [str(cmd.decode(d, decode_choices=True)["ControlWord"])
             for who, fid, d in frames if fid == cmd.frame_id][:N_WORDS]
    return [" ".join(f"{k:>2}:{w}" for k, w in list(enumerate(words))[i:i + 6])
            for i in range(0, len(words), 6)]


def word_table() -> list[str]:
    """What the valve does with each control word: from a healthy DISABLED, from
    FAULT_HOLD and from FAULT_DISABLED (each with R low before the word)."""
    rows = []
    for word in range(16):
        out = []
        for start in (DeviceState.DISABLED, DeviceState.FAULT_HOLD, DeviceState.FAULT_DISABLED):
            dsm = ValveDSM()
            dsm.state = start
            dsm.fault_code = FaultCode.NONE if start == DeviceState.DISABLED else \
                FaultCode.COMMAND_WATCHDOG
            out.append(dsm.command(word).name)
        bits = "".join(c if word & b else "-" for c, b in (("R", 8), ("M", 4), ("H", 2),
                                                           ("D", 1)))
        rows.append(f"| {word} | {bits} | {out[0]} | {out[1]} | {out[2]} |"
                    + (" R edge |" if word & CW_R else " |"))
    return rows


def _doc_block(name: str) -> list[str]:
    text = DOC.read_text()
    m = re.search(rf"<!-- {name} -->\n(?:```text\n)?(.*?)(?:```\n)?<!-- /{name} -->", text, re.S)
    assert m, f"docs/can.md has no <!-- {name} --> block"
    return [ln.rstrip() for ln in m.group(1).strip("\n").splitlines()]


def test_the_documented_start_up_sequence_is_what_the_code_sends():
    frames = capture()
    assert _doc_block("startup-frames") == startup_block(frames)
    assert _doc_block("startup-words") == words_block(frames)


def test_the_documented_control_word_table_is_what_the_valve_does():
    table = [ln for ln in _doc_block("control-words") if re.match(r"\| \d", ln)]
    assert table == word_table()


if __name__ == "__main__":
    got = capture()
    for name, block in (("startup-frames", startup_block(got)),
                        ("startup-words", words_block(got)), ("control-words", word_table())):
        print(f"<!-- {name} -->")
        print("\n".join(block))
        print(f"<!-- /{name} -->\n")
