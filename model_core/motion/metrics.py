"""Transition smoothness metrics: the jerk curve, Peak Jerk and Area Under the Jerk (the official
utils/metrics.py::evaluate_jerk and data_loaders/humanml/utils/metrics.py::calculate_jerk).

The paper's numbers use per-frame finite differences (no fps scaling), the L1 norm over xyz, the max
over the 22 body joints and the mean over samples; these functions reproduce exactly that. Inputs may
be torch tensors or numpy arrays; outputs come back in the same kind.
"""
import numpy as np
import torch
from torch import Tensor

# Jerk of real motion, hard-coded in the official evaluation (metres per frame^3 at the dataset's fps).
JERK_REFERENCE = {"humanml": 0.033031363, "babel": 0.016383045}

# L, the transition length: Babel's (1 s at 30 fps), as the official runners/eval.py is run for Babel.
TRANSITION_FRAMES = 30


def transition_window(boundary: int, frames: int, length: int = TRANSITION_FRAMES) -> tuple[int, int] | None:
    """Frames [m - L//2, m + L - L//2) around boundary m of a ``frames``-long motion, or None where that
    runs past either end.

    The one rule for the panel and the evaluation: a window that does not fit is skipped, never clipped.
    The official evaluation (data_loaders/datasets_composition.py) only cuts full windows, so every jerk
    curve has L - 3 points; a clipped window's AUJ would sum fewer points and not compare with the others.
    """
    start, end = boundary - length // 2, boundary + length - length // 2
    return (start, end) if start >= 0 and end <= frames else None


def _third_difference(joints: Tensor) -> Tensor:
    """p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t] along the frame axis (-3): [..., T, J, 3] -> [..., T-3, J, 3]."""
    return joints[..., 3:, :, :] - 3 * joints[..., 2:-1, :, :] + 3 * joints[..., 1:-2, :, :] - joints[..., :-3, :, :]


def _as_float_tensor(values) -> Tensor:
    data = torch.as_tensor(values)
    return data if data.is_floating_point() else data.to(torch.float64)


def _like_input(value: Tensor, original):
    return value.numpy() if isinstance(original, np.ndarray) else value


def jerk_curve(joints, lengths=None):
    """Mean over samples of the per-frame max-over-joints L1 jerk: joints [N, T, J, 3] -> [T-3].

    lengths [N] (optional) marks padded sequences: jerk values that reach past a sequence's end
    (t >= length - 3) are zeroed and still count in the mean, as in the official code.
    """
    data = _as_float_tensor(joints)
    if data.dim() != 4 or data.shape[-1] != 3 or data.shape[1] < 4:
        raise ValueError(f"jerk_curve expects joints [N, T>=4, J, 3], got {tuple(data.shape)}")
    per_frame = _third_difference(data).abs().sum(-1).amax(-1)  # [N, T-3]
    if lengths is not None:
        lengths = torch.as_tensor(lengths, device=data.device).reshape(-1)
        if lengths.shape[0] != data.shape[0]:
            raise ValueError(f"lengths has {lengths.shape[0]} entries for {data.shape[0]} sequences")
        frame = torch.arange(per_frame.shape[1], device=data.device)
        per_frame = torch.where(frame[None] < (lengths[:, None] - 3), per_frame, torch.zeros_like(per_frame))
    return _like_input(per_frame.mean(0), joints)


def peak_jerk(curve) -> float:
    """PJ: the maximum of the jerk curve."""
    return float(torch.as_tensor(curve).max())


def area_under_jerk(curve, reference) -> float:
    """AUJ: sum over frames of |J(t) - J_GT|; reference is a number or a JERK_REFERENCE key."""
    if isinstance(reference, str):
        if reference not in JERK_REFERENCE:
            raise ValueError(f"unknown jerk reference '{reference}'; use one of {sorted(JERK_REFERENCE)} or a number")
        reference = JERK_REFERENCE[reference]
    return float((torch.as_tensor(curve) - reference).abs().sum())


def per_joint_jerk(joints, fps: float | None = None):
    """Jerk magnitude per frame and joint, [T, J, 3] -> [T, J], for colouring and graphs.

    The Euclidean norm of the third difference; with fps, scaled by fps^3 to metres per second^3.
    The value for frames t..t+3 is centred on t + 1.5, so each frame gets the mean of the two values
    centred half a frame either side of it (edges repeat the nearest value) and the output has all
    T frames, aligned with the motion. Fewer than 4 frames have no measurable jerk: all zeros.
    """
    data = _as_float_tensor(joints)
    if data.dim() != 3 or data.shape[-1] != 3:
        raise ValueError(f"per_joint_jerk expects joints [T, J, 3], got {tuple(data.shape)}")
    frames = data.shape[0]
    if frames < 4:
        return _like_input(torch.zeros(data.shape[:2], dtype=data.dtype, device=data.device), joints)
    magnitude = _third_difference(data).norm(dim=-1)  # [T-3, J], value k centred on frame k + 1.5
    if fps is not None:
        magnitude = magnitude * float(fps) ** 3
    t = torch.arange(frames, device=data.device)
    before = magnitude[(t - 2).clamp(0, frames - 4)]
    after = magnitude[(t - 1).clamp(0, frames - 4)]
    return _like_input((before + after) / 2, joints)
