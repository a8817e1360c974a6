"""A motion-feature space for recognising actions, and a k-nearest-neighbour classifier over it.

There is no pretrained motion evaluator for the procedural corpus, so a generated segment is judged
by the real corpus clips it is closest to. Each clip becomes a fixed-length vector of per-clip
statistics that do not depend on where the clip starts or which way the body faces (positions are
taken in the body's own heading frame, relative to the pelvis; root motion is measured along and
across the heading), nor on the clip's duration (means, spreads and rates, no sums).
"""
from __future__ import annotations

from collections import Counter

import numpy as np

PELVIS = 0
HIPS, SHOULDERS = (1, 2), (16, 17)
# Limb joints whose movement tells the actions apart (left/right: wrists, elbows, knees, ankles, feet).
LIMB_JOINTS = {"head": 15, "l_wrist": 20, "r_wrist": 21, "l_elbow": 18, "r_elbow": 19, "l_knee": 4,
               "r_knee": 5, "l_ankle": 7, "r_ankle": 8, "l_foot": 10, "r_foot": 11}


def heading(joints: np.ndarray) -> np.ndarray:
    """Unwrapped heading angle per frame [T] (radians about +Z, 0 = facing +X).

    The body's left-right axis is averaged over hips and shoulders; forward = left × up.
    """
    across = (joints[:, HIPS[0]] - joints[:, HIPS[1]]) + (joints[:, SHOULDERS[0]] - joints[:, SHOULDERS[1]])
    return np.unwrap(np.arctan2(-across[:, 0], across[:, 1]))


def body_frame(joints: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Joints relative to the pelvis (horizontally and vertically), rotated into each frame's heading frame:
    x = forward, y = left, z = up."""
    relative = joints - joints[:, PELVIS:PELVIS + 1]
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x, y = relative[..., 0], relative[..., 1]
    return np.stack([cos * x + sin * y, -sin * x + cos * y, relative[..., 2]], axis=-1)


def motion_features(joints, fps: float) -> np.ndarray:
    """One clip [T, 22, 3] (Z-up metres, floor at z = 0) → its feature vector [len(FEATURE_NAMES)]."""
    joints = np.asarray(joints.detach().cpu() if hasattr(joints, "detach") else joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1] < 22 or joints.shape[2] != 3 or joints.shape[0] < 4:
        raise ValueError(f"motion_features expects joints [T >= 4, 22, 3], got shape {joints.shape}")
    joints = joints[:, :22]
    yaw = heading(joints)
    duration = (joints.shape[0] - 1) / fps

    root = joints[:, PELVIS]
    velocity = np.diff(root[:, :2], axis=0) * fps                          # [T-1, 2] world, m/s
    mid_yaw = (yaw[1:] + yaw[:-1]) / 2
    forward = velocity[:, 0] * np.cos(mid_yaw) + velocity[:, 1] * np.sin(mid_yaw)
    lateral = -velocity[:, 0] * np.sin(mid_yaw) + velocity[:, 1] * np.cos(mid_yaw)
    root_stats = [forward.mean(), lateral.mean(), np.hypot(forward, lateral).mean(), forward.std(),
                  (yaw[-1] - yaw[0]) / duration, np.abs(np.diff(yaw)).mean() * fps]

    height = root[:, 2]
    lowest = joints[..., 2].min(axis=1)                                      # [T] lowest joint height
    height_stats = [height.mean(), height.std(), height.max() - height.min(),
                    np.abs(np.diff(height)).mean() * fps, lowest.max(), lowest.mean()]

    local = body_frame(joints, yaw)[:, list(LIMB_JOINTS.values())]         # [T, K, 3]
    local_speed = np.linalg.norm(np.diff(local, axis=0), axis=-1).mean(axis=0) * fps  # [K]
    limb_stats = np.concatenate([local.mean(axis=0).ravel(), local.std(axis=0).ravel(), local_speed])
    return np.concatenate([root_stats, height_stats, limb_stats])


FEATURE_NAMES = (
    ["root_forward_speed", "root_lateral_speed", "root_speed", "root_forward_speed_std",
     "yaw_rate", "yaw_speed", "pelvis_height", "pelvis_height_std", "pelvis_height_range",
     "pelvis_vertical_speed", "lowest_joint_max_height", "lowest_joint_mean_height"]
    + [f"{name}_{axis}_mean" for name in LIMB_JOINTS for axis in "xyz"]
    + [f"{name}_{axis}_std" for name in LIMB_JOINTS for axis in "xyz"]
    + [f"{name}_speed" for name in LIMB_JOINTS])


class NearestNeighbourClassifier:
    """k-nearest neighbours in the standardised feature space (Euclidean), majority vote.

    k = 5 by default: with tens of library clips per action, the five nearest agree whenever the
    action is clear, and one unusual library clip (an extreme random tempo or amplitude) cannot
    decide a label on its own, as it would with k = 1. Ties go to the class with the nearest member.
    """

    def __init__(self, features: np.ndarray, labels: list[str], k: int = 5):
        features = np.asarray(features, dtype=np.float64)
        if features.ndim != 2 or len(labels) != features.shape[0] or features.shape[0] < k:
            raise ValueError(f"the classifier needs one label per feature row and at least k={k} rows, "
                             f"got features {features.shape} and {len(labels)} labels")
        self.mean = features.mean(axis=0)
        spread = features.std(axis=0)
        # features that never vary in the library carry no information: weight 0 instead of dividing by 0
        self.scale = np.where(spread > 1e-9, 1.0 / np.maximum(spread, 1e-9), 0.0)
        self.library = (features - self.mean) * self.scale
        self.labels = list(labels)
        self.k = k

    def predict(self, features: np.ndarray) -> list[str]:
        queries = (np.atleast_2d(np.asarray(features, dtype=np.float64)) - self.mean) * self.scale
        distances = np.linalg.norm(queries[:, None, :] - self.library[None], axis=-1)  # [Q, N]
        predictions = []
        for row in distances:
            nearest = np.argsort(row, kind="stable")[: self.k]
            votes = Counter(self.labels[i] for i in nearest)
            top = max(votes.values())
            # nearest-first order: the first neighbour whose class has the top vote count wins the tie
            predictions.append(next(self.labels[i] for i in nearest if votes[self.labels[i]] == top))
        return predictions

    def accuracy(self, features: np.ndarray, labels: list[str]) -> float:
        predicted = self.predict(features)
        return float(np.mean([p == t for p, t in zip(predicted, labels)])) if labels else float("nan")
