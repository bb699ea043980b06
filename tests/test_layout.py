"""The layout rules of docs/architecture.md, checked on the source (AST), not by convention.

- no import cycle among the project's modules (function-local imports count too);
- one ray caster: only ``online/raycast/onesided.py`` casts rays (Open3D ``cast_rays``; distance
  queries are not casts), in the package, the benchmarks and the tests;
- no work-directory path spelled outside ``pipeline/engine/workdir.py``;
- ``BACKGROUND`` defined once;
- every name a module lists in ``__all__`` is defined or imported at its top level.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.conftest import ROOT

PACKAGES = ("online", "pipeline")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = p
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the project modules it imports (``from pkg import sub`` → ``pkg.sub``)."""
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    deps.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_among_project_modules():
    found = cycles(import_graph(_modules()))
    assert found == [], f"import cycles: {found}"


def test_online_imports_no_pipeline():
    graph = import_graph(_modules())
    bad = {
        m: sorted(d for d in deps if d.startswith("pipeline"))
        for m, deps in graph.items()
        if m.startswith("online")
    }
    assert not {m: d for m, d in bad.items() if d}


def _sources():
    for pkg in PACKAGES + ("benchmarks", "tests"):
        for p in (ROOT / pkg).rglob("*.py"):
            yield p, p.read_text()


def test_one_ray_caster():
    users = sorted(
        str(p.relative_to(ROOT))
        for p, text in _sources()
        if ".cast_rays(" in text and p.name != "test_layout.py"
    )
    assert users == ["online/raycast/onesided.py"], users


def test_no_work_directory_path_outside_workdir():
    spelled = re.compile(
        r'"(objects|ingest|manifest\.json|workflow\.yaml|last_run\.json|\.lock|'
        r'source\.json|clean_report\.json|done\.json)"'
    )
    hits = []
    for p, text in _sources():
        rel = str(p.relative_to(ROOT))
        if not rel.startswith("pipeline/") or rel == "pipeline/engine/workdir.py":
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if spelled.search(line) and "/ " in line:  # a path built from the name
                hits.append(f"{rel}:{i}: {line.strip()}")
    assert hits == [], "\n".join(hits)


def test_background_is_defined_once():
    defs = [
        str(p.relative_to(ROOT))
        for p, text in _sources()
        if re.search(r"^BACKGROUND\s*=", text, re.M)
    ]
    assert defs == ["online/ids.py"], defs


def _top_level_names(tree: ast.Module) -> set[str]:
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                names.update(n.id for n in ast.walk(t) if isinstance(n, ast.Name))
    return names


def _exported(tree: ast.Module) -> list[str]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return [e.value for e in node.value.elts if isinstance(e, ast.Constant)]
    return []


def test_every_exported_name_exists():
    missing = []
    for name, path in _modules().items():
        tree = ast.parse(path.read_text())
        have = _top_level_names(tree)
        missing += [f"{name}.{n}" for n in _exported(tree) if n not in have]
    assert not missing, f"listed in __all__ but not defined or imported: {missing}"
