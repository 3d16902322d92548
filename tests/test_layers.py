"""The layers as import contracts (``[tool.importlinter]`` in pyproject.toml, described in
docs/design.md): ``lint-imports`` passes on this tree, so a new import across a layer fails
here; and the contracts are live: without their ``ignore_imports`` (today's known
violations, each a real import) they break, naming each of those imports."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"


def _lint(config: Path) -> subprocess.CompletedProcess:
    """lint-imports on this tree (its packages first on the path) with ``config``."""
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def _contracts() -> list[dict]:
    return tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"]


def _toml_list(values: list[str]) -> str:
    return "[" + ", ".join(f'"{v}"' for v in values) + "]"


def test_lint_imports_passes():
    res = _lint(PYPROJECT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout
    # the contracts of the layer table (physics/control, timing, CAN, emulator, runtime, CLI)
    assert len(_contracts()) == 6


def test_contracts_break_without_their_known_violations(tmp_path):
    """Each ignore line is an import of today's layout that the move of issue 13 part 1
    removes; with none of them ignored, every contract that has some breaks on exactly
    those imports."""
    top = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]
    lines = ["[tool.importlinter]", f"root_packages = {_toml_list(top['root_packages'])}", ""]
    ignored: list[str] = []
    for c in _contracts():
        ignored += c.get("ignore_imports", [])
        lines += ["[[tool.importlinter.contracts]]", f'name = "{c["name"]}"',
                  f'type = "{c["type"]}"',
                  f"source_modules = {_toml_list(c['source_modules'])}",
                  f"forbidden_modules = {_toml_list(c['forbidden_modules'])}", ""]
    assert ignored, "no known violations left: delete this test's premise, not the contracts"
    cfg = tmp_path / "contracts.toml"
    cfg.write_text("\n".join(lines))
    res = _lint(cfg)
    assert res.returncode != 0, res.stdout
    with_ignores = sum(1 for c in _contracts() if c.get("ignore_imports"))
    assert f"{with_ignores} broken" in res.stdout, res.stdout
    for edge in ignored:
        assert edge in res.stdout, f"{edge} is ignored but not imported: delete the line"
