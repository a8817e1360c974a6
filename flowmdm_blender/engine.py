"""The one place the Blender side finds the engine.

Inside Blender the repository is the extension package (``bl_ext.<repo>.flowmdm``) and ``model_core``
is its sibling subpackage; from the command line both are top-level packages. Everything in
``flowmdm_blender`` imports the engine from here (``from .engine import model_core``) and calls its
public API (``model_core.compose(...)``), so the two contexts differ in this file only.
"""
try:
    from .. import model_core
except (ImportError, ValueError):  # top-level package: "attempted relative import beyond top-level package"
    import model_core

__all__ = ["model_core"]
