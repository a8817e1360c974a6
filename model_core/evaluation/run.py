"""Sample held-out compositions with BPE, absolute-only and relative-only denoising, and score them.

All three variants start from the same noise (the same seed per composition), so they differ only in
which positional encoding each denoising step uses: bpe_fraction 1.0 makes every step absolute (APE +
segment mask: segments never see each other), 0.0 every step relative (RPE across segments).
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..composition import compose
from ..corpus.quality import FOOT_JOINTS, foot_contact, foot_skating
from .reference import RealReference, segment_features
from .scenarios import Composition
from .transitions import smoothness, transition_windows


@dataclass
class VariantResult:
    steps: int
    variant: str
    bpe_fraction: float
    correct: int
    total: int
    peak_jerk: float
    area_under_jerk: float
    foot_skating: float           # m/s, mean over compositions
    foot_contact: float           # fraction of foot-joint frame steps in floor contact (context for skating)
    seconds: float                # sampling time for all compositions
    confusions: Counter = field(default_factory=Counter)  # (asked, recognised) -> count, errors only

    @property
    def accuracy(self) -> float:
        return self.correct / self.total if self.total else float("nan")


def variants(model) -> list[tuple[str, float]]:
    return [(f"BPE ({model.config.bpe_fraction:g})", float(model.config.bpe_fraction)),
            ("absolute only", 1.0), ("relative only", 0.0)]


def contact_fraction(joints: np.ndarray) -> float:
    return float(foot_contact(np.asarray(joints)[:, FOOT_JOINTS, 2]).mean())


def evaluate_variant(model, compositions: list[Composition], reference: RealReference, steps: int,
                     variant: str, bpe_fraction: float, seed: int = 0, device: str = "cpu",
                     precision: str = "auto", progress: Callable[[str], None] | None = None) -> VariantResult:
    """Compose every composition once (seed + index) and pool its segments and transitions."""
    correct = total = 0
    confusions: Counter = Counter()
    windows, skating, contact = [], [], []
    started = time.perf_counter()
    for index, composition in enumerate(compositions):
        motion = compose(model, composition.segments, steps=steps, bpe_fraction=bpe_fraction,
                         seed=seed + index, device=device, precision=precision)
        joints = np.asarray(motion.joints, dtype=np.float64)
        predicted = reference.classifier.predict(segment_features(joints, motion.lengths, motion.fps))
        for asked, got in zip(composition.actions, predicted):
            correct += asked == got
            total += 1
            if asked != got:
                confusions[(asked, got)] += 1
        windows.append(transition_windows(joints, motion.boundaries))
        skating.append(foot_skating(joints, motion.fps))
        contact.append(contact_fraction(joints))
        if progress is not None:
            progress(f"{steps} steps, {variant}: composition {index + 1}/{len(compositions)}")
    peak, area = smoothness(np.concatenate(windows), reference.jerk_reference)
    return VariantResult(steps, variant, bpe_fraction, correct, total, peak, area, float(np.mean(skating)),
                         float(np.mean(contact)), time.perf_counter() - started, confusions)


def markdown_table(results: list[VariantResult], reference: RealReference) -> str:
    """The README table: one row per (steps, variant), the real corpus first."""
    lines = ["| steps | sampling | action accuracy | PJ | AUJ | foot skating (m/s) | foot contact |",
             "|---:|---|---:|---:|---:|---:|---:|",
             f"| – | real corpus (held-out) | {reference.in_context_accuracy:.1%} "
             f"({reference.in_context_count} segments) | {reference.peak_jerk:.4f} | "
             f"{reference.area_under_jerk:.3f} | {reference.foot_skating:.3f} | – |"]
    for r in results:
        lines.append(f"| {r.steps} | {r.variant} | {r.accuracy:.1%} ({r.correct}/{r.total}) | "
                     f"{r.peak_jerk:.4f} | {r.area_under_jerk:.3f} | {r.foot_skating:.3f} | {r.foot_contact:.0%} |")
    return "\n".join(lines)


def summary_lines(reference: RealReference, compositions: list[Composition]) -> list[str]:
    segments = sum(len(c.actions) for c in compositions)
    frames = [n for c in compositions for n in c.lengths]
    return [
        f"- {len(compositions)} held-out compositions, {segments} segments of {min(frames)}-{max(frames)} frames "
        f"(30 fps), {segments - len(compositions)} transitions.",
        f"- Action classifier: {reference.classifier.k}-nearest neighbours among {reference.library_size} real "
        f"corpus clips; on unseen real clips it scores {reference.held_out_accuracy:.1%} "
        f"({reference.held_out_count} standalone clips) and {reference.in_context_accuracy:.1%} "
        f"({reference.in_context_count} segments cut from multi-action sequences).",
        f"- PJ / AUJ over 30-frame windows centred at each boundary; J_GT = {reference.jerk_reference:.6f} "
        f"m/frame³, the mean jerk of {reference.transition_count} real corpus transitions (used instead of "
        f"Babel's 0.016383045, since the model is trained on the corpus).",
        "- Foot skating: mean horizontal foot speed while a foot joint is below 5 cm; foot contact is the "
        "share of foot-joint frames below 5 cm (skating means little where contact is rare).",
    ]


def confusion_lines(results: list[VariantResult], limit: int = 3) -> list[str]:
    lines = []
    for r in results:
        if r.confusions:
            worst = ", ".join(f"{a} → {b} ×{n}" for (a, b), n in r.confusions.most_common(limit))
            lines.append(f"- {r.steps} steps, {r.variant}: {worst}")
    return lines
