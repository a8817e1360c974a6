"""Procedural motion corpus: deterministic-from-seed SMPL 22-joint motions with text labels.

    from model_core.corpus import build_corpus, ACTIONS
    samples = build_corpus(seed=0, n_sequences=1000)  # list[Sample], 30 fps, Z-up

Exports are lazy, so `model_core.corpus.phrases` (the words, numpy only) imports without torch.
"""
from __future__ import annotations

import importlib

_EXPORTS = {"ACTIONS": "actions", "ACTION_NAMES": "actions", "ActionSpec": "actions", "Sample": "generate",
            "build_corpus": "generate", "generate_clip": "generate", "generate_sequence": "generate",
            "foot_skating": "quality"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'model_core.corpus' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value
