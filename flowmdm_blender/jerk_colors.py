"""Jerk → colour, as in FlowMDM's supplementary Fig. C (pure numpy, no bpy).

Each trajectory keeps its own hue (root blue, left hand purple, right hand green) and darkens where
its instantaneous jerk departs from its typical value:

    deviation = clip(|j − median(j)| / (2 · std(j)), 0, 1)
    value     = 1 − DARKEN · deviation
    colour    = base_rgb · value

The median (not the mean) is the reference so that a few violent transition frames do not shift it;
the deviation saturates at two standard deviations, so anything that abrupt is drawn at the darkest
shade. ``DARKEN = 0.85`` keeps the darkest shade (15 % of the base) recognisably of its hue.
"""
from __future__ import annotations

import numpy as np

DARKEN = 0.85
# Linear RGB (Blender's colour attributes are scene-linear).
BASE_COLORS = {
    "root": (0.05, 0.25, 1.0),        # blue
    "left_hand": (0.55, 0.08, 0.85),  # purple
    "right_hand": (0.05, 0.80, 0.15), # green
}


def jerk_value(jerk: np.ndarray, darken: float = DARKEN) -> np.ndarray:
    """Brightness [T] in [1 − darken, 1] for a per-frame jerk series [T]; 1 where the jerk is typical."""
    jerk = np.asarray(jerk, dtype=np.float64)
    spread = 2.0 * jerk.std()
    if not np.isfinite(spread) or spread <= 0.0:
        return np.ones_like(jerk)
    deviation = np.clip(np.abs(jerk - np.median(jerk)) / spread, 0.0, 1.0)
    return 1.0 - darken * deviation


def jerk_colors(jerk: np.ndarray, base_rgb, darken: float = DARKEN) -> np.ndarray:
    """RGBA [T, 4] (alpha 1): ``base_rgb`` darkened by ``jerk_value``."""
    value = jerk_value(jerk, darken)
    rgba = np.ones((len(value), 4))
    rgba[:, :3] = np.asarray(base_rgb, dtype=np.float64)[None] * value[:, None]
    return rgba
