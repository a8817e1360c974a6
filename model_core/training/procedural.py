"""The procedural corpus as a training set: Babel 135-D features with statistics computed from the corpus."""
from __future__ import annotations

import torch

from ..codecs.babel import BabelCodec, features_from_motion
from ..corpus.generate import build_corpus
from .data import MotionDataset, MotionSample

# Joints that never move in the corpus have std 0; a floor keeps their normalised values finite.
STD_FLOOR = 1e-2


def procedural_dataset(seed: int, n_sequences: int, max_frames: int | None = 240,
                       phrasing: str = "fixed") -> tuple[MotionDataset, BabelCodec]:
    """(dataset of normalised samples, the codec holding the corpus statistics) — deterministic per seed.

    Training draws windows of at most `max_frames` (8 s at 30 fps: two or three actions and their transitions).
    `phrasing` picks the texts (corpus/phrases.py); the motions are the same either way.
    """
    corpus = build_corpus(seed, n_sequences, phrasing)
    raw = [features_from_motion(s.rotmats.float(), s.translation.float()) for s in corpus]   # [T, 135] each
    frames = torch.cat(raw)
    codec = BabelCodec.from_stats(frames.mean(dim=0), frames.std(dim=0).clamp_min(STD_FLOOR))
    samples = [MotionSample(codec.normalize(f), list(s.texts), [int(n) for n in s.lengths])
               for f, s in zip(raw, corpus)]
    return MotionDataset(samples, "procedural", max_frames), codec
