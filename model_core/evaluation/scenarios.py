"""Held-out compositions for the demo evaluation: 6-10 segments of corpus actions, in the model's words.

The training corpus chains 1-4 actions per sequence, so every composition here (6-10 actions in a
random order, each in a randomly chosen phrasing, drawn from a seed the training corpus never uses)
asks for action orders and phrasing combinations the model has not seen together.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..corpus.actions import ACTIONS

# Seeds of the evaluation's random streams; the demo model's corpus uses seed 0 (model_core.demo).
COMPOSITION_SEED = 7_000_001
LIBRARY_SEED = 7_000_002
HELD_OUT_CLIP_SEED = 7_000_003
REAL_SEQUENCE_SEED = 7_000_004


@dataclass
class Composition:
    actions: list[str]   # the action each segment asks for (the classifier's ground truth)
    texts: list[str]     # a phrasing of each action
    lengths: list[int]   # frames per segment

    @property
    def segments(self) -> list[tuple[str, int]]:
        return list(zip(self.texts, self.lengths))


def held_out_compositions(count: int, seed: int = COMPOSITION_SEED, segments: tuple[int, int] = (6, 10),
                          seconds: tuple[float, float] = (1.5, 3.0), fps: float = 30.0) -> list[Composition]:
    """`count` compositions; segment counts and durations uniform in the given (inclusive) ranges
    (an action's own minimum duration raises the low end: jumping jacks need 2 s).

    Actions are dealt from shuffled decks of all actions (a new deck when one runs out), so every
    action appears about equally often, and never twice in a row.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    rng = np.random.default_rng(seed)
    names = list(ACTIONS)
    low, high = round(seconds[0] * fps), round(seconds[1] * fps)
    deck: list[str] = []
    compositions = []
    for _ in range(count):
        actions: list[str] = []
        for _ in range(int(rng.integers(segments[0], segments[1] + 1))):
            if not deck or deck == actions[-1:]:  # empty, or only the action just used is left
                deck += [names[i] for i in rng.permutation(len(names))]
            actions.append(deck.pop(next(i for i, a in enumerate(deck) if actions[-1:] != [a])))
        texts = [str(rng.choice(ACTIONS[a].phrasings)) for a in actions]
        lengths = []
        for action in actions:  # an action needs at least its own minimum to show one full repetition
            shortest = max(low, math.ceil(ACTIONS[action].min_seconds * fps))
            lengths.append(int(rng.integers(shortest, max(shortest, high) + 1)))
        compositions.append(Composition(actions, texts, lengths))
    return compositions
