"""Fixtures of the vcan suite: kernel interfaces a test may break (down, no queue) without
disturbing vcan0, which the other tests use. Creating them needs CAP_NET_ADMIN (root, as in
tools/vcan-vm); without it the test fails and says so."""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
from collections.abc import Callable, Iterator

import pytest

_ids = itertools.count()
_PATH = os.pathsep.join([os.environ.get("PATH", ""), "/usr/sbin", "/sbin"])


def _run(tool: str, *args: str) -> str:
    exe = shutil.which(tool, path=_PATH)
    if exe is None:
        pytest.fail(f"'{tool}' not found (install iproute2)", pytrace=False)
    res = subprocess.run([exe, *args], capture_output=True, text=True, timeout=30)
    if res.returncode != 0:
        raise RuntimeError(f"{tool} {' '.join(args)}: {res.stderr.strip()}")
    return res.stdout


def _ip(*args: str) -> str:
    return _run("ip", *args)


@pytest.fixture
def ip() -> Callable[..., str]:
    """``ip(*args)`` runs iproute2's ``ip``; returns stdout, raises RuntimeError on failure."""
    return _ip


@pytest.fixture
def tc() -> Callable[..., str]:
    """``tc(*args)`` runs iproute2's ``tc`` (traffic control), like :func:`ip`."""
    return lambda *args: _run("tc", *args)


@pytest.fixture
def scratch_vcan() -> Iterator[str]:
    """A fresh vcan interface (up, txqueuelen 1000) only this test uses; deleted after."""
    name = f"ehst{os.getpid() % 100000}x{next(_ids)}"[:15]
    try:
        _ip("link", "add", "dev", name, "type", "vcan")
    except RuntimeError as exc:
        pytest.fail(f"cannot create a scratch vcan interface ({exc}); this test needs "
                    "CAP_NET_ADMIN: run the vcan suite as root, e.g. sudo tools/vcan-vm -- "
                    "python -m pytest -m vcan", pytrace=False)
    try:
        _ip("link", "set", name, "txqueuelen", "1000", "up")
        yield name
    finally:
        _ip("link", "del", "dev", name)
