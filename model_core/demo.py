"""The bundled demo model: a small FlowMDM trained on the procedural corpus, with a learned text encoder.

No official weights, CLIP weights or motion datasets can be downloaded where this project is built, so the
project trains its own model to compose real actions offline. `python -m model_core.training --preset demo`
reproduces it (the exact command and seed are in the README); the result is stored at `DEMO_CHECKPOINT`.
"""
from __future__ import annotations

from pathlib import Path

from typing import TYPE_CHECKING

from .network.config import FlowMDMConfig

if TYPE_CHECKING:  # the text encoder module imports torch; DEMO_CHECKPOINT users (CLI, UI) must not
    from .text.learned import LearnedTextConfig

DEMO_CHECKPOINT = Path(__file__).resolve().parent / "data" / "demo_model.pt"
# The texts the bundled model was trained on (corpus/phrases.py), for the vocabulary help of checkpoints that
# do not list their words: the bundled (demo2) model was trained on the rich generator and also stores its words
# in the checkpoint; "fixed" is the first demo model's.
DEMO_PHRASING = "rich"

# The corpus is generated with this seed and size; the training RNG uses TRAIN_SEED.
CORPUS_SEED = 0
CORPUS_SEQUENCES = 3000
TRAIN_SEED = 0


# Inference guidance of the corpus model. Babel's 1.5 left walking and jumping faint; on tuning compositions
# (seed 1234, never the evaluation's) at 7,000 steps, 2.0 / 2.5 / 4.0 scored 72.6 / 74.2 / 71.0 % accuracy.
DEMO_GUIDANCE = 2.5

# Default denoising steps of the bundled model: the fewest that keep the held-out evaluation within one
# segment of 50 steps (BPE 54 / 54 / 52 of 65 at 10 / 20 / 50 steps, 49 at 5; README "Evaluation").
DEMO_STEPS = 10


def demo_config(dataset: str = "procedural") -> FlowMDMConfig:
    """Same architecture as the official model at a size a 2-core CPU trains in about an hour."""
    return FlowMDMConfig(dataset=dataset, latent_dim=128, layers=4, num_heads=4, dim_head=32, ff_size=256,
                         rpe_horizon=60, dropout=0.1, guidance=DEMO_GUIDANCE if dataset == "procedural" else None,
                         sampling_steps=DEMO_STEPS if dataset == "procedural" else None)


def demo_text_config() -> LearnedTextConfig:
    from .text.learned import LearnedTextConfig

    return LearnedTextConfig(buckets=4096, dim=128, layers=2, heads=4, ff_size=256)


def demo2_text_config() -> LearnedTextConfig:
    """The demo2 encoder: character n-grams beside the token ids, so unseen word forms share features.

    2,048 token rows + 4,096 n-gram rows of 128 keep the inference checkpoint under 8 MB (fp32).
    """
    from .text.learned import LearnedTextConfig

    return LearnedTextConfig(buckets=2048, dim=128, layers=2, heads=4, ff_size=256, ngram_buckets=4096,
                             ngram_min=3, ngram_max=5, token_dropout=0.1)
