"""No import cycle among the project's own modules (``envs``, ``learn``, ``eval``, ``bench``), read from their
source with ``ast``: a cycle makes a module's contents depend on which of its partners was imported first.

Every import counts, wherever it stands (a function body, an ``if __name__ == "__main__"`` block): an import
deferred into a function hides a cycle, it does not remove it. A package is the module of its ``__init__.py``;
``from package import name`` imports the submodule ``package.name`` where there is one, else the package itself.
A module's own parent packages are edges only where it takes a name from one (``from learn.crl import Agent`` in
``learn/crl/train.py``): Python runs them first anyway, so ``import learn.crl.x`` inside ``learn.crl`` is none.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "learn", "eval", "bench")


def project_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of :data:`PACKAGES`."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules that ``module`` imports (see the module docstring)."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [(alias.name, False) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = _resolve(module, is_package, node.level, node.module)
            targets = [(f"{source}.{a.name}", False) if f"{source}.{a.name}" in modules else (source, True)
                       for a in node.names]  # fmt: skip
        else:
            continue
        for target, takes_name in targets:
            while target and target not in modules:  # the longest module of a dotted name
                target = target.rpartition(".")[0]
            if target and target != module and (takes_name or not module.startswith(target + ".")):
                found.add(target)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or ``None``."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_imports_resolve_submodules_and_skip_parents(tmp_path):
    modules = {"p": tmp_path / "p/__init__.py", "p.a": tmp_path / "p/a.py", "p.b": tmp_path / "p/b.py"}
    (tmp_path / "p").mkdir()
    modules["p.a"].write_text("from p import b\nfrom . import b as c\nimport p.b\nfrom p.b import x\nimport p\n")
    assert imports_of("p.a", modules["p.a"], modules) == {"p.b"}
    modules["p.b"].write_text("from p import name\n")  # a name of the package: its __init__ runs first
    assert imports_of("p.b", modules["p.b"], modules) == {"p"}
    modules["p"].write_text("from .a import y\nfrom p import b\n")
    assert imports_of("p", modules["p"], modules) == {"p.a", "p.b"}


def test_no_import_cycle_among_the_project_modules():
    modules = project_modules()
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
