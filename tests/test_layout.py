"""The layout rules of docs/architecture.md, checked on the source (AST), not by convention.

- no import cycle among the project's modules (function-local imports count too);
- one ray caster: only ``online/raycast/onesided.py`` casts rays (Open3D ``cast_rays``; distance
  queries are not casts), in the package, the benchmarks and the tests;
- no work-directory path spelled outside ``pipeline/engine/workdir.py``;
- ``BACKGROUND`` defined once;
- every name a module lists in ``__all__`` is defined or imported at its top level;
- no module over 500 lines (packages, benchmarks, tests);
- the mapping loop (``online/mapping/mapper.py``) tells no kind of track apart by type or id:
  no ``isinstance``, no ``== BACKGROUND`` (:mod:`online.mapping.tracks` does);
- no ``argparse.Namespace`` below ``online/mapping/cli.py`` in the mapping wing;
- a sequence is opened in one place, :func:`online.sequences.open_sequence` (no reader class
  constructed by the commands, no layout marker tested outside ``online/sequences``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.conftest import ROOT

PACKAGES = ("online", "pipeline")
TREE = (*PACKAGES, "benchmarks", "tests")


def _modules(pkgs=PACKAGES) -> dict[str, Path]:
    out = {}
    for pkg in pkgs:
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


def test_no_import_cycle_anywhere_in_the_tree():
    """Packages, benchmarks and tests alike (a benchmark importing another that imports it
    back is a cycle too)."""
    found = cycles(import_graph(_modules(TREE)))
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
    for pkg in TREE:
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


def test_no_module_over_500_lines():
    long = {
        str(p.relative_to(ROOT)): n for p, text in _sources() if (n := len(text.splitlines())) > 500
    }
    assert not long, f"split these: {long}"


def test_the_mapping_loop_does_not_dispatch_on_kinds():
    text = (ROOT / "online/mapping/mapper.py").read_text()
    tree = ast.parse(text)
    calls = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, "id", None) in ("isinstance", "type")
    ]
    compares = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Compare)
        and any(isinstance(c, ast.Name) and c.id == "BACKGROUND" for c in n.comparators)
    ]
    assert calls == [] and compares == [], (calls, compares)


def test_no_namespace_below_the_mapping_cli():
    """argparse stays in the command-line layer (``cli.py`` and its flag groups,
    ``cliargs.py``): the rest of online/mapping takes configs."""
    users = sorted(
        str(p.relative_to(ROOT))
        for p in (ROOT / "online/mapping").rglob("*.py")
        if p.name not in ("cli.py", "cliargs.py")
        and re.search(r"\bargparse\b|\bNamespace\b|\bargs\.", p.read_text())
    )
    assert users == [], users


def test_sequences_are_opened_in_one_place():
    """Outside ``online/sequences`` no command constructs a reader or tests a layout's marker
    file; the tests and benchmarks may (they write and read sequences of their own)."""
    pattern = re.compile(
        r'\b(VmapReplicaSequence|ScanNetSequence)\(|"intrinsic_depth\.txt"|is_niceslam_replica\('
    )
    hits = []
    for p, text in _sources():
        rel = str(p.relative_to(ROOT))
        if rel.startswith(("online/sequences/", "tests/", "benchmarks/")):
            continue
        hits += [
            f"{rel}:{i}" for i, line in enumerate(text.splitlines(), 1) if pattern.search(line)
        ]
    assert hits == [], hits
