import numpy as np
import pytest
import torch

from model_core.motion.metrics import JERK_REFERENCE, area_under_jerk, jerk_curve, peak_jerk, per_joint_jerk


def cubic_motion(frames, coefficients):
    """joints [T, J, 3] with p_j(t) = c_j * t^3 + (a lower-order polynomial, which jerk ignores)."""
    t = torch.arange(frames, dtype=torch.float64)[:, None, None]
    c = torch.as_tensor(coefficients, dtype=torch.float64)[None]
    return c * t**3 - 2.0 * c * t**2 + 0.3 * t + 1.0


def official_jerk(poses, lengths):
    """utils/metrics.py::evaluate_jerk written out in numpy: velocity, acceleration, jerk, zero past length."""
    jerk = np.diff(poses, n=3, axis=1)
    for i, length in enumerate(lengths):
        jerk[i, length - 3:] = 0
    return np.abs(jerk).sum(-1).max(-1).mean(0)


def test_cubic_has_constant_jerk_6a_per_frame_cubed():
    coefficients = [[0.01, -0.02, 0.005], [0.001, 0.0, 0.0], [0.0, 0.03, 0.0]]  # per joint, per axis
    joints = cubic_motion(40, coefficients)[None]  # [1, 40, 3, 3]
    curve = jerk_curve(joints)
    assert curve.shape == (37,)
    # L1 over xyz: joint 0 -> 6*0.035 = 0.21, joint 2 -> 6*0.03 = 0.18; the max over joints is 0.21.
    assert torch.allclose(curve, torch.full((37,), 0.21, dtype=torch.float64), atol=1e-9)
    assert peak_jerk(curve) == pytest.approx(0.21, abs=1e-9)


def test_curve_is_the_mean_over_samples():
    slow = cubic_motion(20, [[0.001, 0.0, 0.0]])
    fast = cubic_motion(20, [[0.003, 0.0, 0.0]])
    curve = jerk_curve(torch.stack([slow, fast]))
    assert torch.allclose(curve, torch.full((17,), 6 * 0.002, dtype=torch.float64), atol=1e-12)


def test_step_gives_the_known_peak_and_lengths_zero_the_tail():
    frames, step_at = 30, 12
    joints = torch.zeros(2, frames, 22, 3, dtype=torch.float64)
    joints[:, step_at:, 5] = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64)  # |d|_1 = 0.35
    curve = jerk_curve(joints)
    # Coefficients (-1, 3, -3, 1) over a step: |1|, |-3 + 1| = 2, |3 - 3 + 1| = 1, then 0.
    expected = torch.zeros(frames - 3, dtype=torch.float64)
    expected[step_at - 3: step_at] = torch.tensor([0.35, 0.70, 0.35], dtype=torch.float64)
    assert torch.allclose(curve, expected, atol=1e-12)
    assert peak_jerk(curve) == pytest.approx(0.70)
    # With the second sequence only 14 frames long, its jerk from t = 11 on is zeroed.
    short = jerk_curve(joints, lengths=torch.tensor([frames, 14]))
    expected_short = expected.clone()
    expected_short[11:] /= 2
    assert torch.allclose(short, expected_short, atol=1e-12)


def test_matches_the_official_procedure_on_random_batches():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(5, 25, 22, 3)).cumsum(axis=1) * 0.01
    lengths = np.array([25, 20, 9, 25, 4])
    curve = jerk_curve(poses, lengths)
    assert isinstance(curve, np.ndarray)  # numpy in, numpy out
    assert np.allclose(curve, official_jerk(poses, lengths), atol=1e-12)


def test_area_under_jerk():
    reference = JERK_REFERENCE["babel"]
    assert area_under_jerk(torch.full((27,), reference), "babel") == pytest.approx(0.0, abs=1e-6)
    curve = torch.tensor([0.01, 0.03, 0.02, 0.05], dtype=torch.float64)
    assert area_under_jerk(curve, 0.02) == pytest.approx(0.01 + 0.01 + 0.0 + 0.03)
    assert area_under_jerk(curve, "humanml") == pytest.approx(float((curve - 0.033031363).abs().sum()))
    with pytest.raises(ValueError, match="unknown jerk reference"):
        area_under_jerk(curve, "kit")


def test_jerk_curve_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\[N, T>=4, J, 3\]"):
        jerk_curve(torch.zeros(10, 22, 3))
    with pytest.raises(ValueError, match=r"\[N, T>=4, J, 3\]"):
        jerk_curve(torch.zeros(1, 3, 22, 3))
    with pytest.raises(ValueError, match="lengths"):
        jerk_curve(torch.zeros(2, 10, 22, 3), lengths=[10])


def test_per_joint_jerk_in_metres_per_second_cubed():
    fps = 30.0
    amplitude = torch.tensor([[0.4, 0.0, -0.3], [0.0, 0.1, 0.0]], dtype=torch.float64)  # m/s^3 / 6
    seconds = torch.arange(60, dtype=torch.float64)[:, None, None] / fps
    joints = amplitude[None] * seconds**3 + 0.5 * seconds
    jerk = per_joint_jerk(joints, fps=fps)
    assert jerk.shape == (60, 2)
    expected = 6 * amplitude.norm(dim=-1)  # Euclidean norm: 6 * 0.5 and 6 * 0.1
    assert torch.allclose(jerk, expected.expand(60, 2), rtol=1e-9)
    assert torch.allclose(per_joint_jerk(joints), expected.expand(60, 2) / fps**3, rtol=1e-9)


def test_per_joint_jerk_is_centred_on_the_event():
    frames, step_at = 20, 10
    joints = np.zeros((frames, 3, 3))
    joints[step_at:, 1] = [0.0, 0.3, 0.4]  # a 0.5 m jump between frames 9 and 10
    jerk = per_joint_jerk(joints)
    assert isinstance(jerk, np.ndarray) and jerk.shape == (frames, 3)
    assert np.allclose(jerk[:, [0, 2]], 0.0)
    # Raw values 0.5, 1.0, 0.5 centred on 8.5, 9.5, 10.5 -> each frame averages its two neighbours.
    expected = np.zeros(frames)
    expected[step_at - 2: step_at + 2] = [0.25, 0.75, 0.75, 0.25]
    assert np.allclose(jerk[:, 1], expected)
    assert np.allclose(jerk[:, 1], jerk[::-1, 1])  # symmetric about the jump at 9.5


def test_per_joint_jerk_short_and_bad_input():
    assert torch.equal(per_joint_jerk(torch.ones(3, 22, 3)), torch.zeros(3, 22))
    with pytest.raises(ValueError, match=r"\[T, J, 3\]"):
        per_joint_jerk(torch.zeros(1, 10, 22, 3))
