"""Transition smoothness: Peak Jerk and Area Under the Jerk over windows centred at segment boundaries.

FlowMDM's protocol (spec §6.1/§6.2): for each internal boundary m, the window [m - L//2, m + L - L//2)
with L = 30 frames (1 s at 30 fps, the Babel setting); the jerk curve is the per-frame max over the 22
joints of the L1 norm of the third difference (no fps scaling), averaged over all windows; PJ is its
maximum, AUJ the sum over the curve of |J(t) - J_GT|. J_GT here is measured on the corpus's own real
transitions (`reference_jerk`), not the Babel constant, because the demo model is trained on the corpus.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from ..motion.metrics import area_under_jerk, jerk_curve, peak_jerk

TRANSITION_FRAMES = 30


def boundaries_of(lengths: Sequence[int]) -> list[int]:
    """Frame where each segment after the first starts."""
    return np.cumsum(list(lengths))[:-1].astype(int).tolist()


def transition_windows(joints, boundaries: Iterable[int], length: int = TRANSITION_FRAMES) -> np.ndarray:
    """Windows [N, length, 22, 3] of `joints` [T, 22, 3], one per boundary m: frames [m - length//2, m + length - length//2).

    Boundaries whose window would run past either end of the motion are skipped (as the official
    code never builds them: its segments are longer than half the window).
    """
    joints = np.asarray(joints, dtype=np.float64)
    half = length // 2
    windows = [joints[m - half: m + length - half] for m in boundaries
               if m - half >= 0 and m + length - half <= joints.shape[0]]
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
