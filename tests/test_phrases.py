"""The corpus phrase generator: fixed phrasings unchanged, rich sentences deterministic and varied, and the
held-out paraphrase set never produced by it."""
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from model_core.corpus.phrases import FIXED, PHRASINGS, draw_phrase, phrase_words, rich_phrase, split_words
from model_core.evaluation.language import PARAPHRASES, load_paraphrases

ACTION_NAMES = list(FIXED)


def rich_texts(seed: int, draws: int) -> dict[str, list[str]]:
    rng = np.random.default_rng(seed)
    return {action: [rich_phrase(rng, action) for _ in range(draws)] for action in ACTION_NAMES}


def test_fixed_phrasing_is_one_choice_among_the_first_models_phrasings():
    """The first demo model's corpus drew `rng.choice(phrasings)`: the same draw, the same text."""
    for action, phrasings in FIXED.items():
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        assert draw_phrase(a, action, "fixed") == str(b.choice(phrasings))
        assert a.random() == b.random()  # and the rng is left where the old corpus left it


def test_rich_phrases_are_deterministic_from_the_rng_and_varied():
    assert rich_texts(11, 50) == rich_texts(11, 50)
    texts = rich_texts(12, 400)
    for action, drawn in texts.items():
        assert len(set(drawn)) > 100, action  # far more than the 5-7 fixed phrasings
    everything = " ".join(t for drawn in texts.values() for t in drawn)
    for part in ("a person ", "someone ", "the man ", "walking", "walks", "walked", "is running", "slowly",
                 "quickly", "sprint", "backwards", "to the left", "then "):
        assert part in everything, part
    starts = Counter(t.split()[0] for t in texts["walk forward"])
    assert starts["walk"] > 10 and starts["a"] > 10  # bare imperatives and subjects both


def test_rich_phrases_keep_direction_and_side_words_of_their_action():
    texts = rich_texts(13, 300)
    for left, right in (("turn left", "turn right"), ("side step left", "side step right"),
                        ("wave left hand", "wave right hand")):
        assert not any("right" in split_words(t) for t in texts[left]), left
        assert not any("left" in split_words(t) for t in texts[right]), right
        assert sum("left" in t for t in texts[left]) > 0.8 * len(texts[left])


def test_the_corpus_says_the_action_names_themselves_sometimes():
    texts = rich_texts(14, 300)
    for action in ACTION_NAMES:
        assert action in texts[action]


def test_rich_corpus_has_the_same_motions_as_the_fixed_one():
    from model_core.corpus.generate import build_corpus

    fixed, rich = build_corpus(21, 2, "fixed"), build_corpus(21, 2, "rich")
    for a, b in zip(fixed, rich):
        assert a.actions == b.actions and a.lengths == b.lengths
        assert (a.joints == b.joints).all()
    with pytest.raises(ValueError, match="unknown phrasing"):
        draw_phrase(np.random.default_rng(0), "run", "poetic")


def test_phrase_words_cover_every_generated_word():
    assert set(PHRASINGS) == {"fixed", "rich"}
    assert phrase_words("fixed") < phrase_words("rich")
    known = phrase_words("rich")
    for drawn in rich_texts(15, 200).values():
        for text in drawn:
            assert set(split_words(text)) <= known, text


def test_held_out_paraphrases_are_many_cover_every_action_and_are_never_generated():
    paraphrases = load_paraphrases(PARAPHRASES)
    assert len(paraphrases) >= 60
    per_action = Counter(action for action, _ in paraphrases)
    assert set(per_action) == set(ACTION_NAMES) and min(per_action.values()) >= 4
    held_out = {text.lower().strip() for _, text in paraphrases}
    assert len(held_out) == len(paraphrases)
    generated = {t for phrasings in FIXED.values() for t in phrasings} | set(ACTION_NAMES)
    for seed in range(4):
        generated |= {t for drawn in rich_texts(100 + seed, 2500).values() for t in drawn}
    assert len(generated) > 20_000
    assert not held_out & generated


def test_paraphrase_file_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="paraphrase set not found"):
        load_paraphrases(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"paraphrases": {"moonwalk": ["glide"]}}))
    with pytest.raises(ValueError, match="unknown actions"):
        load_paraphrases(bad)
    assert Path(PARAPHRASES).parent.name == "data"
