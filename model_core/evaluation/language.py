"""How well a demo model follows words: held-out paraphrases and the corpus' own action names.

Each phrasing is composed on its own as one segment (2.5 s, or the action's minimum) and judged by the
same k-NN classifier over real corpus clips as the compositions (reference.py), so a miss means the
motion does not look like the action meant. The paraphrases live in the repository's test data
(tests/data/paraphrases.json), never in the corpus: the model is neither trained nor tuned on them.
"""
from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..composition import compose
from ..corpus.actions import ACTION_NAMES, ACTIONS
from .reference import RealReference, segment_features

PARAPHRASES = Path(__file__).resolve().parents[2] / "tests" / "data" / "paraphrases.json"
SEGMENT_SECONDS = 2.5


@dataclass
class PhraseResult:
    action: str       # what the text means
    text: str
    recognised: str   # what the classifier saw

    @property
    def correct(self) -> bool:
        return self.action == self.recognised


def load_paraphrases(path: str | Path = PARAPHRASES) -> list[tuple[str, str]]:
    """[(action, text), ...] from a {"paraphrases": {action: [text, ...]}} json file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"paraphrase set not found: {path} (it ships in the repository's tests/data; "
                                f"pass --paraphrases PATH)")
    table = json.loads(path.read_text(encoding="utf-8")).get("paraphrases")
    if not isinstance(table, dict) or not table:
        raise ValueError(f"{path}: expected {{\"paraphrases\": {{action: [text, ...]}}}}")
    unknown = sorted(set(table) - set(ACTION_NAMES))
    if unknown:
        raise ValueError(f"{path}: unknown actions {unknown}; choose from {list(ACTION_NAMES)}")
    return [(action, str(text)) for action, texts in table.items() for text in texts]


def evaluate_phrases(model, phrases: list[tuple[str, str]], reference: RealReference, steps: int,
                     seed: int = 0, device: str = "cpu", precision: str = "auto",
                     progress: Callable[[str], None] | None = None) -> list[PhraseResult]:
    """Compose every (action, text) alone (seed + index) and classify the motion."""
    fps = model.config.fps
    results = []
    for index, (action, text) in enumerate(phrases):
        frames = max(round(SEGMENT_SECONDS * fps), math.ceil(ACTIONS[action].min_seconds * fps))
        motion = compose(model, [(text, frames)], steps=steps, seed=seed + index, device=device,
                         precision=precision)
        joints = np.asarray(motion.joints, dtype=np.float64)
        recognised = reference.classifier.predict(segment_features(joints, motion.lengths, motion.fps))[0]
        results.append(PhraseResult(action, text, str(recognised)))
        if progress is not None:
            progress(f"{steps} steps: phrase {index + 1}/{len(phrases)} {text!r} -> {recognised}")
    return results


def accuracy_line(results: list[PhraseResult]) -> str:
    correct = sum(r.correct for r in results)
    return f"{correct / len(results):.1%} ({correct}/{len(results)})"


def per_action_table(results: list[PhraseResult]) -> str:
    """One row per action: correct / asked, and what the misses came out as."""
    lines = ["| action | correct | came out as (misses) |", "|---|---:|---|"]
    for action in ACTION_NAMES:
        rows = [r for r in results if r.action == action]
        if not rows:
            continue
        misses = Counter(r.recognised for r in rows if not r.correct)
        shown = ", ".join(f"{name} ×{n}" for name, n in misses.most_common()) or "–"
        lines.append(f"| {action} | {sum(r.correct for r in rows)}/{len(rows)} | {shown} |")
    return "\n".join(lines)


def names_table(results: list[PhraseResult]) -> str:
    """The corpus' own action names, one by one."""
    lines = ["| action name | recognised as | |", "|---|---|---|"]
    lines += [f"| {r.text} | {r.recognised} | {'ok' if r.correct else 'miss'} |" for r in results]
    return "\n".join(lines)


def language_report(model, reference: RealReference, steps_list: list[int], paraphrase_path: str | Path,
                    seed: int = 0, device: str = "cpu", precision: str = "auto",
                    progress: Callable[[str], None] | None = None) -> str:
    """The paraphrase table and the action-name table at each number of steps (markdown)."""
    paraphrases = load_paraphrases(paraphrase_path)
    names = [(name, name) for name in ACTION_NAMES]
    lines = []
    for steps in steps_list:
        held_out = evaluate_phrases(model, paraphrases, reference, steps, seed, device, precision, progress)
        own = evaluate_phrases(model, names, reference, steps, seed, device, precision, progress)
        lines += [f"{steps} steps, one {SEGMENT_SECONDS:g} s segment per text:",
                  f"- held-out paraphrases ({Path(paraphrase_path).name}): {accuracy_line(held_out)}",
                  f"- the corpus' own action names: {accuracy_line(own)}", "",
                  per_action_table(held_out), "", names_table(own), ""]
    return "\n".join(lines)
