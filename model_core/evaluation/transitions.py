"""Transition smoothness: Peak Jerk and Area Under the Jerk over windows centred at segment boundaries.

FlowMDM's protocol (the official runners/eval.py and data_loaders/datasets_composition.py cut the
windows, utils/metrics.py::evaluate_jerk scores them): for each internal boundary m, the window [m - L//2, m + L - L//2)
with L = 30 frames (1 s at 30 fps, the Babel setting); the jerk curve is the per-frame max over the 22
joints of the L1 norm of the third difference (no fps scaling), averaged over all windows; PJ is its
maximum, AUJ the sum over the curve of |J(t) - J_GT|. J_GT here is measured on the corpus's own real
transitions (`reference_jerk`), not the Babel constant, because the demo model is trained on the corpus.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from ..motion.metrics import TRANSITION_FRAMES, area_under_jerk, jerk_curve, peak_jerk, transition_window


def boundaries_of(lengths: Sequence[int]) -> list[int]:
    """Frame where each segment after the first starts."""
    return np.cumsum(list(lengths))[:-1].astype(int).tolist()


def transition_windows(joints, boundaries: Iterable[int], length: int = TRANSITION_FRAMES) -> np.ndarray:
    """Windows [N, length, 22, 3] of `joints` [T, 22, 3], one per boundary m: frames [m - length//2, m + length - length//2).

    Boundaries whose window would run past either end of the motion are skipped (``transition_window``,
    the rule the Blender panel uses too).
    """
    joints = np.asarray(joints, dtype=np.float64)
    spans = [transition_window(int(m), joints.shape[0], length) for m in boundaries]
    windows = [joints[span[0]:span[1]] for span in spans if span is not None]
    if not windows:
        return np.zeros((0, length) + joints.shape[1:])
    return np.stack(windows)


def jerk_of_windows(windows: np.ndarray) -> np.ndarray:
    """The jerk curve J(t) [L - 3] averaged over windows [N, L, 22, 3]."""
    if len(windows) == 0:
        raise ValueError("no transition windows to measure: every composition needs an internal boundary "
                         f"with {TRANSITION_FRAMES // 2} frames on either side")
    return jerk_curve(np.asarray(windows, dtype=np.float64))


def reference_jerk(windows: np.ndarray) -> float:
    """J_GT: the mean jerk (per frame, max over joints, L1) of real transition windows."""
    return float(jerk_of_windows(windows).mean())


def smoothness(windows: np.ndarray, reference: float) -> tuple[float, float]:
    """(PJ, AUJ) of the windows' mean jerk curve; AUJ measured against `reference` (J_GT)."""
    curve = jerk_of_windows(windows)
    return peak_jerk(curve), area_under_jerk(curve, reference)
