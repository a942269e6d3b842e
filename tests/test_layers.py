"""The house reads like its data flow: imports only go down the layer order of docs/ARCHITECTURE.md.

The layers are read from the ``layers`` block of docs/ARCHITECTURE.md, so the picture there and
this test cannot disagree. Every import of the library's own modules counts, at module level and
inside functions. Checked: no import goes up a layer; no import cycle between modules or between
the library's packages; no import of another module's private (``_``) names; function-local
imports of the library's own modules are few, each with a comment saying why.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_LOCAL_IMPORTS = 15


def _layers() -> dict[str, int]:
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    block = re.search(r"```layers\n(.*?)```", text, re.S)
    assert block, "docs/ARCHITECTURE.md has no ```layers block"
    out = {}
    for line in block.group(1).splitlines():
        parts = line.split("#")[0].split()
        if parts:
            for room in parts[1:]:
                out[room] = int(parts[0])
    return out


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports():
    """(importer module, imported module, names, lineno, local, source line, previous line) for
    every import of the library's own modules."""
    out = []
    for path in sorted([*ROOT.glob("trophies_graph/**/*.py"), *ROOT.glob("factors/**/*.py")]):
        mod = _module(path)
        src = path.read_text()
        lines = src.splitlines()
        tree = ast.parse(src)
        local = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                 for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                target = node.module or ""
                if node.level:
                    base = mod.split(".")[:len(mod.split(".")) - node.level + (path.name == "__init__.py")]
                    target = ".".join(base + ([node.module] if node.module else []))
                names = [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                target, names = node.names[0].name, []
            else:
                continue
            if target.split(".")[0] in ("trophies_graph", "factors"):
                out.append((mod, target, names, node.lineno, id(node) in local, lines[node.lineno - 1],
                            lines[node.lineno - 2] if node.lineno > 1 else ""))
    return out


def _room(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "factors":
        return "factors"
    return parts[1] if len(parts) > 1 else "trophies_graph"


@pytest.fixture(scope="module")
def imports():
    return _imports()


def test_every_room_has_a_layer(imports):
    layers = _layers()
    rooms = {_room(m) for m, *_ in imports} | {_room(t) for _, t, *_ in imports}
    missing = sorted(r for r in rooms if r not in layers and r != "trophies_graph")
    assert not missing, f"modules without a layer in docs/ARCHITECTURE.md: {missing}"


def test_imports_only_go_down(imports):
    layers = {**_layers(), "trophies_graph": 1}
    up = [f"{m}:{line} imports {t} (layer {layers[_room(t)]} > {layers[_room(m)]})"
          for m, t, _, line, *_ in imports if layers[_room(t)] > layers[_room(m)]]
    assert not up, "imports that go up the layer order:\n" + "\n".join(up)


def test_factors_depend_on_gtsam_and_numpy_only():
    bad = []
    for path in ROOT.glob("factors/**/*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            bad += [f"{path.name}: {n}" for n in names if n.split(".")[0] not in
                    ("gtsam", "numpy", "factors", "__future__", "typing", "dataclasses", "math")]
    assert not bad, bad


def test_no_import_cycles(imports):
    g = nx.DiGraph()
    pkg = nx.DiGraph()
    for m, t, names, *_ in imports:
        # ``from package import module`` imports the module
        targets = [f"{t}.{n}" if (ROOT / Path(*t.split(".")) / f"{n}.py").exists() else t for n in names] or [t]
        for tt in targets:
            if tt != m:
                g.add_edge(m, tt)
            a, b = _room(m), _room(tt)
            if a != b:
                pkg.add_edge(a, b)
    cycles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert not cycles, f"module import cycles: {cycles}"
    cycles = [sorted(c) for c in nx.strongly_connected_components(pkg) if len(c) > 1]
    assert not cycles, f"package import cycles: {cycles}"


def test_no_private_names_imported_from_other_modules(imports):
    bad = [f"{m}:{line} imports {n} from {t}" for m, t, names, line, *_ in imports for n in names
           if n.startswith("_") and not n.startswith("__") and t != m]
    assert not bad, "\n".join(bad)


def test_function_local_imports_are_few_and_explained(imports):
    local = [(m, t, line, src, prev) for m, t, _, line, is_local, src, prev in imports if is_local]
    assert len(local) <= MAX_LOCAL_IMPORTS, f"{len(local)} function-local imports: " + \
        ", ".join(f"{m}:{line}" for m, _, line, *_ in local)
    unexplained = [f"{m}:{line} ({t})" for m, t, line, src, prev in local
                   if "#" not in src and not prev.strip().startswith("#")]
    assert not unexplained, "function-local imports without a reason: " + ", ".join(unexplained)
