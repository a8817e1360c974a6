"""The one place the Blender side finds the engine.

Inside Blender the repository is the extension package (``bl_ext.<repo>.flowmdm``) and ``model_core``
is its sibling subpackage; from the command line both are top-level packages. Everything in
``flowmdm_blender`` imports the engine from here, so the two contexts differ in this file only.
"""
import importlib
from types import ModuleType

try:
    from .. import model_core
except (ImportError, ValueError):  # top-level package: "attempted relative import beyond top-level package"
    import model_core


def submodule(name: str) -> ModuleType:
    """Import ``model_core.<name>`` in whichever context ``model_core`` was found (e.g. ``"skeleton"``)."""
    return importlib.import_module(f"{model_core.__name__}.{name}")


__all__ = ["model_core", "submodule"]
