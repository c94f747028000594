"""The package's imports run one way (issue 14): a static import graph, checked against layers.

Every ``import`` / ``from ... import`` of a ``hoflow`` module anywhere in a file counts, the
lazy ones inside functions included (a lazy upward import is still upward). ``ALLOWED`` names,
for each top-level area, the areas it may import; the test fails on any other edge and on any
import circle between modules.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

import hoflow

ROOT = Path(hoflow.__file__).parent
_BASE = {"errors", "utils", "version"}
_CORE = _BASE | {"rotations", "config", "checkpoints"}
_GEOM = _CORE | {"geometry", "hands"}
_DATA = _GEOM | {"data"}
# area -> areas it may import (itself always allowed). The chain, from the ground up:
#   errors, utils <- rotations, config, checkpoints <- geometry, hands <- data
#   <- models, metrics, viz, refine <- synth, sampling <- pipeline, training <- commands <- cli
ALLOWED: dict[str, set[str]] = {
    "version": set(),
    "errors": set(),
    "utils": {"errors"},
    "rotations": _BASE,
    "config": _BASE,
    "checkpoints": _BASE | {"config"},
    "geometry": _CORE,
    "hands": _CORE | {"geometry"},
    "data": _GEOM,
    "models": _DATA,
    "metrics": _DATA,
    "viz": _DATA | {"metrics"},
    "synth": _DATA | {"metrics"},
    "sampling": _DATA | {"models"},
    "refine": _DATA,
    "evaluator": _DATA | {"models", "metrics", "synth"},   # text-motion evaluator (issue 16)
    "pipeline": _DATA | {"models", "sampling", "metrics", "viz", "refine", "evaluator"},
    "training": _DATA | {"models", "sampling", "metrics", "synth", "refine", "evaluator"},
    "commands": _DATA | {"models", "sampling", "metrics", "viz", "synth", "pipeline",
                         "training", "refine", "evaluator"},
    "cli": _BASE | {"commands"},
    "__main__": {"cli"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the hoflow modules it imports (package ``__init__`` modules as nodes)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = defaultdict(set)
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            graph[mod].update(n for n in names if n in files and n != mod)
    return graph


def area(mod: str) -> str:
    """``hoflow.data.store`` -> ``data``; the package root itself -> ``hoflow``."""
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "hoflow"


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import against ``ALLOWED`` (the root facade exempt)."""
    return sorted(f"{a} -> {b}" for a, bs in graph.items() for b in bs
                  if area(a) != "hoflow" and area(b) != "hoflow"
                  and area(b) not in ALLOWED.get(area(a), set()) | {area(a)})


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return circles


def test_every_area_is_layered():
    areas = {area(m) for m in import_graph()} - {"hoflow"}
    assert areas <= set(ALLOWED), f"new top-level modules need a layer: {areas - set(ALLOWED)}"


def test_no_upward_import():
    bad = upward_imports(import_graph())
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_no_import_circle():
    circles = import_circles(import_graph())
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


def test_nothing_imports_the_package_root():
    # the root (``hoflow/__init__.py``) is the facade on top: it names ``Pipeline`` lazily, so
    # a module importing it (e.g. for ``__version__``: use ``hoflow.version``) would close a
    # circle through the pipeline
    users = sorted(m for m, bs in import_graph().items() if "hoflow" in bs)
    assert not users, users


def test_checker_sees_planted_violations(tmp_path, monkeypatch):
    # the checks can fail: a fake package where data lazily imports models, and models data
    pkg = tmp_path / "hoflow"
    (pkg / "data").mkdir(parents=True)
    (pkg / "models").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("def f():\n    from hoflow.models import m\n")
    (pkg / "models" / "__init__.py").write_text("")
    (pkg / "models" / "m.py").write_text("from ..data import f\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", pkg)
    g = import_graph()
    assert upward_imports(g) == ["hoflow.data -> hoflow.models", "hoflow.data -> hoflow.models.m"]
    assert import_circles(g) == [["hoflow.data", "hoflow.models.m"]]
