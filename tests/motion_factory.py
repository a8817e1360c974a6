"""Synthetic SMPL motions with known forward kinematics, for the Blender-side tests (no model needed)."""
import numpy as np
import torch

from model_core.motion import rotations

from model_core.motion import skeleton as sk
from model_core.composition import Motion

RX90 = torch.tensor([np.pi / 2, 0.0, 0.0], dtype=torch.float64)
# Root translation height that puts the default skeleton's feet on the floor, as generated motions
# have it (its pelvis rests 0.98 m above its lowest joint).
STANDING = 0.97


def synthetic_motion(frames=90, seed=0, fps=30.0, lengths=None, spin=True) -> Motion:
    """Smooth random SMPL rotations (sums of sines) whose pelvis turns a full circle about the world
    up axis, so the quaternions cross w = 0 (a sign flip unless kept continuous)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / fps
    freq, phase = rng.uniform(0.3, 1.5, (1, 22, 3)), rng.uniform(0, 2 * np.pi, (1, 22, 3))
    aa = 0.5 * np.sin(2 * np.pi * freq * t + phase)
    local = rotations.axis_angle_to_matrix(torch.from_numpy(aa))
    yaw = np.linspace(0.0, 2 * np.pi if spin else 0.3, frames)
    turn = rotations.axis_angle_to_matrix(torch.from_numpy(np.stack([0 * yaw, 0 * yaw, yaw], -1)))
    local[:, 0] = turn @ rotations.axis_angle_to_matrix(RX90) @ local[:, 0]  # Z-up, as Babel
    translation = torch.from_numpy(np.stack([np.linspace(0, 2, frames), 0.3 * np.sin(t[:, 0, 0]),
                                             STANDING + 0.05 * np.cos(3 * t[:, 0, 0])], -1))
    joints = sk.forward_kinematics(sk.default_skeleton(), local, translation)
    lengths = lengths or [frames // 3, frames // 3, frames - 2 * (frames // 3)]
    texts = [f"segment {i}" for i in range(len(lengths))]
    return Motion(features=np.zeros((frames, 135), np.float32), joints=joints.numpy().astype(np.float32),
                  rotations=local.numpy().astype(np.float32), translation=translation.numpy().astype(np.float32),
                  fps=fps, lengths=lengths, texts=texts, boundaries=list(np.cumsum(lengths)[:-1]), dataset="babel")


def fk(motion):
    return sk.forward_kinematics(sk.default_skeleton(), torch.from_numpy(motion.rotations).double(),
                                 torch.from_numpy(motion.translation).double(), include_hands=True).numpy()
