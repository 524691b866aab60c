"""The public API is fully annotated: every parameter and the return of every public function and method.

The public API is the names in each module's ``__all__``; for a class named there, its methods that do not
start with ``_``, and ``__init__`` and ``__call__``. Every parameter needs a type (``self``/``cls`` of a
method excepted; ``*args`` and ``**kwargs`` included) and every function a return type (``__init__``
excepted). Read from the source with ``ast``; nothing is imported, so the simulator's modules are checked
without SAPIEN.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = (ROOT / "torchrl_pp", ROOT / "envs")
# links of an installed layout inside the package, if any: their files are checked where they live
LINKS = ("envs", "recipes")


def sources() -> list[Path]:
    out = []
    for folder in FOLDERS:
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder)
            if folder.name == "torchrl_pp" and rel.parts and rel.parts[0] in LINKS:
                continue
            out.append(path)
    return out


def public_names(tree: ast.Module) -> set[str] | None:
    """The module's ``__all__`` (``None``: it has none, or not a literal one)."""
    names = None
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets) and node.value is not None:
            try:
                names = set(ast.literal_eval(node.value))
            except ValueError:
                pass
    return names


def missing(fn: ast.FunctionDef | ast.AsyncFunctionDef, *, method: bool) -> list[str]:
    """What a signature lacks: parameter names (``*args``/``**kwargs`` starred) and ``->`` for the return."""
    a = fn.args
    bad = []
    for i, p in enumerate(a.posonlyargs + a.args + a.kwonlyargs):
        if i == 0 and method and p.arg in ("self", "cls"):
            continue
        if p.annotation is None:
            bad.append(p.arg)
    for star, p in (("*", a.vararg), ("**", a.kwarg)):
        if p is not None and p.annotation is None:
            bad.append(star + p.arg)
    if fn.returns is None and fn.name != "__init__":
        bad.append("->")
    return bad


def unannotated(path: Path) -> list[str]:
    """``file:line name(what is missing)`` for each public signature of a file without full annotations."""
    tree = ast.parse(path.read_text())
    names = public_names(tree)
    if names is None:
        return []
    rel = path.relative_to(ROOT)
    out = []

    def check(fn, owner: str = "") -> None:
        bad = missing(fn, method=bool(owner))
        if bad:
            out.append(f"{rel}:{fn.lineno} {owner}{fn.name}({', '.join(bad)})")

    funcs = (ast.FunctionDef, ast.AsyncFunctionDef)
    for node in tree.body:
        if isinstance(node, funcs) and node.name in names:
            check(node)
        elif isinstance(node, ast.ClassDef) and node.name in names:
            for m in node.body:
                if isinstance(m, funcs) and (not m.name.startswith("_") or m.name in ("__init__", "__call__")):
                    check(m, node.name + ".")
    return out


def test_the_public_api_is_fully_annotated():
    bad = [line for path in sources() for line in unannotated(path)]
    assert not bad, f"{len(bad)} public signatures lack annotations:\n" + "\n".join(bad)


def test_the_check_sees_the_api():
    """The check reads real modules and finds what it looks for."""
    files = {p.relative_to(ROOT).as_posix() for p in sources()}
    assert {"torchrl_pp/data/samples.py", "envs/cell.py", "torchrl_pp/nets/networks.py"} <= files
    tree = ast.parse("__all__ = ['f', 'C']\n"
                     "def f(a, *b: int, c: int = 1, **d): pass\n"
                     "def g(x): pass\n"
                     "class C:\n"
                     "    def __init__(self, x): pass\n"
                     "    def __call__(self, y: int) -> int: return y\n"
                     "    def m(self) -> None: pass\n"
                     "    def _private(self, z): pass\n"
                     "    @classmethod\n"
                     "    def make(cls, w: int): pass\n")
    assert public_names(tree) == {"f", "C"}
    f, _, cls = tree.body[1], tree.body[2], tree.body[3]
    assert missing(f, method=False) == ["a", "**d", "->"]
    init, call, m, _, make = cls.body
    assert missing(init, method=True) == ["x"]
    assert missing(call, method=True) == [] and missing(m, method=True) == []
    assert missing(make, method=True) == ["->"]
