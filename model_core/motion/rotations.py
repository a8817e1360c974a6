"""Rotation conversions on torch tensors with any leading dimensions.

Conventions: quaternions are (w, x, y, z); Babel's 6-D rotation is the first two
ROWS of the matrix, HumanML3D's the first two COLUMNS. Every conversion is written to stay exact near
the awkward angles (0 and pi), because motion data spends a lot of time near both.
"""
import torch
from torch import Tensor

_SMALL_ANGLE = 1e-4  # below this (radians) the Taylor series is exact to float64 rounding


def _skew(v: Tensor) -> Tensor:
    """[..., 3] -> [..., 3, 3] cross-product matrix K with K @ u == v x u."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rodrigues: [..., 3] axis * angle -> [..., 3, 3]. Taylor terms near 0 keep it smooth and finite."""
    theta_sq = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # [..., 1, 1]
    small = theta_sq < _SMALL_ANGLE**2
    safe_theta = torch.where(small, torch.ones_like(theta_sq), theta_sq).sqrt()  # no inf grad at 0
    sin_term = torch.where(small, 1.0 - theta_sq / 6.0, torch.sin(safe_theta) / safe_theta)
    cos_term = torch.where(small, 0.5 - theta_sq / 24.0, (1.0 - torch.cos(safe_theta)) / safe_theta**2)
    skew = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + sin_term * skew + cos_term * (skew @ skew)


def matrix_to_quaternion(matrix: Tensor) -> Tensor:
    """[..., 3, 3] -> unit quaternion [..., 4] with w >= 0 (Shepperd's method).

    Each of the four candidate formulas divides by one of 4w^2, 4x^2, 4y^2, 4z^2; taking the one with
    the largest denominator keeps the result accurate for every rotation, including 180 degrees.
    """
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_quaternion expects [..., 3, 3], got {tuple(matrix.shape)}")
    m = matrix.reshape(matrix.shape[:-2] + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    # 4 * (w^2, x^2, y^2, z^2)
    four_sq = torch.stack([
        1.0 + m00 + m11 + m22,
        1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22,
        1.0 - m00 - m11 + m22,
    ], dim=-1)
    # Row k is (4 q_k) * q: the quaternion scaled by four times its k-th component.
    scaled = torch.stack([
        torch.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
        torch.stack([m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20], dim=-1),
        torch.stack([m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21], dim=-1),
        torch.stack([m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]], dim=-1),
    ], dim=-2)  # [..., 4, 4]
    best = four_sq.argmax(dim=-1)  # [...]
    denom = 2.0 * four_sq.clamp_min(1e-12).sqrt()  # 4 |q_k|
    chosen = torch.gather(scaled, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    chosen_denom = torch.gather(denom, -1, best[..., None])
    quat = chosen / chosen_denom
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return torch.where(quat[..., :1] < 0, -quat, quat)


def quaternion_to_matrix(quaternion: Tensor) -> Tensor:
    """[..., 4] (w, x, y, z), any norm > 0 -> [..., 3, 3]."""
    w, x, y, z = quaternion.unbind(-1)
    two_s = 2.0 / (quaternion * quaternion).sum(-1)
    flat = torch.stack([
        1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
        two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
        two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
    ], dim=-1)
    return flat.reshape(quaternion.shape[:-1] + (3, 3))


def quaternion_to_axis_angle(quaternion: Tensor) -> Tensor:
    """[..., 4] -> [..., 3] with angle in [0, pi]."""
    quaternion = quaternion / quaternion.norm(dim=-1, keepdim=True)
    quaternion = torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)
    vec = quaternion[..., 1:]
    sin_half = vec.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(sin_half, quaternion[..., :1])
    small = sin_half < _SMALL_ANGLE
    safe_sin = torch.where(small, torch.ones_like(sin_half), sin_half)
    # angle / sin(angle/2) -> 2 + angle^2 / 24 as angle -> 0
    factor = torch.where(small, 2.0 + angle * angle / 24.0, angle / safe_sin)
    return vec * factor


def matrix_to_axis_angle(matrix: Tensor) -> Tensor:
    """[..., 3, 3] -> [..., 3]; goes through Shepperd's quaternion so it is exact near 0 and pi."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def quaternion_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b (apply b first, then a), broadcasting over leading dims."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quaternion_invert(quaternion: Tensor) -> Tensor:
    """Inverse (conjugate / |q|^2), so it is also right for non-unit quaternions."""
    conj = quaternion * quaternion.new_tensor([1.0, -1.0, -1.0, -1.0])
    return conj / (quaternion * quaternion).sum(-1, keepdim=True)


def quaternion_apply(quaternion: Tensor, vector: Tensor) -> Tensor:
    """Rotate [..., 3] vectors by unit quaternions [..., 4]: v + 2w(u x v) + 2u x (u x v)."""
    w = quaternion[..., :1]
    u = quaternion[..., 1:]
    u, vector = torch.broadcast_tensors(u, vector)
    w = w.expand(u.shape[:-1] + (1,))
    uv = torch.linalg.cross(u, vector, dim=-1)
    return vector + 2.0 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


def _gram_schmidt(a1: Tensor, a2: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return b1, b2, b3


def matrix_to_rotation_6d_rows(matrix: Tensor) -> Tensor:
    """Babel / PyTorch3D 6-D: [R[0, :], R[1, :]] -> [..., 6]."""
    return matrix[..., :2, :].reshape(matrix.shape[:-2] + (6,))


def rotation_6d_rows_to_matrix(d6: Tensor) -> Tensor:
    """Babel / PyTorch3D decoding: Gram-Schmidt, the three vectors stacked as ROWS."""
    return torch.stack(_gram_schmidt(d6[..., :3], d6[..., 3:]), dim=-2)


def matrix_to_rotation_6d_cols(matrix: Tensor) -> Tensor:
    """HumanML3D cont6d: [R[:, 0], R[:, 1]] -> [..., 6]."""
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


def rotation_6d_cols_to_matrix(d6: Tensor) -> Tensor:
    """HumanML3D cont6d decoding: Gram-Schmidt, the three vectors stacked as COLUMNS."""
    return torch.stack(_gram_schmidt(d6[..., :3], d6[..., 3:]), dim=-1)


def continuous_quaternions(quaternions: Tensor) -> Tensor:
    """[T, ..., 4]: flip signs along time so that q_t . q_{t-1} >= 0 (no jumps in keyframe curves)."""
    if quaternions.shape[0] < 2:
        return quaternions.clone()
    dots = (quaternions[1:] * quaternions[:-1]).sum(-1)  # [T-1, ...]
    flips = (dots < 0).to(torch.int64)
    # A frame is negated when an odd number of sign changes happened before it.
    parity = torch.cat([torch.zeros_like(flips[:1]), flips.cumsum(0)], dim=0) % 2
    sign = 1.0 - 2.0 * parity.to(quaternions.dtype)
    return quaternions * sign[..., None]


def rotation_between(a: Tensor, b: Tensor) -> Tensor:
    """Minimal rotation [..., 3, 3] taking direction a onto direction b (neither needs unit length).

    For opposite directions the axis is any vector perpendicular to a (the rotation is then a half
    turn, and which half turn is a free choice); it is picked from the coordinate axis least aligned
    with a, so it is deterministic.
    """
    a = torch.nn.functional.normalize(a, dim=-1)
    b = torch.nn.functional.normalize(b, dim=-1)
    a, b = torch.broadcast_tensors(a, b)
    cos = (a * b).sum(-1, keepdim=True)
    axis = torch.linalg.cross(a, b, dim=-1)
    quat = torch.cat([1.0 + cos, axis], dim=-1)  # unnormalised (w, x, y, z), w = 2 cos^2(theta/2)
    # Opposite directions: w and axis vanish together; use a half turn about a perpendicular axis.
    least_aligned = torch.nn.functional.one_hot(a.abs().argmin(-1), 3).to(a.dtype)
    perpendicular = torch.nn.functional.normalize(torch.linalg.cross(a, least_aligned, dim=-1), dim=-1)
    half_turn = torch.cat([torch.zeros_like(cos), perpendicular], dim=-1)
    opposite = (1.0 + cos) < 1e-7
    quat = torch.where(opposite, half_turn, quat)
    return quaternion_to_matrix(quat / quat.norm(dim=-1, keepdim=True))
