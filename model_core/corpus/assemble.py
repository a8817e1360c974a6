"""Turn a ClipProgram into SMPL local rotations and a root translation that plants the feet.

Steps: angles -> rotations; ankles set so each foot is flat and faces the heading (times the
program's extra ankle pose); global orientation = heading about world Z . Rx(+90 deg) (Y-up template
into the Z-up world) . the body's own tilt; forward kinematics at zero translation; then the root
translation is derived, not animated: horizontally it moves opposite to the planted foot's
displacement (so that foot stays put), vertically it puts the lowest foot joint on the floor z = 0,
with a ballistic arc added while airborne.
"""
import math
from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from ..motion.rotations import quaternion_multiply, quaternion_to_matrix
from ..motion.skeleton import Skeleton, default_skeleton, forward_kinematics
from .poses import ANKLE, FOOT, HIP, KNEE, NUM_JOINTS, ClipProgram

FEET = (ANKLE["left"], ANKLE["right"], FOOT["left"], FOOT["right"])
CONTACT_SHARPNESS = 0.005  # m: height difference at which the lower foot takes ~73% of the anchor


@lru_cache(maxsize=1)
def corpus_skeleton() -> Skeleton:
    """The default SMPL body (22 joints) every corpus clip is built on."""
    return default_skeleton().subset(NUM_JOINTS)


@lru_cache(maxsize=1)
def leg_geometry() -> dict[str, tuple[float, float, float, float]]:
    """Per leg: (thigh length, shin length, forward tilt, leftward tilt) of the rest hip-to-ankle line.

    The SMPL rest legs are not plumb (the shins lean back a few degrees, the knees splay), so gaits
    steer the hip-to-ankle line rather than the hip angle to get mirror-symmetric strides.
    """
    rest = corpus_skeleton().rest_joints.double()
    geometry = {}
    for side in ("left", "right"):
        hip, knee, ankle = rest[HIP[side]], rest[KNEE[side]], rest[ANKLE[side]]
        leg = ankle - hip
        geometry[side] = (float((knee - hip).norm()), float((ankle - knee).norm()),
                          math.atan2(float(leg[2]), float(-leg[1])), math.atan2(float(leg[0]), float(-leg[1])))
    return geometry


def _axis_quaternion(angle: Tensor, axis: int) -> Tensor:
    """Rotation by `angle` about a coordinate axis, as a (w, x, y, z) quaternion [..., 4]."""
    half = 0.5 * angle
    quaternion = torch.zeros(angle.shape + (4,), dtype=angle.dtype)
    quaternion[..., 0] = torch.cos(half)
    quaternion[..., 1 + axis] = torch.sin(half)
    return quaternion


def _axis_rotation(angle: Tensor, axis: int) -> Tensor:
    return quaternion_to_matrix(_axis_quaternion(angle, axis))


def euler_to_matrix(angles: Tensor) -> Tensor:
    """[..., 3] (pitch about X, yaw about Y, roll about Z) -> Ry @ Rx @ Rz [..., 3, 3]."""
    yaw, pitch, roll = (_axis_quaternion(angles[..., i], i) for i in (1, 0, 2))
    return quaternion_to_matrix(quaternion_multiply(yaw, quaternion_multiply(pitch, roll)))


def _flat_feet(local: Tensor, ankle_extra: Tensor) -> Tensor:
    """Ankle rotations that undo body tilt, hip and knee, so the foot keeps its rest orientation."""
    local = local.clone()
    for index, side in enumerate(("left", "right")):
        chain = local[:, 0] @ local[:, HIP[side]] @ local[:, KNEE[side]]
        local[:, ANKLE[side]] = chain.transpose(-1, -2) @ ankle_extra[:, index]
    return local


def airborne_spans(airborne: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) frame ranges where airborne > 0.5."""
    flags = np.concatenate([[False], airborne > 0.5, [False]])
    edges = np.flatnonzero(flags[1:] != flags[:-1])
    return list(zip(edges[::2], edges[1::2]))


def _root_height(joints: Tensor, program: ClipProgram) -> Tensor:
    """Lowest foot joint on the floor; in flight the standing height is bridged and the arc added."""
    standing = -joints[:, FEET, 2].amin(dim=1)  # [T]
    height = standing.clone()
    for start, end in airborne_spans(program.airborne):
        before, after = max(start - 1, 0), min(end, len(height) - 1)
        blend = torch.linspace(0.0, 1.0, end - start + 2, dtype=height.dtype)[1:-1]
        height[start:end] = standing[before] + blend * (standing[after] - standing[before])
    height = height + torch.as_tensor(program.lift, dtype=height.dtype)
    return torch.maximum(height, standing)  # a foot never dips below the floor


def _root_horizontal(joints: Tensor, program: ClipProgram) -> Tensor:
    """Integrate minus the planted foot's horizontal displacement (cumulative, so it is continuous)."""
    left, right = joints[:, FOOT["left"]], joints[:, FOOT["right"]]
    height_left = joints[:, (ANKLE["left"], FOOT["left"]), 2].amin(dim=1)
    height_right = joints[:, (ANKLE["right"], FOOT["right"]), 2].amin(dim=1)
    lower_is_left = torch.sigmoid((height_right - height_left) / CONTACT_SHARPNESS)
    anchor = torch.as_tensor(program.lower_foot_anchor, dtype=joints.dtype)
    weight_left = (anchor * lower_is_left + (1.0 - anchor) * 0.5)[1:, None]
    step = weight_left * (left[1:, :2] - left[:-1, :2]) + (1.0 - weight_left) * (right[1:, :2] - right[:-1, :2])
    return torch.cat([torch.zeros_like(step[:1]), -step.cumsum(dim=0)], dim=0)


def standing_heights(angles: np.ndarray) -> np.ndarray:
    """Root height [N] that puts the lowest foot joint on the floor, for poses [N, 22, 3] (flat feet)."""
    local = euler_to_matrix(torch.as_tensor(angles, dtype=torch.float32))
    local = _flat_feet(local, torch.eye(3).expand(local.shape[0], 2, 3, 3))
    local[:, 0] = _axis_rotation(torch.tensor(math.pi / 2), 0) @ local[:, 0]
    joints = forward_kinematics(corpus_skeleton(), local, torch.zeros(local.shape[0], 3))
    return (-joints[:, FEET, 2].amin(dim=1)).numpy().astype(np.float64)


def realise(program: ClipProgram, heading0: float, start_xy=(0.0, 0.0)) -> tuple[Tensor, Tensor, Tensor]:
    """-> local rotmats [T, 22, 3, 3], translation [T, 3] (Z-up, m), joints [T, 22, 3] (float32).

    heading0 is the direction the body faces at frame 0, as an angle in the world XY plane
    (0 = facing +X, pi/2 = facing +Y). float32 is plenty: the root integrates per-frame foot
    displacements of millimetres to centimetres over at most a few hundred frames.
    """
    dtype = torch.float32
    local = euler_to_matrix(torch.as_tensor(program.angles, dtype=dtype))  # [T, 22, 3, 3]
    local = _flat_feet(local, euler_to_matrix(torch.as_tensor(program.ankle_extra, dtype=dtype)))
    turn = torch.as_tensor(program.turn_rate, dtype=dtype)
    heading = heading0 + torch.cat([turn.new_zeros(1), turn[1:].cumsum(0)])
    # The template faces +Z; Rx(+90 deg) makes it face -Y, so Rz(heading + 90 deg) faces `heading`.
    upright = _axis_rotation(torch.tensor(math.pi / 2, dtype=dtype), 0)
    local[:, 0] = _axis_rotation(heading + math.pi / 2, 2) @ upright @ local[:, 0]

    skeleton = corpus_skeleton()
    joints = forward_kinematics(skeleton, local, torch.zeros(local.shape[0], 3, dtype=dtype))
    horizontal = _root_horizontal(joints, program) + torch.as_tensor(start_xy, dtype=dtype)
    translation = torch.cat([horizontal, _root_height(joints, program)[:, None]], dim=1)
    joints = joints + translation[:, None, :]
    return local, translation, joints
