"""Imports run one way: the tree's layers, checked on the source (not on a running process)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pipeline"

#: package -> the project packages it may import (besides itself). The command line calls the
#: stages; the workflow composes track, model and report; render and track are siblings that
#: use the model and never each other; the model knows nothing of video, reports or the CLI.
ALLOWED = {
    "common": {"errors"},
    "errors": set(),
    "model": {"common", "errors"},
    "rig": {"common", "errors"},
    "render": {"common", "errors", "model", "rig"},
    "track": {"common", "errors", "model", "rig"},
    "camera": {"common", "errors", "model", "rig", "track"},
    "report": {"common", "errors", "rig"},
    "validation": {"common", "errors", "report"},
    "workflow": {"common", "errors", "model", "rig", "track", "report", "executor", "validation"},
    "design": {"common", "errors", "model", "executor", "report"},
    "executor": {"common", "errors"},
    "bench": {"common", "errors", "model", "rig", "render", "track", "report", "workflow", "executor",
              "camera", "design", "validation"},
}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pipeline"):
            mods = [node.module] if node.module != "pipeline" else [f"pipeline.{a.name}" for a in node.names]
            out += [(m, node.lineno) for m in mods]
        elif isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.startswith("pipeline.")]
    return out


def _module_layer(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    name = rel.parts[0]
    return name[:-3] if name.endswith(".py") else name


def test_imports_run_one_way():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        layer = _module_layer(path)
        if layer in ("cli", "__init__"):
            continue  # the command line may call anything
        allowed = ALLOWED.get(layer)
        assert allowed is not None, f"{path.relative_to(PACKAGE)}: a new top-level module; add it to ALLOWED"
        for module, line in _imports(path):
            target = _layer(module)
            if target and target != layer and target not in allowed:
                wrong.append(f"{path.relative_to(PACKAGE)}:{line} imports {module}")
    assert wrong == []


def test_no_private_name_crosses_a_package():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        layer = _module_layer(path)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pipeline."):
                if _layer(node.module) != layer:
                    wrong += [f"{path.relative_to(PACKAGE)}:{node.lineno} {node.module}.{a.name}"
                              for a in node.names if a.name.startswith("_")]
    assert wrong == []
