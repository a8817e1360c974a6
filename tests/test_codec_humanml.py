"""HumanML3D 263-D codec, checked against a released clip (features + joints of sample 012314)."""
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from model_core.motion.codecs.humanml import HumanMLCodec, features_from_joints, recover_from_ric, to_z_up
from model_core.motion.codecs.humanml_ik import qbetween, qrot
from model_core.motion.rotations import axis_angle_to_matrix

GOLDEN = Path(__file__).parent / "data" / "humanml3d_golden"
FEATURE_GROUPS = {"root yaw velocity": (0, 1), "root xz velocity": (1, 3), "root height": (3, 4),
                  "ric": (4, 67), "rot6d": (67, 193), "local velocity": (193, 259), "contacts": (259, 263)}


@pytest.fixture(scope="module")
def golden_features():
    return torch.from_numpy(np.load(GOLDEN / "new_joint_vecs_012314.npy"))  # [170, 263]


@pytest.fixture(scope="module")
def golden_joints():
    return torch.from_numpy(np.load(GOLDEN / "new_joints_012314.npy"))  # [170, 22, 3]


@pytest.fixture(scope="module")
def computed_features(golden_joints):
    return features_from_joints(golden_joints)


@pytest.fixture(scope="module")
def codec():
    return HumanMLCodec.bundled()


def test_recover_from_ric_reproduces_the_released_joints(golden_features, golden_joints):
    joints = recover_from_ric(golden_features)
    assert joints.shape == (170, 22, 3)
    assert (joints - golden_joints).abs().max().item() <= 1e-4


def test_recover_joints_unnormalises_first(codec, golden_features, golden_joints):
    normalised = codec.normalize(golden_features)
    torch.testing.assert_close(codec.denormalize(normalised), golden_features, atol=1e-5, rtol=0)
    assert (codec.recover_joints(normalised) - golden_joints).abs().max().item() <= 1e-4
    batched = codec.recover_joints(normalised.expand(2, -1, -1))
    assert batched.shape == (2, 170, 22, 3)


def test_feature_pipeline_reproduces_the_released_features(computed_features, golden_features):
    # The joints file has 170 frames (the clip's last raw frame is gone), so 169 feature rows come back.
    assert computed_features.shape == (169, 263)
    assert computed_features.dtype == torch.float32
    error = (computed_features - golden_features[:169]).abs()
    for name, (start, stop) in FEATURE_GROUPS.items():
        assert error[:120, start:stop].max().item() <= 2e-4, name
    # The contacts are binary and must agree on every frame.
    assert torch.equal(computed_features[:, 259:], golden_features[:169, 259:])


def test_feature_pipeline_tail_stays_within_the_documented_deviation(computed_features, golden_features):
    # HumanML3D's motion_process.py: near the end the sigma-20 heading smoothing sees one frame fewer than the
    # original did, and deviations grow to "<= 1.3e-2" (two significant digits; 1.32e-2 measured here).
    tail = (computed_features - golden_features[:169]).abs().max().item()
    assert round(tail, 3) <= 1.3e-2


def test_feature_pipeline_is_invariant_to_placement_heading_and_scale(golden_joints, computed_features):
    turn = axis_angle_to_matrix(torch.tensor([0.0, 0.7, 0.0], dtype=torch.float64))  # about Y (up)
    moved = (golden_joints.double() @ turn.T) * 1.1 + torch.tensor([1.0, 0.3, -2.0], dtype=torch.float64)
    features = features_from_joints(moved)
    assert (features - computed_features).abs().max().item() <= 1e-4
    assert torch.equal(features[:, 259:], computed_features[:, 259:])


def test_recover_from_ric_inverts_the_feature_pipeline(golden_joints, computed_features):
    # The golden joints already stand on the floor at the origin facing +Z, so they come back as they are.
    joints = recover_from_ric(computed_features)
    assert (joints - golden_joints[:169]).abs().max().item() <= 1e-4


def test_to_z_up_turns_y_up_into_z_up(golden_joints):
    z_up = to_z_up(golden_joints)
    turn = axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0]))
    torch.testing.assert_close(z_up, golden_joints @ turn.T, atol=1e-6, rtol=0)
    head, pelvis = 15, 0  # the clip starts standing upright
    assert z_up[0, head, 2] > z_up[0, pelvis, 2] + 0.4
    assert (z_up[..., 2] >= -1e-6).all()  # on the floor (Y = 0 becomes Z = 0)


def test_qbetween_handles_opposite_directions():
    a = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.4, 0.5]])
    b = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [-0.3, -0.4, -0.5]])
    quats = qbetween(a, b)
    assert torch.isfinite(quats).all()
    torch.testing.assert_close(quats.norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(qrot(quats, a / a.norm(dim=-1, keepdim=True)), b / b.norm(dim=-1, keepdim=True),
                               atol=1e-6, rtol=0)


def test_arms_straight_up_give_finite_features(golden_joints):
    joints = golden_joints.clone()
    for shoulder, elbow, wrist in ((16, 18, 20), (17, 19, 21)):  # upper arm exactly opposite its rest direction
        upper = (joints[:, elbow] - joints[:, shoulder]).norm(dim=-1, keepdim=True)
        fore = (joints[:, wrist] - joints[:, elbow]).norm(dim=-1, keepdim=True)
        up = torch.tensor([0.0, 1.0, 0.0])
        joints[:, elbow] = joints[:, shoulder] + upper * up
        joints[:, wrist] = joints[:, elbow] + fore * up
    assert torch.isfinite(features_from_joints(joints)).all()


def test_wrong_shapes_are_named(codec):
    with pytest.raises(ValueError, match=r"\[\.\.\., T, 263\].*BabelCodec"):
        codec.recover_joints(torch.zeros(10, 135))
    with pytest.raises(ValueError, match=r"\[T, 22, 3\]"):
        features_from_joints(torch.zeros(10, 24, 3))
    with pytest.raises(ValueError, match=r"T >= 2"):
        features_from_joints(torch.zeros(1, 22, 3))


def test_user_statistics_override_the_bundled_ones(tmp_path, codec):
    mean, std = np.linspace(-1, 1, 263, dtype=np.float32), np.linspace(0.1, 2, 263, dtype=np.float32)
    np.save(tmp_path / "Mean.npy", mean)
    np.save(tmp_path / "Std.npy", std)
    user = HumanMLCodec.from_files(tmp_path / "Mean.npy", tmp_path / "Std.npy")
    assert np.array_equal(user.mean.numpy(), mean) and np.array_equal(user.std.numpy(), std)
    assert not torch.equal(user.mean, codec.mean)
    assert codec.mean[3].item() == pytest.approx(0.93855, abs=1e-4)  # bundled: HumanML3D's root height


def test_bad_statistics_files_get_clear_errors(tmp_path):
    np.save(tmp_path / "Mean.npy", np.zeros(251, dtype=np.float32))
    np.save(tmp_path / "Std.npy", np.ones(263, dtype=np.float32))
    with pytest.raises(ValueError, match=r"mean must have shape \(263,\)"):
        HumanMLCodec.from_files(tmp_path / "Mean.npy", tmp_path / "Std.npy")
    np.save(tmp_path / "Zero.npy", np.zeros(263, dtype=np.float32))
    with pytest.raises(ValueError, match="positive"):
        HumanMLCodec.from_files(tmp_path / "Std.npy", tmp_path / "Zero.npy")
    with pytest.raises(FileNotFoundError, match="Missing.npy"):
        HumanMLCodec.from_files(tmp_path / "Missing.npy", tmp_path / "Std.npy")
