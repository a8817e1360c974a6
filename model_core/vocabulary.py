"""The words the demo model's text encoder was trained on, so the UI can say which words it never saw.

Torch-free (numpy only, through corpus/phrases.py): the Blender side calls it on every redraw of the strip
list. A learned text encoder trained by this project stores its training words in the checkpoint
(`text_encoder.vocabulary`); for a checkpoint without them (the first demo model) the words are derived from
the corpus phrasing it was trained on (`demo.DEMO_PHRASING`).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Iterable

from .corpus.phrases import FIXED, phrase_words, split_words
from .demo import DEMO_PHRASING


def known_actions() -> tuple[str, ...]:
    """The 15 corpus action names, the phrasings every demo model knows best."""
    return tuple(FIXED)


@lru_cache(maxsize=4)
def demo_vocabulary(phrasing: str = DEMO_PHRASING) -> frozenset[str]:
    """Every word a demo corpus of this phrasing puts in a text."""
    return phrase_words(phrasing)


def model_vocabulary(model) -> frozenset[str] | None:
    """The words a loaded model's learned text encoder was trained on; None for CLIP (it reads any text)."""
    encoder = getattr(model, "text_encoder", None)
    words = getattr(encoder, "vocabulary", None)
    if words is not None:
        return frozenset(words)
    if type(encoder).__name__ == "LearnedTextEncoder":  # stores no words: the first demo model
        return demo_vocabulary("fixed")
    return None


def unknown_words(text: str, vocabulary: Iterable[str] | None = None) -> list[str]:
    """Words of `text` the text encoder never saw in training (lower case, first occurrence order).

    vocabulary: the model's words (model_vocabulary); None = the bundled demo model's.
    """
    known = demo_vocabulary() if vocabulary is None else vocabulary
    if not isinstance(known, (set, frozenset)):
        known = frozenset(known)
    return [w for w in dict.fromkeys(split_words(text)) if w not in known]
