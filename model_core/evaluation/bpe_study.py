"""Why is BPE not more accurate than relative-only on this corpus? Per-segment accuracy by situation.

Every held-out composition is sampled with BPE, absolute-only and relative-only from the same noise, and
each segment is recorded with what could pull its identity away: its length, whether a neighbour is its
mirror twin (turn left beside turn right, ...) or another gait, and whether it sits at an end of the
timeline (one neighbour) or inside. A miss that came out as a neighbour's action counts as "pulled by a
neighbour". The last table asks whether BPE's misses are decided in its absolute early steps: how many
of them absolute-only makes too, with the same wrong label.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..composition import compose
from ..corpus.actions import ACTIONS
from .reference import RealReference, segment_features
from .run import variants
from .scenarios import Composition

# Actions that differ only in direction or side: the pairs the classifier confuses when it errs.
MIRROR = {"turn left": "turn right", "side step left": "side step right", "wave left hand": "wave right hand",
          "walk forward": "walk backward"}
MIRROR.update({b: a for a, b in list(MIRROR.items())})


@dataclass
class SegmentRecord:
    variant: str
    composition: int
    index: int
    asked: str
    recognised: str
    frames: int
    neighbours: tuple[str, ...]

    @property
    def correct(self) -> bool:
        return self.asked == self.recognised

    @property
    def pulled(self) -> bool:
        """A miss that looks like one of its neighbours."""
        return not self.correct and self.recognised in self.neighbours


def situations(record: SegmentRecord, fps: float) -> list[str]:
    """The situations a segment is in (a segment counts in several rows)."""
    seconds = record.frames / fps
    rows = ["all segments",
            "short (< 2 s)" if seconds < 2.0 else ("medium (2-2.5 s)" if seconds < 2.5 else "long (>= 2.5 s)"),
            "at an end (one neighbour)" if len(record.neighbours) == 1 else "inside (two neighbours)"]
    if MIRROR.get(record.asked) in record.neighbours:
        rows.append("a neighbour is its mirror twin")
    if ACTIONS[record.asked].gait:
        rows.append("gait beside another gait" if any(ACTIONS[n].gait for n in record.neighbours)
                    else "gait between in-place actions")
    else:
        rows.append("in-place action")
    return rows


def sample_records(model, compositions: list[Composition], reference: RealReference, steps: int, seed: int = 0,
                   device: str = "cpu", precision: str = "auto",
                   progress: Callable[[str], None] | None = None) -> list[SegmentRecord]:
    records = []
    for name, fraction in variants(model):
        for c, composition in enumerate(compositions):
            motion = compose(model, composition.segments, steps=steps, bpe_fraction=fraction, seed=seed + c,
                             device=device, precision=precision)
            joints = np.asarray(motion.joints, dtype=np.float64)
            predicted = reference.classifier.predict(segment_features(joints, motion.lengths, motion.fps))
            actions = composition.actions
            for i, (asked, got) in enumerate(zip(actions, predicted)):
                neighbours = tuple(actions[j] for j in (i - 1, i + 1) if 0 <= j < len(actions))
                records.append(SegmentRecord(name, c, i, asked, str(got), composition.lengths[i], neighbours))
            if progress is not None:
                progress(f"BPE study, {steps} steps, {name}: composition {c + 1}/{len(compositions)}")
    return records


def situation_table(records: list[SegmentRecord], fps: float) -> str:
    names = list(dict.fromkeys(r.variant for r in records))
    cells: dict[str, dict[str, list[SegmentRecord]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        for row in situations(r, fps):
            cells[row][r.variant].append(r)
    header = "| situation | segments | " + " | ".join(f"{n}: correct (pulled by a neighbour)" for n in names) + " |"
    lines = [header, "|---|---:|" + "---:|" * len(names)]
    for row, by_variant in cells.items():
        count = len(by_variant[names[0]])
        shown = []
        for n in names:
            group = by_variant[n]
            correct = sum(r.correct for r in group)
            shown.append(f"{correct / len(group):.1%} ({sum(r.pulled for r in group)})")
        lines.append(f"| {row} | {count} | " + " | ".join(shown) + " |")
    return "\n".join(lines)


def shared_misses(records: list[SegmentRecord]) -> str:
    """For each variant's misses: how many the absolute-only samples miss too, and with the same label."""
    names = list(dict.fromkeys(r.variant for r in records))
    absolute = {(r.composition, r.index): r for r in records if r.variant == "absolute only"}
    lines = ["| variant | misses | absolute-only misses it too | with the same wrong label | pulled by a neighbour |",
             "|---|---:|---:|---:|---:|"]
    for n in names:
        if n == "absolute only":
            continue
        misses = [r for r in records if r.variant == n and not r.correct]
        also = [r for r in misses if not absolute[(r.composition, r.index)].correct]
        same = [r for r in also if absolute[(r.composition, r.index)].recognised == r.recognised]
        lines.append(f"| {n} | {len(misses)} | {len(also)} | {len(same)} | {sum(r.pulled for r in misses)} |")
    return "\n".join(lines)


def bpe_study_report(model, compositions: list[Composition], reference: RealReference, steps_list: list[int],
                     seed: int = 0, device: str = "cpu", precision: str = "auto",
                     progress: Callable[[str], None] | None = None) -> str:
    lines = []
    for steps in steps_list:
        records = sample_records(model, compositions, reference, steps, seed, device, precision, progress)
        lines += [f"BPE vs relative-only, {steps} steps, {len(compositions)} held-out compositions "
                  f"(seed {seed} + index):", "", situation_table(records, model.config.fps), "",
                  shared_misses(records), ""]
    return "\n".join(lines)
