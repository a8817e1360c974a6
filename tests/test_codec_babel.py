"""Babel 135-D codec: Globalvelandy forward/inverse, canonical heading, statistics files."""
import json
import math

import pytest
import torch

from model_core.motion.codecs.babel import BabelCodec, features_from_motion
from model_core.motion.rotations import axis_angle_to_matrix, matrix_to_axis_angle


def random_smooth_motion(frames=40, batch=(), seed=0, dtype=torch.float64):
    """Rotations that drift smoothly from a random start, and a wandering root at standing height."""
    generator = torch.Generator().manual_seed(seed)
    start = torch.randn(batch + (1, 22, 3), generator=generator, dtype=dtype)
    drift = 0.05 * torch.randn(batch + (frames, 22, 3), generator=generator, dtype=dtype)
    axis_angles = start + drift.cumsum(dim=-3)
    steps = 0.02 * torch.randn(batch + (frames, 3), generator=generator, dtype=dtype)
    translation = steps.cumsum(dim=-2) + torch.tensor([0.4, -1.2, 0.9], dtype=dtype)
    return axis_angle_to_matrix(axis_angles), translation


def yaw_matrix(angle, dtype=torch.float64):
    return axis_angle_to_matrix(torch.tensor([0.0, 0.0, angle], dtype=dtype))


@pytest.fixture(scope="module")
def codec():
    return BabelCodec.bundled()


def test_bundled_statistics_are_the_official_ones(codec):
    assert codec.mean.shape == (135,) and codec.std.shape == (135,)
    assert codec.mean[0].item() == pytest.approx(0.8606, abs=1e-4)  # root height
    assert codec.std[0].item() == pytest.approx(0.1546, abs=1e-4)


@pytest.mark.parametrize("batch", [(), (3,)])
def test_decode_inverts_encode_up_to_the_canonical_heading(codec, batch):
    rotmats, translation = random_smooth_motion(batch=batch)
    features = codec.encode(rotmats, translation)
    assert features.shape == batch + (40, 135)
    decoded_rotmats, decoded_translation = codec.decode(features)

    torch.testing.assert_close(decoded_rotmats[..., 1:, :, :], rotmats[..., 1:, :, :], atol=1e-9, rtol=0)
    # The whole motion was turned by one rotation about the vertical axis ...
    turn = decoded_rotmats[..., :1, 0, :, :] @ rotmats[..., :1, 0, :, :].transpose(-1, -2)
    torch.testing.assert_close(turn[..., 2, :], torch.tensor([0.0, 0.0, 1.0], dtype=turn.dtype).expand_as(turn[..., 2, :]),
                               atol=1e-9, rtol=0)
    torch.testing.assert_close(decoded_rotmats[..., 0, :, :], turn @ rotmats[..., 0, :, :], atol=1e-9, rtol=0)
    # ... the trajectory turned with it and starts at the xy origin, the height untouched.
    relative_xy = translation[..., :2] - translation[..., :1, :2]
    expected_xy = (turn[..., :2, :2] @ relative_xy[..., None]).squeeze(-1)
    torch.testing.assert_close(decoded_translation[..., :2], expected_xy, atol=1e-9, rtol=0)
    torch.testing.assert_close(decoded_translation[..., 2], translation[..., 2], atol=1e-9, rtol=0)


def test_canonical_heading_faces_minus_x_for_a_pure_yaw_start(codec):
    rotmats, translation = random_smooth_motion(seed=1)
    rotmats[0, 0] = yaw_matrix(1.1)
    decoded_rotmats, _ = codec.decode(codec.encode(rotmats, translation))
    # yaw + pi/2 is removed, so a body starting with pure yaw psi ends up at yaw -pi/2.
    torch.testing.assert_close(decoded_rotmats[0, 0], yaw_matrix(-math.pi / 2), atol=1e-9, rtol=0)


def test_canonical_features_do_not_depend_on_the_world_heading(codec):
    rotmats, translation = random_smooth_motion(seed=2)
    rotmats[0, 0] = yaw_matrix(0.3)  # the axis-angle z-component is the exact heading only for pure yaw
    turn = yaw_matrix(2.0)
    turned_rotmats = rotmats.clone()
    turned_rotmats[:, 0] = turn @ rotmats[:, 0]
    turned_translation = (turn @ translation[..., None]).squeeze(-1)
    torch.testing.assert_close(codec.encode(turned_rotmats, turned_translation),
                               codec.encode(rotmats, translation), atol=1e-6, rtol=0)


def test_encode_inverts_decode_on_canonical_features(codec):
    rotmats, translation = random_smooth_motion(seed=3)
    # Canonical: the first root's axis-angle has z = -pi/2, so canonicalisation is the identity.
    rotmats[0, 0] = axis_angle_to_matrix(torch.tensor([0.2, -0.1, -math.pi / 2], dtype=torch.float64))
    assert matrix_to_axis_angle(rotmats[0, 0])[2].item() == pytest.approx(-math.pi / 2, abs=1e-12)
    features = codec.encode(rotmats, translation, canonicalize=False)
    again = codec.encode(*codec.decode(features))
    torch.testing.assert_close(again, features, atol=1e-6, rtol=0)


def test_uncanonicalised_round_trip_keeps_the_world_frame(codec):
    rotmats, translation = random_smooth_motion(seed=4, batch=(2,))
    decoded_rotmats, decoded_translation = codec.decode(codec.encode(rotmats, translation, canonicalize=False))
    torch.testing.assert_close(decoded_rotmats, rotmats, atol=1e-9, rtol=0)
    torch.testing.assert_close(decoded_translation[..., :2], translation[..., :2] - translation[..., :1, :2],
                               atol=1e-9, rtol=0)


def test_feature_layout_and_normalisation(codec):
    rotmats, translation = random_smooth_motion(seed=5)
    raw = features_from_motion(rotmats, translation, canonicalize=False)
    assert raw[:, 0].tolist() == translation[:, 2].tolist()
    assert raw[0, 1:3].tolist() == [0.0, 0.0]
    torch.testing.assert_close(raw[1:, 1:3], translation[1:, :2] - translation[:-1, :2])
    torch.testing.assert_close(raw[:, 3:9], rotmats[:, 0, :2, :].reshape(-1, 6))  # first two rows
    normalised = codec.encode(rotmats, translation, canonicalize=False)
    torch.testing.assert_close(normalised, (raw - codec.mean.double()) / (codec.std.double() + 1e-12))
    torch.testing.assert_close(codec.denormalize(normalised), raw)


def test_float32_round_trip(codec):
    rotmats, translation = random_smooth_motion(seed=6, dtype=torch.float32)
    decoded_rotmats, _ = codec.decode(codec.encode(rotmats, translation))
    assert decoded_rotmats.dtype == torch.float32
    torch.testing.assert_close(decoded_rotmats[:, 1:], rotmats[:, 1:], atol=1e-5, rtol=0)


def test_wrong_shapes_are_named(codec):
    with pytest.raises(ValueError, match=r"\[\.\.\., T, 135\].*HumanMLCodec"):
        codec.decode(torch.zeros(10, 263))
    with pytest.raises(ValueError, match=r"22, 3, 3"):
        codec.encode(torch.eye(3).expand(10, 24, 3, 3), torch.zeros(10, 3))
    with pytest.raises(ValueError, match=r"translation"):
        codec.encode(torch.eye(3).expand(10, 22, 3, 3), torch.zeros(9, 3))


def test_user_statistics_override_the_bundled_ones(tmp_path):
    mean, std = torch.linspace(-1, 1, 135), torch.linspace(0.1, 2, 135)
    path = tmp_path / "stats.json"
    path.write_text(json.dumps({"mean": mean.tolist(), "std": std.tolist()}))
    from_json = BabelCodec.from_files(path)
    torch.testing.assert_close(from_json.mean, mean)
    torch.testing.assert_close(from_json.std, std)

    folder = tmp_path / "babel-amass"
    folder.mkdir()
    torch.save(mean, folder / "rfeats_mean.pt")
    torch.save(std, folder / "rfeats_std.pt")
    torch.testing.assert_close(BabelCodec.from_files(folder).std, std)

    torch.testing.assert_close(BabelCodec.from_stats(mean, std).mean, mean)


def test_bad_statistics_files_get_clear_errors(tmp_path):
    short = tmp_path / "short.json"
    short.write_text(json.dumps({"mean": [0.0] * 134, "std": [1.0] * 134}))
    with pytest.raises(ValueError, match=r"\(135,\)"):
        BabelCodec.from_files(short)
    not_stats = tmp_path / "other.json"
    not_stats.write_text(json.dumps({"weights": []}))
    with pytest.raises(ValueError, match="'mean' and 'std'"):
        BabelCodec.from_files(not_stats)
    with pytest.raises(FileNotFoundError, match="rfeats_mean.pt"):
        BabelCodec.from_files(tmp_path)
    with pytest.raises(FileNotFoundError):
        BabelCodec.from_files(tmp_path / "missing.json")
