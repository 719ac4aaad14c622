"""The package's shape: every import points one way, and only the sweep modules and the
trainable import Ray."""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "aesweep"
# The CLI defers its heavy imports (torch, Ray) to the command that needs them; the
# package's __init__ resolves its public names on first use; the fingerprint runs the
# numerics battery (torch, the nets) only when a fingerprint is made, so that `status`
# and a refused spec answer without them. Nowhere else. Their deferred imports count
# in the graph all the same: a deferred import must not close a circle either.
DEFERRING = {"cli", "__init__", "fingerprint"}


def aesweep_imports(tree: ast.AST) -> set[str]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("aesweep"):
            parts = node.module.split(".")
            if len(parts) > 1:
                out.add(parts[1])
            else:  # from aesweep import x: x is a module or a public name
                out |= {a.name for a in node.names if (PACKAGE / f"{a.name}.py").exists()}
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[1] for a in node.names if a.name.startswith("aesweep.")}
    return out


def module_trees() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text()) for p in sorted(PACKAGE.glob("*.py"))}


def test_imports_form_no_circle_and_none_is_hidden_in_a_function() -> None:
    graph: dict[str, set[str]] = {}
    for name, tree in module_trees().items():
        top = {n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)}
        graph[name] = set()
        for node in top:
            graph[name] |= aesweep_imports(ast.Module(body=[node], type_ignores=[]))
        graph[name].discard(name)
        nested = aesweep_imports(tree) - graph[name] - {name}
        assert name in DEFERRING or not nested, f"{name} imports {sorted(nested)} in a function"
        graph[name] |= nested
    order = list(graphlib.TopologicalSorter(graph).static_order())  # raises on a circle
    # The facts are the lowest layer: the registry imports no aesweep module.
    assert graph["registry"] == set() and order.index("registry") < order.index("config")


# The sweep modules: the connection, the search on Tune, running sweeps; and the trainable.
RAY_MODULES = {"cluster", "search", "sweep", "trainable"}


def test_only_the_trainable_and_the_sweep_modules_import_ray() -> None:
    for name, tree in module_trees().items():
        names = {
            a.name.split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.Import)
            for a in node.names
        } | {
            node.module.split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module
        }
        assert ("ray" in names) == (name in RAY_MODULES), name
