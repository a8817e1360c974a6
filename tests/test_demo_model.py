"""The bundled demo model: it loads offline, fits the size budget and composes actions that really move."""
import numpy as np
import pytest
import torch

from model_core.checkpoint import load_checkpoint
from model_core.composition import compose
from model_core.demo import DEMO_CHECKPOINT, demo_config
from model_core.text.learned import LearnedTextEncoder

FEET = [7, 8, 10, 11]


@pytest.fixture(scope="module")
def demo():
    if not DEMO_CHECKPOINT.exists():
        pytest.fail(f"the bundled demo model {DEMO_CHECKPOINT} is missing from the repository")
    return load_checkpoint(DEMO_CHECKPOINT)


@pytest.fixture(scope="module")
def motion(demo):
    torch.manual_seed(0)
    segments = [("stand still", 45), ("walk forward", 90), ("jump in place", 60), ("wave the right hand", 75)]
    return compose(demo.model, segments, steps=50, seed=0)


def segment(motion, index):
    bounds = [0, *motion.boundaries, motion.joints.shape[0]]
    return motion.joints[bounds[index]: bounds[index + 1]]


def test_demo_checkpoint_is_small_and_self_contained(demo):
    assert DEMO_CHECKPOINT.stat().st_size <= 25 * 2**20
    assert demo.kind == "own"
    assert isinstance(demo.model.text_encoder, LearnedTextEncoder)   # no CLIP file needed
    assert demo.model.config.dataset == "procedural" and demo.model.config.fps == 30
    assert demo.model.config == demo_config()   # `--preset demo` reproduces the bundled configuration


def test_walking_segment_travels(motion):
    walk, stand = segment(motion, 1), segment(motion, 0)
    walked = np.linalg.norm(walk[-1, 0, :2] - walk[0, 0, :2])
    stood = np.linalg.norm(stand[-1, 0, :2] - stand[0, 0, :2])
    assert walked > 1.0, walked          # 3 s of walking at the corpus' 0.8-1.6 m/s
    assert stood < 0.3, stood


def test_jump_leaves_the_ground(motion):
    lowest_foot = segment(motion, 2)[:, FEET, 2].min(axis=1)             # [frames]
    standing_foot = segment(motion, 0)[:, FEET, 2].min(axis=1)
    assert lowest_foot.max() - np.median(standing_foot) > 0.05, lowest_foot.max()


def test_wave_raises_the_right_hand_above_the_head(motion):
    wave = segment(motion, 3)
    assert (wave[:, 21, 2] > wave[:, 15, 2]).any()                        # right wrist above the head
    assert not (segment(motion, 1)[:, 21, 2] > segment(motion, 1)[:, 15, 2]).any()


def test_the_bundled_checkpoint_is_inference_only_and_its_training_state_lies_beside_it():
    import torch

    from model_core.checkpoint import read_train_state, train_state_path

    payload = torch.load(DEMO_CHECKPOINT, map_location="cpu", weights_only=True)
    assert payload["train_state"] is None
    assert DEMO_CHECKPOINT.stat().st_size < 8 * 2**20
    assert train_state_path(DEMO_CHECKPOINT).name == "demo_model.train.pt"
    state = read_train_state(DEMO_CHECKPOINT)
    assert state is not None and "optimizer" in state
