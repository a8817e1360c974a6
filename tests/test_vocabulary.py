"""What the demo model's text encoder knows: unknown words of a text, the known actions (torch-free)."""
import subprocess
import sys

from model_core.corpus.phrases import phrase_words
from model_core.vocabulary import demo_vocabulary, known_actions, model_vocabulary, unknown_words


def test_unknown_words_of_the_bundled_demo_model():
    assert unknown_words("walk forward") == []
    assert unknown_words("A person waves with their right hand.") == []
    # the bundled model was trained on the rich phrasings: it knows "strolls" and "forwards", not "guy"
    assert unknown_words("Then the guy strolls forwards, then strolls back") == ["guy"]
    assert unknown_words("moonwalk") == ["moonwalk"]
    assert unknown_words("") == []


def test_a_vocabulary_can_be_given_and_the_rich_corpus_knows_more():
    assert unknown_words("the guy strolls", vocabulary={"the", "strolls"}) == ["guy"]
    rich = phrase_words("rich")
    assert unknown_words("she strolls forwards slowly", vocabulary=rich) == []
    assert demo_vocabulary() == rich and demo_vocabulary("fixed") == phrase_words("fixed") < rich
    fixed = phrase_words("fixed")
    assert unknown_words("Then the guy strolls forwards, then strolls back", vocabulary=fixed) == [
        "then", "guy", "strolls", "forwards"]


def test_known_actions_are_the_corpus_actions_and_every_word_of_them_is_known():
    actions = known_actions()
    assert len(actions) == 15 and "side step left" in actions and "jumping jacks" in actions
    for action in actions:
        assert unknown_words(action) == [], action


def test_a_loaded_model_says_what_it_knows():
    from model_core.text.learned import LearnedTextConfig, LearnedTextEncoder

    class Model:
        text_encoder = LearnedTextEncoder(LearnedTextConfig(dim=32, heads=2, ff_size=64, buckets=64))

    assert model_vocabulary(Model()) == demo_vocabulary("fixed")  # no stored words: the first demo model's corpus
    Model.text_encoder.vocabulary = ("jog", "left")
    assert model_vocabulary(Model()) == {"jog", "left"}
    Model.text_encoder = object()  # CLIP and others read any text
    assert model_vocabulary(Model()) is None


def test_the_vocabulary_imports_without_torch():
    code = ("import sys, model_core; assert model_core.unknown_words('moonwalk') == ['moonwalk']; "
            "assert len(model_core.known_actions()) == 15; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_the_bundled_checkpoint_stores_the_words_the_torch_free_vocabulary_assumes():
    from model_core.checkpoint import load_checkpoint
    from model_core.demo import DEMO_CHECKPOINT

    stored = load_checkpoint(DEMO_CHECKPOINT).model.text_encoder.vocabulary
    assert stored and frozenset(stored) == demo_vocabulary()
