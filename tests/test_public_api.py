"""The engine's one public API: every name the extension calls on ``model_core`` is a lazy export, and
the extension reaches the engine through ``flowmdm_blender/engine.py`` only, by plain attribute access."""
from __future__ import annotations

import ast
from pathlib import Path

import model_core

REPO = Path(__file__).resolve().parents[1]
EXTENSION = [*sorted((REPO / "flowmdm_blender").glob("*.py")), *sorted((REPO / "operators").glob("*.py")),
             *sorted((REPO / "ui").glob("*.py")), REPO / "__init__.py"]


def _uses_of_model_core(path: Path) -> set[str]:
    """Attribute names read from a ``model_core`` name in one file (comments and strings ignored)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "model_core"}


def test_every_export_resolves_to_a_defined_name():
    for name in model_core.__all__:
        assert getattr(model_core, name) is not None, name


def test_the_extension_uses_only_exported_names():
    used = {(path.relative_to(REPO).as_posix(), name) for path in EXTENSION for name in _uses_of_model_core(path)}
    assert used, "the extension calls the engine somewhere"
    missing = sorted((where, name) for where, name in used if name not in model_core.__all__ and name != "__name__")
    assert not missing, f"not exported by model_core/__init__.py: {missing}"


def test_the_extension_imports_no_engine_submodule():
    """No string imports (``import_module("model_core.x")``) and no ``from model_core.x import``."""
    for path in EXTENSION:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                module = node.module or ""
                assert not module.startswith("model_core") and ".model_core" not in f".{module}", (path, module)
            if isinstance(node, ast.Call):
                called = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                assert called != "submodule", (path, ast.unparse(node))
                if called == "import_module":
                    assert "model_core" not in ast.unparse(node), (path, ast.unparse(node))
