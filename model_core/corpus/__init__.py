"""Procedural motion corpus: deterministic-from-seed SMPL 22-joint motions with text labels.

    from model_core.corpus import build_corpus, ACTIONS
    samples = build_corpus(seed=0, n_sequences=1000)  # list[Sample], 30 fps, Z-up
"""
from .actions import ACTION_NAMES, ACTIONS, ActionSpec
from .generate import Sample, build_corpus, generate_clip, generate_sequence
from .quality import foot_skating

__all__ = ["ACTIONS", "ACTION_NAMES", "ActionSpec", "Sample", "build_corpus", "generate_clip",
           "generate_sequence", "foot_skating"]
