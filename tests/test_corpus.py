"""The procedural corpus: deterministic, every action works, feet plant, jumps fly, labels match."""
import math

import numpy as np
import pytest
import torch

from model_core.corpus import ACTIONS, build_corpus, foot_skating, generate_clip, generate_sequence
from model_core.corpus.poses import FPS, GRAVITY
from model_core.motion.skeleton import default_skeleton, forward_kinematics

FEET = [7, 8, 10, 11]
GAITS = [name for name, spec in ACTIONS.items() if spec.gait]
AIRBORNE = ["jump in place", "jumping jacks"]
# Measured over 40 seeds per action (seeds 1000-1039): the worst clip of any action scored
# 0.040 m/s (a run; per-action means 0.001-0.019 m/s), while a planted foot dragged at walking
# pace scores ~1 m/s. 0.05 m/s leaves room for other seeds without hiding a real regression.
SKATING_BOUND = 0.05


def _clip(action: str, seed: int, duration=None):
    return generate_clip(action, np.random.default_rng(seed), duration=duration)


def _facing(rotmats: torch.Tensor) -> torch.Tensor:
    """[T, 2] world xy direction of the body's front (the template's +Z) per frame."""
    return torch.nn.functional.normalize((rotmats[:, 0] @ torch.tensor([0.0, 0.0, 1.0]))[:, :2], dim=-1)


def test_the_vocabulary_has_at_least_fourteen_actions_with_distinct_phrasings():
    assert len(ACTIONS) >= 14
    seen = {}
    for name, spec in ACTIONS.items():
        assert len(spec.phrasings) >= 4, name
        for text in spec.phrasings:
            assert seen.setdefault(text, name) == name, f"{text!r} is a phrasing of two actions"


def test_the_corpus_is_deterministic_per_seed_and_each_sequence_depends_only_on_its_index():
    first, again, longer = build_corpus(7, 3), build_corpus(7, 3), build_corpus(7, 5)
    for a, b, c in zip(first, again, longer):
        for field in ("rotmats", "translation", "joints"):
            assert torch.equal(getattr(a, field), getattr(b, field))
            assert torch.equal(getattr(a, field), getattr(c, field))
        assert a.texts == b.texts == c.texts and a.lengths == b.lengths and a.actions == b.actions
    other = build_corpus(8, 3)
    assert not all(a.rotmats.shape == o.rotmats.shape and torch.equal(a.rotmats, o.rotmats)
                   for a, o in zip(first, other))


@pytest.mark.parametrize("action", list(ACTIONS))
def test_every_action_generates_valid_upright_motion_on_the_floor(action):
    sample = _clip(action, seed=3)
    frames = sample.n_frames
    assert sample.lengths == [frames] and sample.actions == [action]
    assert sample.texts[0] in ACTIONS[action].phrasings
    assert FPS * max(1.0, ACTIONS[action].min_seconds) - 1 <= frames <= FPS * 5 + 1
    assert sample.rotmats.shape == (frames, 22, 3, 3) and sample.translation.shape == (frames, 3)
    rotations = sample.rotmats.double()
    eye = torch.eye(3, dtype=torch.float64).expand_as(rotations)
    assert torch.allclose(rotations.transpose(-1, -2) @ rotations, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rotations), torch.ones(frames, 22, dtype=torch.float64), atol=1e-5)
    # The joints are the default skeleton's FK of the rotations and translation (SMPL semantics).
    fk = forward_kinematics(default_skeleton(), sample.rotmats, sample.translation)
    assert torch.allclose(fk, sample.joints, atol=1e-5)
    # Z-up and upright: the head well above the pelvis, the pelvis above the feet.
    assert (sample.joints[:, 15, 2] - sample.joints[:, 0, 2] > 0.4).all()
    lowest = sample.joints[:, FEET, 2].min(dim=1).values
    assert (sample.joints[:, 0, 2] - lowest > 0.4).all()
    assert lowest.min() > -1e-4, "a foot went through the floor"
    if action not in AIRBORNE:
        assert lowest.abs().max() < 1e-4, "a foot should be on the floor in every frame"


def test_a_standing_body_faces_its_heading_with_the_z_up_global_orientation():
    """Global orientation = Rz(heading + 90 deg) Rx(+90 deg): template up (+Y) becomes world +Z."""
    sample = _clip("stand still", seed=5)
    up = sample.rotmats[:, 0] @ torch.tensor([0.0, 1.0, 0.0])
    assert torch.allclose(up, torch.tensor([0.0, 0.0, 1.0]).expand_as(up), atol=1e-5)
    heading = torch.atan2(*_facing(sample.rotmats)[0].flip(0))
    c, s = math.cos(heading + math.pi / 2), math.sin(heading + math.pi / 2)
    expected = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ torch.tensor(
        [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    assert torch.allclose(sample.rotmats[0, 0], expected, atol=1e-5)


@pytest.mark.parametrize("action", list(ACTIONS))
def test_clips_do_not_skate(action):
    for seed in range(3):
        sample = _clip(action, seed)
        assert foot_skating(sample.joints, FPS) < SKATING_BOUND, (action, seed)


def test_foot_skating_flags_a_body_that_glides_without_stepping():
    sample = _clip("stand still", seed=1)
    assert foot_skating(sample.joints, FPS) < 1e-4
    glide = torch.zeros_like(sample.joints)
    glide[:, :, 0] = torch.arange(sample.n_frames)[:, None] / FPS  # 1 m/s along x
    assert foot_skating(sample.joints + glide, FPS) == pytest.approx(1.0, abs=1e-3)
    # A walk whose root is held still drags its planted foot backwards at walking pace.
    walk = _clip("walk forward", seed=1, duration=3.0)
    treadmill = walk.joints.clone()
    treadmill[:, :, :2] -= walk.translation[:, None, :2]
    assert foot_skating(walk.joints, FPS) < SKATING_BOUND < 0.3 < foot_skating(treadmill, FPS)
    # Nothing in contact: no skating to measure.
    lifted = sample.joints.clone()
    lifted[..., 2] += 1.0
    assert foot_skating(lifted, FPS) == 0.0


@pytest.mark.parametrize("action", AIRBORNE)
def test_jumps_leave_the_ground_on_a_ballistic_arc(action):
    sample = _clip(action, seed=2, duration=3.0)
    lowest = sample.joints[:, FEET, 2].min(dim=1).values
    assert lowest.max() > (0.1 if action == "jump in place" else 0.05), "the feet should leave the floor"
    airborne = torch.nonzero(lowest > 0.02).flatten()
    # the longest airborne stretch: the pelvis height there follows h(t) = a t^2 + ..., a = -g/2
    runs = np.split(airborne.numpy(), np.flatnonzero(np.diff(airborne.numpy()) > 1) + 1)
    flight = max(runs, key=len)
    assert len(flight) >= 5
    t = flight / FPS
    curvature = np.polyfit(t, sample.translation[flight, 2].numpy().astype(np.float64), 2)[0]
    assert curvature == pytest.approx(-GRAVITY / 2, rel=0.1)
    # and it lands where it took off
    assert (sample.translation[-1, :2] - sample.translation[0, :2]).norm() < 0.1


@pytest.mark.parametrize("action, body_axis, sign", [
    ("walk forward", [0.0, 0.0, 1.0], 1.0), ("run", [0.0, 0.0, 1.0], 1.0),
    ("walk backward", [0.0, 0.0, 1.0], -1.0),
    ("side step left", [1.0, 0.0, 0.0], 1.0), ("side step right", [1.0, 0.0, 0.0], -1.0),
])
def test_locomotion_travels_the_way_the_body_faces(action, body_axis, sign):
    for seed in range(3):
        sample = _clip(action, seed, duration=3.0)
        direction = (sample.rotmats[0, 0] @ torch.tensor(body_axis))[:2]
        travel = sample.translation[-1, :2] - sample.translation[0, :2]
        assert travel.norm() > 0.5, (action, seed, travel)
        assert sign * float(travel @ direction) > 0.95 * float(travel.norm()), (action, seed)


@pytest.mark.parametrize("action, sign", [("turn left", 1.0), ("turn right", -1.0)])
def test_turns_change_the_heading_the_named_way(action, sign):
    for seed in range(3):
        facing = _facing(_clip(action, seed, duration=3.0).rotmats)
        start, end = facing[0], facing[-1]
        turned = math.atan2(float(start[0] * end[1] - start[1] * end[0]), float(start @ end))
        assert sign * turned > math.radians(60), (action, seed, math.degrees(turned))


def test_sequences_chain_labelled_segments_continuously():
    for sample in build_corpus(11, 12):
        frames = sample.n_frames
        assert 1 <= len(sample.actions) <= 4 and len(sample.texts) == len(sample.lengths) == len(sample.actions)
        assert sum(sample.lengths) == frames == sample.translation.shape[0] == sample.joints.shape[0]
        assert all(FPS - 1 <= n <= 5 * FPS + 1 for n in sample.lengths)
        for text, action in zip(sample.texts, sample.actions):
            assert text in ACTIONS[action].phrasings
        assert all(a != b for a, b in zip(sample.actions, sample.actions[1:]))
        # continuous: no joint pops between frames (the fastest limb here, a kicking foot, peaks at
        # ~13 m/s), the root moves at most at running pace, and the heading turns smoothly
        speed = (sample.joints[1:] - sample.joints[:-1]).norm(dim=-1) * FPS
        assert speed.max() < 15.0
        assert ((sample.translation[1:] - sample.translation[:-1]).norm(dim=-1) * FPS).max() < 4.5
        facing = _facing(sample.rotmats)
        assert (facing[1:] * facing[:-1]).sum(-1).min() > math.cos(math.radians(10))
        assert foot_skating(sample.joints, FPS) < 0.1  # transitions included


def test_a_walk_can_blend_into_a_run_and_stop_for_a_wave():
    sample = generate_sequence(np.random.default_rng(4), actions=["walk forward", "run", "wave right hand"],
                               durations=[2.0, 2.0, 2.0])
    assert sample.lengths == [60, 60, 60]
    position = sample.translation[:, :2]
    walk_speed = (position[55] - position[15]).norm() / (40 / FPS)
    run_speed = (position[110] - position[70]).norm() / (40 / FPS)
    assert 0.4 < walk_speed < run_speed
    assert (position[-1] - position[-20]).norm() < 0.02  # standing while waving
    # the right wrist rises above the head while waving
    assert sample.joints[150, 21, 2] > sample.joints[150, 15, 2]


def test_bad_requests_are_named():
    with pytest.raises(ValueError, match="unknown"):
        generate_sequence(np.random.default_rng(0), actions=["moonwalk"])
    with pytest.raises(ValueError, match="at least"):
        generate_sequence(np.random.default_rng(0), actions=["walk forward"], durations=[0.5])
    with pytest.raises(ValueError, match=r"\[T, 22, 3\]"):
        foot_skating(np.zeros((10, 3)), FPS)
