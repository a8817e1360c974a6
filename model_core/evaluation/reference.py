"""The real side of the comparison: corpus clips for the classifier, corpus transitions for J_GT.

Everything here is drawn from seeds the demo model's training corpus never uses (scenarios.py), so the
classifier library, its held-out check and the transition reference are all unseen by the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..corpus.actions import ACTIONS
from ..corpus.generate import build_corpus, generate_clip
from ..corpus.poses import FPS
from ..corpus.quality import foot_skating
from .features import NearestNeighbourClassifier, motion_features
from .scenarios import HELD_OUT_CLIP_SEED, LIBRARY_SEED, REAL_SEQUENCE_SEED
from .transitions import boundaries_of, reference_jerk, smoothness, transition_windows

CLIP_SECONDS = (1.5, 3.0)  # the evaluation's segment durations (or an action's minimum), like the queries


def labelled_clips(seed: int, per_action: int) -> tuple[np.ndarray, list[str]]:
    """Features [N, F] and action labels of `per_action` standalone corpus clips of every action."""
    rng = np.random.default_rng(seed)
    features, labels = [], []
    for action in ACTIONS:
        for _ in range(per_action):
            low = max(CLIP_SECONDS[0], ACTIONS[action].min_seconds)
            clip = generate_clip(action, rng, duration=float(rng.uniform(low, max(low, CLIP_SECONDS[1]))))
            features.append(motion_features(clip.joints.numpy(), FPS))
            labels.append(action)
    return np.stack(features), labels


def segment_features(joints: np.ndarray, lengths: list[int], fps: float) -> np.ndarray:
    """Features [S, F] of each segment [start, start + length) of one motion [T, 22, 3]."""
    starts = [0] + boundaries_of(lengths)
    return np.stack([motion_features(joints[s: s + n], fps) for s, n in zip(starts, lengths)])


@dataclass
class RealReference:
    classifier: NearestNeighbourClassifier
    library_size: int
    held_out_accuracy: float      # standalone held-out clips
    held_out_count: int
    in_context_accuracy: float    # segments cut from held-out multi-action corpus sequences
    in_context_count: int
    jerk_reference: float         # J_GT, mean jerk of real transition windows
    peak_jerk: float              # PJ / AUJ of the real transitions themselves
    area_under_jerk: float
    transition_count: int
    foot_skating: float           # mean over the held-out sequences (m/s)


def build_reference(per_action: int = 40, held_out_per_action: int = 10, sequences: int = 150,
                    k: int = 5) -> RealReference:
    """The classifier over a real clip library, with its accuracy on unseen real clips, and the real
    transitions' jerk statistics."""
    features, labels = labelled_clips(LIBRARY_SEED, per_action)
    classifier = NearestNeighbourClassifier(features, labels, k=k)
    held_features, held_labels = labelled_clips(HELD_OUT_CLIP_SEED, held_out_per_action)

    corpus = build_corpus(REAL_SEQUENCE_SEED, sequences)
    context_features, context_labels, windows = [], [], []
    for sample in corpus:
        joints = sample.joints.numpy().astype(np.float64)
        context_features.append(segment_features(joints, sample.lengths, FPS))
        context_labels += sample.actions
        windows.append(transition_windows(joints, boundaries_of(sample.lengths)))
    windows = np.concatenate(windows)
    j_gt = reference_jerk(windows)
    peak, area = smoothness(windows, j_gt)
    return RealReference(
        classifier=classifier, library_size=len(labels),
        held_out_accuracy=classifier.accuracy(held_features, held_labels), held_out_count=len(held_labels),
        in_context_accuracy=classifier.accuracy(np.concatenate(context_features), context_labels),
        in_context_count=len(context_labels), jerk_reference=j_gt, peak_jerk=peak, area_under_jerk=area,
        transition_count=len(windows),
        foot_skating=float(np.mean([foot_skating(s.joints, FPS) for s in corpus])))
