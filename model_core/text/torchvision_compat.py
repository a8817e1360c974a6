"""Make `import torchvision` (and so `import open_clip`) work beside the CPU build of torch.

Why this exists: the only torchvision wheel paired with torch 2.13.0 (torchvision 0.28.0) ships a
CUDA-linked `_C.so`. Beside the CPU torch that library fails to load, which torchvision tolerates,
but its `_meta_registrations` module then calls `register_fake("torchvision::nms")` and
`register_fake("torchvision::qnms")`, whose schemas only `_C.so` would have declared, so the import
dies with "operator torchvision::nms does not exist". open_clip imports torchvision at import time,
so CLIP text features (which need no torchvision operator) would be unreachable.

The fix: when the extension cannot load, declare just those two schemas ourselves before
torchvision is imported. torchvision then imports; its C++ operators stay unavailable and say so
(`torchvision.ops.nms` raises "Couldn't load custom C++ ops", a clear RuntimeError, not a crash).
When the extension does load (a matching CUDA build), nothing is declared.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys

import torch

# Schemas of the operators that torchvision registers fake kernels for unconditionally.
_SCHEMAS = (
    "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
)

# The Library must stay alive: torch removes its definitions when the object is collected.
_declared_library: torch.library.Library | None = None


def _has_operator(name: str) -> bool:
    return hasattr(torch.ops.torchvision, name)


def _extension_loads() -> bool:
    """Try to load torchvision's `_C` extension exactly as torchvision would."""
    spec = importlib.util.find_spec("torchvision")
    if spec is None or not spec.submodule_search_locations:
        return False
    folder = spec.submodule_search_locations[0]
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, "_C" + suffix)
        if os.path.exists(path):
            try:
                torch.ops.load_library(path)
                return True
            except (OSError, RuntimeError):
                return False
    return False


def ensure_torchvision_importable() -> bool:
    """Declare the missing torchvision schemas if needed. Idempotent.

    Returns True when this call (or an earlier one) had to declare them, i.e. torchvision's C++
    operators are unavailable in this process.
    """
    global _declared_library
    if _declared_library is not None:
        return True
    if "torchvision" in sys.modules or _has_operator("nms") or importlib.util.find_spec("torchvision") is None:
        return False
    if _extension_loads():
        return False
    library = torch.library.Library("torchvision", "DEF")
    for schema in _SCHEMAS:
        library.define(schema)
    _declared_library = library
    return True


def import_open_clip():
    """Import open_clip with torchvision made importable first."""
    ensure_torchvision_importable()
    import open_clip

    return open_clip
