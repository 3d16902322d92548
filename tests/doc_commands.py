"""The commands of README.md and docs/*.md, found in their code blocks, and what the
doc-command test (tests/test_doc_commands.py) does with each.

A command is a line of a ``sh`` / ``bash`` block, a ``$ `` line of any block, or a line of
an untagged block that starts like one (``ehs-rt``, ``ehs-plant``, ``tools/...``,
``python``, ``sudo``, ``candump``; ``ehs-rt run: error: ...`` is output). A trailing
backslash joins lines; a trailing ``# comment`` is dropped, ``# exit N`` in it is the exit
code the command is documented with. Inline commands in the text are not collected.

Each command gets the first rule of ``RULES`` it matches: run here in the host suite
(``host``), run in the end-to-end suite (``slow``: real time or tens of seconds), a
``synopsis`` (placeholders: only its program and subcommand are checked), or ``not here``
with the reason. A command no rule matches runs in the host suite; a new doc command that
cannot run here needs a rule with its reason, and fails the test until it has one.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)
_COMMAND_START = re.compile(
    r"^(sudo )?(ehs-rt|ehs-plant|tools/[\w.-]+|python3?|\.venv/bin/python|candump|\.)( |$)")
_OUTPUT = re.compile(r"^(ehs-rt|ehs-plant|tools/[\w.-]+)( [\w-]+)?: ")


@dataclass(frozen=True)
class DocCommand:
    """One command as a doc shows it."""

    doc: str        #: the file, relative to the repository
    line: int       #: its first line in that file
    text: str       #: the command without its comment
    exit_code: int  #: the documented exit code (0 unless the comment says "exit N")

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}: {self.text[:60]}"


def _commands_of(doc: Path) -> list[DocCommand]:
    text = doc.read_text()
    found = []
    for block in _FENCE.finditer(text):
        lang, body = block.group(1), block.group(2)
        if lang not in ("sh", "bash", "console", "shell", ""):
            continue
        first = text.count("\n", 0, block.start(2)) + 1
        lines = body.split("\n")
        i = 0
        while i < len(lines):
            start, line = i, lines[i]
            while line.endswith("\\") and i + 1 < len(lines):
                i += 1
                line = line[:-1] + " " + lines[i].strip()
            i += 1
            s = line.strip()
            if s.startswith("$ "):
                s = s[2:]
            elif lang == "console" or (lang == "" and (not _COMMAND_START.match(s)
                                                       or _OUTPUT.match(s))):
                continue
            if not s or s.startswith("#"):
                continue
            command, comment = _split_comment(s)
            m = re.search(r"\bexit (\d+)\b", comment)
            found.append(DocCommand(str(doc.relative_to(ROOT)), first + start, command,
                                    int(m.group(1)) if m else 0))
    return found


def _split_comment(s: str) -> tuple[str, str]:
    """(command, comment) of a shell line: the first ``#`` outside quotes after a blank."""
    quote = ""
    for i, ch in enumerate(s):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or s[i - 1].isspace()):
            return s[:i].rstrip(), s[i + 1:].strip()
    return s, ""


def doc_commands() -> list[DocCommand]:
    """Every command of README.md and docs/*.md, in order; one written twice (the same
    text, in another doc) once, at its first place."""
    seen: set[str] = set()
    out = []
    for c in (c for doc in DOCS for c in _commands_of(doc)):
        if c.text not in seen:
            seen.add(c.text)
            out.append(c)
    return out


SOCKETCAN = ("kernel SocketCAN (vcan0 / can0), which this machine's kernel lacks: the vcan "
             "suite runs these paths in the micro-VM (tests/vcan/, docs/vcan.md)")

#: (pattern searched in the command, verdict, why), first match wins
RULES: list[tuple[str, str, str]] = [
    (r"-i socketcan|-c v?can\d|\bcandump\b|^sudo ip |^ip |vcan-up",
     "not here", SOCKETCAN),
    (r"^sudo ", "not here", "root's real-time privileges (SCHED_FIFO 80): by hand on a rig, "
     "docs/realtime.md has its figures"),
    (r"^tools/(test|soak|mutate|seam-mutations|vcan-vm|lint|check-packaging)\b|^python -m pytest\b",
     "not here", "a test runner: the suites this test belongs to, or minutes to an hour of "
     "them (the lead's and CI's tools/test runs them)"),
    (r"--storage postgresql://", "not here", "an RDB server"),
    (r"^\. \.venv/bin/activate$", "not here", "it changes the calling shell (checked: the "
     "virtual environment the tests run in has bin/activate)"),
    (r"^ehs-rt tune\b", "not here", "a 1-3 min Optuna search on a rig's identified.toml: "
     "tests/test_commission_tune.py runs it end to end on examples/rig.toml"),
    (r"--config (identified|tuned)\.toml", "not here", "it reads what the commands before it "
     "write: identify on a rig, then tune's 1-3 min search (the commissioning tests run "
     "that sequence end to end)"),
    (r"\[-|\|[a-z]|\bNAME\b|\bFILE\b|\bDIR\b", "synopsis", "placeholders: a synopsis"),
    (r"^tools/demo\b|^ehs-rt demo\b(?!.*--lockstep)|^ehs-rt bench jitter\b"
     r"|^ehs-rt identify --emulate\b"
     r"|^tools/golden-spread\b|^python tests/golden\.py",
     "slow", "real time, or tens of seconds"),
]


def verdict(command: DocCommand) -> tuple[str, str]:
    """(``host`` / ``slow`` / ``synopsis`` / ``not here``, why) for ``command``."""
    for pattern, what, why in RULES:
        if re.search(pattern, command.text):
            return what, why
    return "host", "runs here in seconds"


def argv(command: DocCommand) -> list[str]:
    """The command's words (shell quoting resolved)."""
    return shlex.split(command.text)
