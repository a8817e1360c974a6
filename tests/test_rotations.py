import math

import pytest
import torch

from model_core.motion import rotations as rot


def random_rotations(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=gen, dtype=dtype)
    return rot.quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


def angle_between(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    rel = r1.transpose(-1, -2) @ r2
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.acos(cos)


def test_known_rotation_about_z():
    aa = torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64)
    r = rot.axis_angle_to_matrix(aa)
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(r, expected, atol=1e-12)
    q = rot.matrix_to_quaternion(r)
    s = math.sqrt(0.5)
    assert torch.allclose(q, torch.tensor([s, 0.0, 0.0, s], dtype=torch.float64), atol=1e-12)
    # +90 degrees about X maps Y-up (x, y, z) to Z-up (x, -z, y), model_core's convention.
    rx = rot.axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    p = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    assert torch.allclose(rx @ p, torch.tensor([0.1, -0.3, 0.2], dtype=torch.float64), atol=1e-12)


def test_quaternion_matrix_round_trip_any_leading_dims():
    r = random_rotations(60).reshape(3, 4, 5, 3, 3)
    q = rot.matrix_to_quaternion(r)
    assert q.shape == (3, 4, 5, 4)
    assert (q[..., 0] >= 0).all()
    assert torch.allclose(rot.quaternion_to_matrix(q), r, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-6, 1e-3, 1.0, 3.0, math.pi - 1e-6, math.pi])
def test_axis_angle_round_trip_near_zero_and_pi(angle):
    gen = torch.Generator().manual_seed(1)
    axis = torch.nn.functional.normalize(torch.randn(16, 3, generator=gen, dtype=torch.float64), dim=-1)
    r = rot.axis_angle_to_matrix(axis * angle)
    aa = rot.matrix_to_axis_angle(r)
    assert torch.isfinite(aa).all()
    assert torch.allclose(rot.axis_angle_to_matrix(aa), r, atol=1e-9)
    if angle < math.pi - 1e-3:  # at pi, axis and -axis are the same rotation
        assert torch.allclose(aa, axis * angle, atol=1e-9)


def test_half_turns_about_coordinate_axes():
    # Exactly 180 degrees: the trace is -1 and a naive w-based formula divides by zero.
    for axis in torch.eye(3, dtype=torch.float64):
        r = rot.axis_angle_to_matrix(axis * math.pi)
        q = rot.matrix_to_quaternion(r)
        assert torch.allclose(q.abs(), torch.cat([torch.zeros(1, dtype=torch.float64), axis]), atol=1e-12)
        assert torch.allclose(rot.matrix_to_axis_angle(r).abs(), axis * math.pi, atol=1e-9)


def test_axis_angle_gradient_is_finite_at_zero():
    aa = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rot.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()


def test_float32_round_trip():
    r = random_rotations(100, seed=3, dtype=torch.float32)
    assert torch.allclose(rot.quaternion_to_matrix(rot.matrix_to_quaternion(r)), r, atol=1e-5)
    assert torch.allclose(rot.axis_angle_to_matrix(rot.matrix_to_axis_angle(r)), r, atol=1e-5)


def test_quaternion_algebra_matches_matrices():
    ra, rb = random_rotations(20, seed=4), random_rotations(20, seed=5)
    qa, qb = rot.matrix_to_quaternion(ra), rot.matrix_to_quaternion(rb)
    assert torch.allclose(rot.quaternion_to_matrix(rot.quaternion_multiply(qa, qb)), ra @ rb, atol=1e-12)
    ident = rot.quaternion_multiply(qa, rot.quaternion_invert(qa))
    assert torch.allclose(ident, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64).expand(20, 4), atol=1e-12)
    v = torch.randn(20, 3, dtype=torch.float64)
    assert torch.allclose(rot.quaternion_apply(qa, v), (ra @ v[..., None])[..., 0], atol=1e-12)
    # Non-unit quaternions invert correctly too.
    q = torch.tensor([2.0, 1.0, -1.0, 0.5], dtype=torch.float64)
    prod = rot.quaternion_multiply(q, rot.quaternion_invert(q))
    assert torch.allclose(prod, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64), atol=1e-12)


def test_6d_rows_and_cols_are_the_right_halves():
    r = random_rotations(30, seed=6)
    rows = rot.matrix_to_rotation_6d_rows(r)
    cols = rot.matrix_to_rotation_6d_cols(r)
    assert torch.equal(rows, torch.cat([r[:, 0, :], r[:, 1, :]], dim=-1))
    assert torch.equal(cols, torch.cat([r[:, :, 0], r[:, :, 1]], dim=-1))
    assert torch.allclose(rot.rotation_6d_rows_to_matrix(rows), r, atol=1e-12)
    assert torch.allclose(rot.rotation_6d_cols_to_matrix(cols), r, atol=1e-12)
    # The two conventions differ: decoding a row-6D as columns gives the transpose, not R.
    assert torch.allclose(rot.rotation_6d_cols_to_matrix(rows), r.transpose(-1, -2), atol=1e-12)


def test_6d_decoding_of_noisy_input_is_gram_schmidt():
    gen = torch.Generator().manual_seed(7)
    d6 = torch.randn(50, 6, generator=gen, dtype=torch.float64)
    for decode, rows in ((rot.rotation_6d_rows_to_matrix, True), (rot.rotation_6d_cols_to_matrix, False)):
        r = decode(d6)
        eye = torch.eye(3, dtype=torch.float64).expand(50, 3, 3)
        assert torch.allclose(r @ r.transpose(-1, -2), eye, atol=1e-12)
        assert torch.allclose(torch.linalg.det(r), torch.ones(50, dtype=torch.float64), atol=1e-12)
        first = r[:, 0, :] if rows else r[:, :, 0]
        second = r[:, 1, :] if rows else r[:, :, 1]
        # b1 is a1's direction, b2 lies in the plane of a1, a2 on a2's side.
        assert torch.allclose(first, torch.nn.functional.normalize(d6[:, :3], dim=-1), atol=1e-12)
        assert ((second * d6[:, 3:]).sum(-1) > 0).all()


def test_continuous_quaternions_removes_sign_flips():
    t = torch.linspace(0, 4 * math.pi, 200, dtype=torch.float64)
    aa = torch.stack([torch.zeros_like(t), t, torch.zeros_like(t)], dim=-1)  # two full turns about Y
    q = rot.matrix_to_quaternion(rot.axis_angle_to_matrix(aa))  # w >= 0 forces sign jumps
    q = torch.stack([q, -q], dim=1)  # [T, 2, 4], a second channel with the opposite sign
    assert ((q[1:] - q[:-1]).norm(dim=-1) > 1.0).any()
    fixed = rot.continuous_quaternions(q)
    assert ((fixed[1:] * fixed[:-1]).sum(-1) >= 0).all()
    assert ((fixed[1:] - fixed[:-1]).norm(dim=-1) < 0.1).all()
    assert torch.allclose(rot.quaternion_to_matrix(fixed), rot.quaternion_to_matrix(q), atol=1e-12)


def test_rotation_between_general_parallel_and_opposite():
    gen = torch.Generator().manual_seed(8)
    a = torch.randn(40, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(40, 3, generator=gen, dtype=torch.float64)
    r = rot.rotation_between(a, b)
    an, bn = torch.nn.functional.normalize(a, dim=-1), torch.nn.functional.normalize(b, dim=-1)
    assert torch.allclose((r @ an[..., None])[..., 0], bn, atol=1e-12)
    # Minimal: the angle equals the angle between the directions, and the axis is a x b.
    assert torch.allclose(angle_between(torch.eye(3, dtype=torch.float64), r), torch.acos((an * bn).sum(-1)), atol=1e-9)
    assert torch.allclose(rot.rotation_between(a, 2 * a), torch.eye(3, dtype=torch.float64).expand(40, 3, 3), atol=1e-12)
    flipped = rot.rotation_between(a, -a)
    assert torch.allclose((flipped @ an[..., None])[..., 0], -an, atol=1e-12)
    assert torch.allclose(torch.linalg.det(flipped), torch.ones(40, dtype=torch.float64), atol=1e-12)
