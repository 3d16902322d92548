"""Rules of the code's shape that a reader relies on (docs/design.md, "Reading the code"):
the cycle reads as its six steps, no function takes a dozen loose parameters, the
recorded row is written by column name, the loop and its classes stay small, and no
module reads another one's private attributes."""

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
#: the most lines of ehs_rt/runtime/loop.py, attributes of ControlLoop, of any class
MAX_LOOP_LINES, MAX_LOOP_ATTRIBUTES, MAX_CLASS_ATTRIBUTES = 400, 40, 50
#: library code (tests may look inside what they test)
LIBRARY = ("ehs_rt", "firmware_sim", "tools")
#: private names of other libraries read on purpose: argparse has no public way to walk
#: a parser's subcommands (ehs_rt.cli's help rendering); os._exit is the documented exit
#: of a forked worker; Optuna has no public call that fails a trial another process
#: left RUNNING (ehs_rt.commission.study's clean-up of a killed worker's trials)
FOREIGN_PRIVATE = {"_SubParsersAction", "_actions", "_choices_actions", "_exit", "_storage",
                   "_trial_id"}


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


def _classes(packages=PACKAGES):
    for pkg in packages:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ClassDef):
                    yield path.relative_to(ROOT), node


def instance_attributes(cls: ast.ClassDef) -> set[str]:
    """Names a class's methods assign on ``self`` (``self.x = ...``, ``self.a, self.b =``,
    ``self.x += ...``, ``self.x: int = ...``)."""
    names = set()
    for fn in cls.body:
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            targets = []
            if isinstance(node, ast.Assign):
                targets = node.targets
            elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
                targets = [node.target]
            for t in targets:
                for e in ast.walk(t):
                    if isinstance(e, ast.Attribute) and isinstance(e.value, ast.Name) \
                            and e.value.id == "self":
                        names.add(e.attr)
    return names


def test_the_loop_is_small():
    path = ROOT / "ehs_rt" / "runtime" / "loop.py"
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LOOP_LINES, f"ehs_rt/runtime/loop.py is {lines} lines"
    (cls,) = [c for p, c in _classes(("ehs_rt",)) if c.name == "ControlLoop"]
    attrs = instance_attributes(cls)
    assert len(attrs) <= MAX_LOOP_ATTRIBUTES, f"ControlLoop has {len(attrs)}: {sorted(attrs)}"


def test_no_class_has_more_than_fifty_attributes():
    over = [f"{path}:{cls.lineno} {cls.name} has {len(instance_attributes(cls))}"
            for path, cls in _classes() if len(instance_attributes(cls)) > MAX_CLASS_ATTRIBUTES]
    assert not over, "split it by the peer it talks to:\n" + "\n".join(over)


def test_the_attribute_count_sees_every_assignment():
    cls = ast.parse("class C:\n def __init__(self):\n  self.a = 1\n  self.b, self.c = 2, 3\n"
                    "  self.d: int = 4\n def f(self):\n  self.e += 1\n  x.f = 2\n").body[0]
    assert instance_attributes(cls) == {"a", "b", "c", "d", "e"}


def _own_names(tree: ast.Module) -> set[str]:
    """Attribute names a module defines itself: assigned on any object, ``__slots__``,
    functions and classes, module-level names."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__slots__" for t in node.targets):
            own |= {e.value for e in ast.walk(node.value) if isinstance(e, ast.Constant)}
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                own |= {e.id for e in ast.walk(t) if isinstance(e, ast.Name)}
    return own


def foreign_private_reads(source: str) -> list[str]:
    """``obj._name`` reads in ``source`` of a private name it does not define itself
    (``self`` / ``cls`` and dunders aside)."""
    tree = ast.parse(source)
    own = _own_names(tree)
    return [f"{node.lineno}: {ast.unparse(node)}" for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr.startswith("_")
            and not node.attr.startswith("__") and node.attr not in own
            and node.attr not in FOREIGN_PRIVATE
            and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))]


def test_no_module_reads_another_ones_private_attributes():
    """The seams are public names: a strategy or a peer that reads ``loop._rx`` is a
    circle no import contract can see."""
    found = []
    for pkg in LIBRARY:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found += [f"{path.relative_to(ROOT)}:{hit}"
                      for hit in foreign_private_reads(path.read_text())]
    assert not found, "make it public or move the code to its owner:\n" + "\n".join(found)


def test_the_private_read_check_sees_one():
    src = "class A:\n    def __init__(self):\n        self._mine = 1\n" \
          "def f(loop, a):\n    return loop._rx, a._mine, loop.__dict__\n"
    assert foreign_private_reads(src) == ["5: loop._rx"]
