"""The layering rules of docs/architecture.md, read from the source with ``ast`` so that they stay true.

Every import counts (module level, inside functions, under ``TYPE_CHECKING``): a cycle through a lazy or a
type-only import is still two modules that each need the other.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# source directory -> import name (pyproject's package-dir)
PACKAGES = {"dpaftg_ctrl": "dpaftg_ctrl", "drivers": "dpaftg_ctrl.drivers", "safety": "dpaftg_ctrl.safety",
            "policies": "dpaftg_ctrl.policies"}
CLI = "dpaftg_ctrl.cli"
ENTRY = "dpaftg_ctrl.__main__"  # ``python -m dpaftg_ctrl``: the command line's other door
PARTS = ("dpaftg_ctrl.drivers", "dpaftg_ctrl.safety", "dpaftg_ctrl.policies")
MAX_LINES = 500
# generated tables: data written by a tool, not code to read (none today)
GENERATED: frozenset[str] = frozenset()


@cache
def modules() -> dict[str, Path]:
    out = {}
    for directory, package in PACKAGES.items():
        for path in sorted((ROOT / directory).rglob("*.py")):
            parts = list(path.relative_to(ROOT / directory).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([package, *parts])] = path
    return out


@cache
def tree(name: str) -> ast.Module:
    return ast.parse(modules()[name].read_text(), filename=str(modules()[name]))


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _owner(dotted: str) -> str | None:
    """The module of ours that an imported dotted name lives in (a module, or a name in a module)."""
    mods = modules()
    while dotted and dotted not in mods:
        dotted = dotted.rpartition(".")[0]
    return dotted or None


def _base(name: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    package = name if modules()[name].name == "__init__.py" else name.rpartition(".")[0]
    for _ in range(node.level - 1):
        package = package.rpartition(".")[0]
    return f"{package}.{node.module}" if node.module else package


@cache
def imports(name: str) -> tuple[tuple[str, int, tuple[str, ...]], ...]:
    """(imported module, line, names taken from it) for every import of ours in module ``name``."""
    out = []
    for node in ast.walk(tree(name)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno, ()) for a in node.names if _within(a.name, "dpaftg_ctrl")]
        elif isinstance(node, ast.ImportFrom):
            base = _base(name, node)
            if _within(base, "dpaftg_ctrl"):
                out.append((base, node.lineno, tuple(a.name for a in node.names)))
    return tuple(out)


@cache
def graph() -> dict[str, set[str]]:
    """Module -> the modules of ours it imports (a name imported from a package may be a submodule)."""
    out: dict[str, set[str]] = {}
    for name in modules():
        deps = set()
        for base, _, names in imports(name):
            targets = [_owner(f"{base}.{n}") for n in names] if names else [_owner(base)]
            deps |= {t for t in targets if t is not None and t != name}
        out[name] = deps
    return out


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    for root, deps in g.items():
        if root in index:
            continue
        work = [(root, iter(sorted(deps)))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def _is_main_guard(node: ast.AST) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def test_the_rules_see_the_whole_tree():
    """A guard against a rule passing because it looks at nothing."""
    mods = modules()
    assert len(mods) > 250 and {"dpaftg_ctrl.cell", "dpaftg_ctrl.drivers.sim.world", CLI} <= set(mods)
    g = graph()
    assert "dpaftg_ctrl.config.cell" in g["dpaftg_ctrl.cell"]
    assert "dpaftg_ctrl.runtime.tick" in g["dpaftg_ctrl.runtime.lockstep"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    assert _cycles(graph()) == []


def test_library_code_never_imports_the_cli():
    bad = [f"{name}:{line} imports {base}" for name in modules() if not _within(name, CLI) and name != ENTRY
           for base, line, _ in imports(name) if _within(base, CLI)]
    assert bad == []


def test_the_core_reaches_drivers_safety_and_policies_only_by_reference():
    """Core modules (the CLI included) name that code through ``dpaftg_ctrl.refs`` -- the registry's tables,
    the runtime's default shield -- and never import it (docs/architecture.md)."""
    bad = [f"{name}:{line} imports {base}" for name in modules() if not any(_within(name, p) for p in PARTS)
           for base, line, _ in imports(name) if any(_within(base, p) for p in PARTS)]
    assert bad == []


@pytest.mark.parametrize("part", PARTS)
def test_drivers_safety_and_policies_import_the_core_only(part):
    others = [p for p in PARTS if p != part]
    bad = [f"{name}:{line} imports {base}" for name in modules() if _within(name, part)
           for base, line, _ in imports(name) if any(_within(base, p) for p in others) or _within(base, CLI)]
    assert bad == []


def test_no_system_exit_outside_the_cli():
    """Library code raises errors (``errors.InputError`` for bad input); only the CLI decides the exit code.
    A module's own ``if __name__ == "__main__":`` block (a script entry point: an emulator, the bus bridge, a
    worker) may exit with its ``main()``'s status."""
    bad = []
    for name in modules():
        if _within(name, CLI) or name == ENTRY:
            continue
        guarded = {id(n) for top in tree(name).body if _is_main_guard(top) for n in ast.walk(top)}
        for node in ast.walk(tree(name)):
            if id(node) in guarded:
                continue
            if isinstance(node, ast.Name) and node.id == "SystemExit":
                bad.append(f"{name}:{node.lineno} SystemExit")
            elif (isinstance(node, ast.Attribute) and node.attr == "exit" and isinstance(node.value, ast.Name)
                  and node.value.id == "sys"):
                bad.append(f"{name}:{node.lineno} sys.exit")
    assert bad == []


def test_no_private_name_is_imported_from_another_package():
    """``from a.b import _x`` only from within package ``a`` (a module's private helpers are its package's)."""
    bad = []
    for name in modules():
        package = name if modules()[name].name == "__init__.py" else name.rpartition(".")[0]
        for base, line, names in imports(name):
            for n in names:
                target = _owner(f"{base}.{n}") or base
                if n.startswith("_") and not n.startswith("__") and target.rpartition(".")[0] != package \
                        and target != package:
                    bad.append(f"{name}:{line} imports {n} from {base}")
    assert bad == []


def test_no_source_file_is_longer_than_500_lines():
    files = [*modules().values(), *sorted((ROOT / "tools").glob("*.py"))]
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in files
            if str(p.relative_to(ROOT)) not in GENERATED and (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert long == []
