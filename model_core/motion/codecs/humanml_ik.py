"""HumanML3D's own skeleton math (common/skeleton.py, common/quaternion.py), reproduced quirk for quirk.

The 263-D features of the released dataset were computed with this swing-only IK, not with SMPL
rotations, so training data made here has to follow it exactly: the forward direction uses
`across = (p1 - p2) + (p17 - p16)` (hip term left<-right, shoulder term left->right), the forward is
Gaussian-smoothed over time (sigma 20 frames, edges repeated), the root of frame 0 is forced to the
identity, every chain restarts from the root, and all quaternion arithmetic runs in float32.
"""
import torch
from torch import Tensor

from ..rotations import quaternion_apply, quaternion_multiply

NUM_JOINTS = 22
KINEMATIC_CHAIN = ((0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21),
                   (9, 13, 16, 18, 20))
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
# Unit rest direction of each bone (t2m_raw_offsets).
RAW_OFFSETS = torch.tensor([
    [0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0],
    [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1],
    [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0]], dtype=torch.float64)
# Bone lengths (m) of the target skeleton every clip is retargeted to (frame 0 of clip 000021).
TARGET_BONE_LENGTHS = torch.tensor([
    0.0, 0.10307, 0.10988, 0.13157, 0.39362, 0.39019, 0.14319, 0.43243, 0.42564, 0.05736, 0.14338,
    0.14942, 0.21936, 0.13749, 0.14338, 0.10304, 0.13161, 0.12298, 0.25684, 0.26309, 0.26601, 0.26988],
    dtype=torch.float64)
TARGET_OFFSETS = RAW_OFFSETS * TARGET_BONE_LENGTHS[:, None]
# Indices unpacked as (l_hip, r_hip, sdr_r, sdr_l) by the IK; the names do not match SMPL's order.
FACE_JOINTS = (2, 1, 17, 16)
SMOOTH_SIGMA = 20.0
_UP = (0.0, 1.0, 0.0)
_FORWARD = (0.0, 0.0, 1.0)


def qbetween(v0: Tensor, v1: Tensor) -> Tensor:
    """HumanML3D's qbetween in float32: normalise([|a||b| + a.b, a x b]), the rotation taking a onto b.

    For opposite directions (which the original turns into NaN) it returns a half turn about an axis
    perpendicular to a.
    """
    v0, v1 = torch.broadcast_tensors(v0.float(), v1.float())
    lengths = torch.sqrt((v0 ** 2).sum(-1, keepdim=True) * (v1 ** 2).sum(-1, keepdim=True))
    quat = torch.cat([lengths + (v0 * v1).sum(-1, keepdim=True), torch.linalg.cross(v0, v1, dim=-1)], dim=-1)
    norm = quat.norm(dim=-1, keepdim=True)
    least_aligned = torch.nn.functional.one_hot(v0.abs().argmin(-1), 3).to(v0.dtype)
    perpendicular = torch.nn.functional.normalize(torch.linalg.cross(v0, least_aligned, dim=-1), dim=-1)
    half_turn = torch.cat([torch.zeros_like(lengths), perpendicular], dim=-1)
    return torch.where(norm <= 1e-6 * lengths, half_turn, quat / norm.clamp_min(1e-30))


def qmul(a: Tensor, b: Tensor) -> Tensor:
    return quaternion_multiply(a.float(), b.float())


def qinv(q: Tensor) -> Tensor:
    """Conjugate, as HumanML3D's qinv (its quaternions are unit by construction)."""
    return q.float() * q.new_tensor([1.0, -1.0, -1.0, -1.0], dtype=torch.float32)


def qrot(q: Tensor, v: Tensor) -> Tensor:
    return quaternion_apply(q.float(), v.float())


def gaussian_filter_time(signal: Tensor, sigma: float) -> Tensor:
    """scipy.ndimage.gaussian_filter1d(signal, sigma, axis=0, mode='nearest') in float64 (truncate 4)."""
    radius = int(4.0 * sigma + 0.5)
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-0.5 * offsets ** 2 / sigma ** 2)
    kernel = kernel / kernel.sum()
    x = signal.double().reshape(signal.shape[0], -1).T[:, None, :]  # [C, 1, T]
    padded = torch.nn.functional.pad(x, (radius, radius), mode="replicate")
    return torch.nn.functional.conv1d(padded, kernel[None, None, :]).squeeze(1).T.reshape(signal.shape)


def _normalize(v: Tensor) -> Tensor:
    return v / torch.sqrt((v ** 2).sum(-1, keepdim=True))


def facing_direction(joints: Tensor, smooth: bool) -> Tensor:
    """[T, 22, 3] -> unit forward (horizontal) [T, 3] in float64, the IK's quirky across vector."""
    left_hip, right_hip, right_shoulder, left_shoulder = FACE_JOINTS
    across = (joints[:, right_hip] - joints[:, left_hip]) + (joints[:, right_shoulder] - joints[:, left_shoulder])
    across = _normalize(across.double())
    forward = torch.linalg.cross(across.new_tensor(_UP).expand_as(across), across, dim=-1)
    if smooth:
        forward = gaussian_filter_time(forward, SMOOTH_SIGMA)
    return _normalize(forward)


def inverse_kinematics(joints: Tensor, smooth_forward: bool = False) -> Tensor:
    """HumanML3D inverse_kinematics_np: positions [T, 22, 3] -> local quaternions [T, 22, 4] (float32).

    Joint 0 is the root yaw turning the body's forward onto +Z (identity at frame 0); each bone gets the
    minimal swing from its rest direction, relative to its chain's running rotation.
    """
    forward = facing_direction(joints, smooth_forward)
    root = qbetween(forward, forward.new_tensor(_FORWARD).expand_as(forward))
    root[0] = root.new_tensor([1.0, 0.0, 0.0, 0.0])
    quats = [None] * NUM_JOINTS
    quats[0] = root
    for chain in KINEMATIC_CHAIN:
        running = root
        for parent, child in zip(chain[:-1], chain[1:]):
            direction = _normalize(joints[:, child] - joints[:, parent])
            swing = qbetween(RAW_OFFSETS[child].expand_as(direction), direction)
            local = qmul(qinv(running), swing)
            quats[child] = local
            running = qmul(running, local)
    return torch.stack(quats, dim=1)


def forward_kinematics(quats: Tensor, root_positions: Tensor, offsets: Tensor) -> Tensor:
    """HumanML3D forward_kinematics_np: quats [T, 22, 4], root [T, 3], offsets [22, 3] -> [T, 22, 3]
    (float64 positions accumulated from float32 rotated offsets, as the original's numpy arrays)."""
    joints = [None] * NUM_JOINTS
    joints[0] = root_positions.double()
    for chain in KINEMATIC_CHAIN:
        running = quats[:, 0]
        for parent, child in zip(chain[:-1], chain[1:]):
            running = qmul(running, quats[:, child])
            joints[child] = qrot(running, offsets[child].expand(len(quats), 3)).double() + joints[parent]
    return torch.stack(joints, dim=1)


def bone_lengths(pose: Tensor) -> Tensor:
    """[22, 3] one frame -> [22] distance of each joint to its parent (0 for the root)."""
    lengths = [pose.new_zeros(())] + [(pose[j] - pose[PARENTS[j]]).norm() for j in range(1, NUM_JOINTS)]
    return torch.stack(lengths)
