"""Rules of the code's shape that a reader relies on (docs/design.md, "Reading the code"):
the cycle reads as its six steps, no function takes a dozen loose parameters, and the
recorded row is written by column name."""

from __future__ import annotations

import ast
from pathlib import Path

import ehs_rt.runtime.columns as columns

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ehs_rt", "firmware_sim", "tools", "tests")
#: the most parameters a function takes (self / cls not counted; numba kernels, which take
#: their arrays one by one, excepted)
MAX_PARAMS = 10
#: the most lines of ControlLoop.cycle (its docstring included)
MAX_CYCLE_LINES = 60


def _functions():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield path.relative_to(ROOT), node


def _n_params(fn: ast.FunctionDef) -> int:
    a = fn.args
    n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
    first = (a.posonlyargs + a.args)[:1]
    return n - 1 if first and first[0].arg in ("self", "cls") else n


def _is_kernel(fn: ast.FunctionDef) -> bool:
    return any("jit" in ast.unparse(d) for d in fn.decorator_list)


def test_no_function_takes_more_than_ten_parameters():
    over = [f"{path}:{fn.lineno} {fn.name}() takes {_n_params(fn)}"
            for path, fn in _functions() if _n_params(fn) > MAX_PARAMS and not _is_kernel(fn)]
    assert not over, "group them into a settings object:\n" + "\n".join(over)


def test_the_parameter_count_sees_a_long_signature():
    fn = ast.parse("def f(self, a, b, c, d, e, f, g, h, i, j, *, k=1, **kw): pass").body[0]
    assert _n_params(fn) == 12
    kernel = ast.parse("@njit(cache=True)\ndef k(a):\n    pass").body[0]
    assert _is_kernel(kernel)


def test_the_cycle_reads_as_its_steps():
    loop = ROOT / "ehs_rt" / "runtime" / "loop.py"
    tree = ast.parse(loop.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ControlLoop"]
    (cycle,) = [n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "cycle"]
    lines = cycle.end_lineno - cycle.lineno + 1
    assert lines <= MAX_CYCLE_LINES, f"ControlLoop.cycle is {lines} lines"


def test_every_column_has_its_index_constant():
    for i, name in enumerate(columns.COLUMNS):
        assert getattr(columns, "COL_" + name.upper()) == i, name
    constants = {k for k in vars(columns) if k.startswith("COL_")}
    assert len(constants) == len(columns.COLUMNS)


def test_the_row_is_written_by_name_only():
    """No ``row[<number>]`` in the loop: a position would silently shift with a column."""
    src = (ROOT / "ehs_rt" / "runtime" / "loop.py").read_text()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
                and node.value.id == "r":
            assert not isinstance(node.slice, ast.Constant), ast.unparse(node)
