"""The layers as import contracts (``[tool.importlinter]`` in pyproject.toml, described in
docs/design.md): ``lint-imports`` passes on this tree with no ignored import, so a new
import across a layer fails here; and the contracts are live: a copy of the tree with one
forbidden import per contract breaks every one of them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"


def _lint(config: Path, tree: Path = ROOT) -> subprocess.CompletedProcess:
    """lint-imports on ``tree`` (its packages first on the path) with ``config``."""
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True))")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([sys.executable, "-c", code], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=300)


def _contracts() -> list[dict]:
    return tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"]


def test_lint_imports_passes():
    res = _lint(PYPROJECT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout
    # the layer table: physics/control, timing, CAN, the rig's tables, emulator, runtime, CLI;
    # and library code without argparse
    assert len(_contracts()) == 8


def test_no_contract_ignores_an_import():
    """Each exception of an earlier layout was removed by moving a module; none is left."""
    assert [c["name"] for c in _contracts() if c.get("ignore_imports")] == []


def _module_file(tree: Path, module: str) -> Path:
    path = tree.joinpath(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


def test_every_contract_breaks_on_an_import_it_forbids(tmp_path):
    """In a copy of the tree, each contract's first source module imports its first
    forbidden module: lint-imports names every contract broken."""
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
    for package in ("ehs_rt", "firmware_sim"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=ignore)
    for c in _contracts():
        target = _module_file(tmp_path, c["source_modules"][0])
        with target.open("a") as fh:
            fh.write(f"\nimport {c['forbidden_modules'][0]}  # a wrong import\n")
    config = tmp_path / "pyproject.toml"
    shutil.copy(PYPROJECT, config)
    res = _lint(config, tmp_path)
    assert res.returncode != 0, res.stdout
    assert f"{len(_contracts())} broken" in res.stdout, res.stdout
