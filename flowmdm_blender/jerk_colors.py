"""Jerk → colour, as in FlowMDM's supplementary Fig. C (pure numpy, no bpy).

Each trajectory keeps its own hue (root blue, left hand purple, right hand green) and darkens where
its instantaneous jerk departs from its typical value:

    deviation = clip(|j − median(j)| / (2 · std(j)), 0, 1)
    value     = 1 − DARKEN · deviation
    colour    = base_rgb · value

The median (not the mean) is the reference so that a few violent transition frames do not shift it;
the deviation saturates at two standard deviations, so anything that abrupt is drawn at the darkest
shade. ``DARKEN = 0.85`` keeps the darkest shade (15 % of the base) recognisably of its hue.

That scale is each take's own, so two takes cannot be compared by eye. "Comparable across takes"
uses a fixed reference instead, J_GT (the mean jerk of real transitions, model_core.metrics):

    deviation = clip((j − J_GT) / (SPAN · J_GT), 0, 1)

so a frame at or below real motion's jerk is drawn at full brightness and one at (1 + SPAN) · J_GT
or more at the darkest shade, in every take.
"""
from __future__ import annotations

import numpy as np

DARKEN = 0.85
SPAN = 4.0  # fixed scale: darkest at 5 × J_GT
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


def jerk_value_fixed(jerk: np.ndarray, reference: float, darken: float = DARKEN, span: float = SPAN) -> np.ndarray:
    """Brightness [T] on a fixed scale: 1 at or below ``reference`` (J_GT, same units as ``jerk``),
    1 − darken from (1 + span) · reference on."""
    jerk = np.asarray(jerk, dtype=np.float64)
    if not np.isfinite(reference) or reference <= 0.0:
        raise ValueError(f"the jerk reference must be a positive number, got {reference!r}")
    deviation = np.clip((jerk - reference) / (span * reference), 0.0, 1.0)
    return 1.0 - darken * deviation


def jerk_colors(jerk: np.ndarray, base_rgb, darken: float = DARKEN, reference: float | None = None) -> np.ndarray:
    """RGBA [T, 4] (alpha 1): ``base_rgb`` darkened by ``jerk_value`` (this series' own scale), or by
    ``jerk_value_fixed`` when a ``reference`` is given (comparable across takes)."""
    value = jerk_value(jerk, darken) if reference is None else jerk_value_fixed(jerk, reference, darken)
    rgba = np.ones((len(value), 4))
    rgba[:, :3] = np.asarray(base_rgb, dtype=np.float64)[None] * value[:, None]
    return rgba
