"""The package's import graph: no cycles, and no import up the stage order.

Every module of ``lyapunov_policy`` is parsed (not imported); each ``import`` statement
anywhere in it, inside functions too, is an edge. A module may import its own stage and the
stages before it, never a later one, and nothing imports the package root (``_version.py`` holds
the version), so the root ``__init__`` can re-export every stage.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import lyapunov_policy

PACKAGE = Path(lyapunov_policy.__file__).parent
ROOT = "lyapunov_policy"

# Pipeline order; the small cross-cutting modules at the top of the package come first.
STAGES = (
    ("_version", "errors", "limits", "log", "settings", "files", "numerics", "parallel", "policy"),
    ("scene",),
    ("demos",),
    ("learning",),
    ("avoidance",),
    ("evaluation",),
    ("guarantees",),
    ("arm",),
    ("deploy",),
    ("control",),
    ("plotting",),
    ("experiments",),
    ("cli",),
)
RANK = {name: rank for rank, names in enumerate(STAGES) for name in names}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([ROOT, *parts])] = path
    return out


MODULES = _modules()


def _resolve(module: str, name: str | None) -> str:
    """The module an import names: ``from a.b import c`` is ``a.b.c`` when that is a module."""
    if name is not None and f"{module}.{name}" in MODULES:
        return f"{module}.{name}"
    return module


def _imports(path: Path, this: str) -> list[tuple[int, str]]:
    """(line, imported own module) for every import statement in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == ROOT]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = this.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module.split(".")[0] != ROOT:
                continue
            found += [(node.lineno, _resolve(module, a.name)) for a in node.names]
    return found


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _graph() -> dict[str, set[str]]:
    return {m: {t for _, t in _imports(p, m) if t in MODULES} for m, p in MODULES.items()}


def test_every_module_belongs_to_a_stage() -> None:
    unknown = sorted({s for m in MODULES if (s := _stage(m)) is not None and s not in RANK})
    assert not unknown, f"modules outside the stage table: {unknown} (add them to STAGES)"


def test_no_module_imports_the_package_root() -> None:
    bad = [
        f"{path.relative_to(PACKAGE)}:{line}"
        for module, path in MODULES.items()
        if module != ROOT
        for line, target in _imports(path, module)
        if target == ROOT
    ]
    assert not bad, f"import of the package root (use lyapunov_policy._version etc.): {bad}"


def test_no_import_goes_up_the_stage_order() -> None:
    bad = []
    for module, path in MODULES.items():
        stage = _stage(module)
        if stage is None:  # the root re-exports every stage
            continue
        for line, target in _imports(path, module):
            other = _stage(target)
            if other is not None and RANK[other] > RANK[stage]:
                bad.append(f"{path.relative_to(PACKAGE)}:{line} ({stage}) imports {target}")
    assert not bad, "imports up the stage order:\n" + "\n".join(bad)


def test_no_import_cycles() -> None:
    graph = _graph()
    # Tarjan's strongly connected components; any component of more than one module (or a
    # module importing itself) is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    # The root __init__ re-exports from the stages; it is in a cycle only if a stage imports it,
    # which test_no_module_imports_the_package_root reports.
    assert not cycles, f"import cycles: {cycles}"


def test_no_own_import_is_guarded_as_optional() -> None:
    """A missing module of the package itself is a broken install: never skip it silently."""
    bad = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Try):
                continue
            catches_import = any(
                isinstance(h.type, ast.Name) and h.type.id in {"ImportError", "ModuleNotFoundError"}
                for h in node.handlers
            )
            own = [
                n.lineno
                for stmt in node.body
                for n in ast.walk(stmt)
                if isinstance(n, ast.ImportFrom)
                and (n.level > 0 or (n.module or "").split(".")[0] == ROOT)
            ]
            if catches_import and own:
                bad.append(f"{path.relative_to(PACKAGE)}:{own[0]}")
    assert not bad, f"imports of the package's own modules guarded by except ImportError: {bad}"


@pytest.mark.parametrize("name", sorted(lyapunov_policy.__all__))
def test_every_public_name_resolves(name: str) -> None:
    assert getattr(lyapunov_policy, name) is not None
