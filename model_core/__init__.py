"""FlowMDM engine: torch + numpy only, never imports bpy.

The public API is re-exported here lazily, so `import model_core` (which the Blender extension does
when it registers) works before torch is installed:

    model = model_core.load_model("model001300000.pt")        # official (+ args.json) or own format
    motion = model_core.compose(model, [("walk forward", 90), ("sit down", 60)], steps=50)
    edited = model_core.regenerate(model, motion, [("walk forward", 90), ("jump", 45)])  # strip 1 redone
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "load_model": "checkpoint", "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
    "CheckpointError": "checkpoint",
    "compose": "composition", "Motion": "composition", "Cancelled": "composition",
    "regenerate": "editing", "continue_from": "editing", "plan_edit": "editing", "EditPlan": "editing",
    "EditError": "editing", "validate_path": "paths",
    "read_timeline": "timeline", "write_timeline": "timeline", "load_timeline": "timeline",
    "FlowMDMConfig": "config", "FlowMDM": "denoiser",
    "check_output": "safe_output", "atomic_output": "safe_output", "OutputError": "safe_output",
    "pid_alive": "safe_output", "remove_stale_temporaries": "safe_output", "foot_skating": "corpus.quality",
    "unknown_words": "vocabulary", "known_actions": "vocabulary", "model_vocabulary": "vocabulary",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'model_core' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value
