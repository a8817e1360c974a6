"""Shared vocabulary of the procedural corpus: joint indices, the clip program, pose helpers.

An action generator does not build rotations directly. It writes a ClipProgram: per-frame local
joint angles (pitch about the template's X, yaw about Y, roll about Z, composed R = Ry Rx Rz) in the
Y-up SMPL template frame, plus the few signals the assembler needs to place the body in the world
(heading change, which foot is planted, ballistic lift). Angles are plain numbers, so consecutive
actions blend by interpolating them, and the assembler (generate.py) turns everything into
rotations, runs forward kinematics and derives a root translation that keeps the feet planted.

Sign conventions in the template frame (Y up, body faces +Z, its left side at +X):
hip flexion f -> pitch -f; knee flexion k -> pitch +k; trunk forward lean l -> pitch +l;
hip "lateral" r (foot toward the body's left, either leg) -> roll +r; shoulder abduction a measured
from the arm hanging down (0 down, 90 deg sideways, 180 overhead) -> roll a - 90 deg (left) or
90 deg - a (right); shoulder forward flexion s -> pitch -s; elbow forward flexion e -> yaw -e (left)
or +e (right); elbow "up" flexion u (forearm raised with the arm held sideways) -> roll +u (left)
or -u (right).
"""
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..motion.skeleton import default_skeleton

FPS = 30
GRAVITY = 9.81  # m/s^2, for ballistic jumps

PELVIS, SPINE1, SPINE2, SPINE3, NECK, HEAD = 0, 3, 6, 9, 12, 15
HIP = {"left": 1, "right": 2}
KNEE = {"left": 4, "right": 5}
ANKLE = {"left": 7, "right": 8}
FOOT = {"left": 10, "right": 11}
SHOULDER = {"left": 16, "right": 17}
ELBOW = {"left": 18, "right": 19}
WRIST = {"left": 20, "right": 21}
SIDES = ("left", "right")
PITCH, YAW, ROLL = 0, 1, 2
NUM_JOINTS = 22

_SIDE_SIGN = {"left": 1.0, "right": -1.0}


@dataclass
class ClipProgram:
    """Everything an action contributes, per frame; all fields blend linearly between actions."""

    angles: np.ndarray  # [T, 22, 3] local (pitch, yaw, roll); the ankle rows are ignored (flat feet)
    ankle_extra: np.ndarray  # [T, 2, 3] (left, right) ankle angles on top of the flat-foot pose
    turn_rate: np.ndarray  # [T] heading change per frame (rad), + = turn left (counter-clockwise)
    lower_foot_anchor: np.ndarray  # [T] 1 = plant the lower foot, 0 = hold the feet's midpoint
    lift: np.ndarray  # [T] ballistic height above the standing height (m), > 0 only in flight
    airborne: np.ndarray  # [T] 1 while in flight
    phase: np.ndarray | None = None  # [T] gait phase in cycles (gaits only; for chaining gaits)
    freq: np.ndarray | None = None  # [T] gait cycles per second (gaits only)

    @property
    def n_frames(self) -> int:
        return self.angles.shape[0]


@dataclass
class ClipContext:
    """Where the action sits inside its generated stretch of frames.

    A clip is generated a little longer than its segment so that it can be cross-faded with its
    neighbours; `core` is the [start, end) range where it is the only action shown.
    """

    n_frames: int
    core: tuple[int, int]
    fade_in: bool = True  # gaits: start from standing (else already moving)
    fade_out: bool = True  # gaits: come to a stop at the end
    phase0: float = 0.0  # gait phase at frame 0 (continues the previous gait)
    freq0: float | None = None  # previous gait's cycle rate, kept through the cross-fade

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / FPS

    @property
    def core_seconds(self) -> tuple[float, float]:
        return self.core[0] / FPS, (self.core[1] - 1) / FPS


def ease(x: np.ndarray) -> np.ndarray:
    """Quintic smoothstep on [0, 1]: zero velocity and acceleration at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def smooth_keys(t: np.ndarray, key_times, key_values) -> np.ndarray:
    """Values at times t [T] from keys (times [K] increasing, values [K, C]); eased between keys.

    Each key is held with zero velocity, like a pose-to-pose animation; outside the keys the first
    or last value holds.
    """
    key_times = np.asarray(key_times, dtype=np.float64)
    key_values = np.asarray(key_values, dtype=np.float64)
    index = np.clip(np.searchsorted(key_times, t, side="right") - 1, 0, len(key_times) - 2)
    start, end = key_times[index], key_times[index + 1]
    weight = ease((t - start) / np.maximum(end - start, 1e-9))[:, None]
    return key_values[index] + weight * (key_values[index + 1] - key_values[index])


def track(t: np.ndarray, key_times, key_values) -> np.ndarray:
    """One eased channel [T] from its own keys (see smooth_keys)."""
    return smooth_keys(t, key_times, np.asarray(key_values, dtype=np.float64)[:, None])[:, 0]


def fit_schedule(durations: list[float], available: float) -> list[float]:
    """Scale a list of phase durations down (never up) so that they fit in `available` seconds."""
    total = sum(durations)
    scale = min(1.0, available / total) if total > 0 else 1.0
    return [d * scale for d in durations]


def neutral_program(rng: np.random.Generator, n_frames: int) -> ClipProgram:
    """A relaxed standing pose with breathing and slow idle sway of the trunk, head and arms.

    The legs stay still, so a standing body never slides its feet.
    """
    t = np.arange(n_frames) / FPS
    angles = np.zeros((n_frames, NUM_JOINTS, 3))

    def sway(amplitude_deg: float, rate_hz: float) -> np.ndarray:
        return np.radians(amplitude_deg) * np.sin(2 * np.pi * rate_hz * t + rng.uniform(0, 2 * np.pi))

    breathing_rate = rng.uniform(0.2, 0.35)
    for joint in (SPINE1, SPINE2, SPINE3):
        angles[:, joint, PITCH] += np.radians(1.0) + sway(0.8, breathing_rate)
        angles[:, joint, YAW] += sway(1.0, rng.uniform(0.05, 0.15))
        angles[:, joint, ROLL] += sway(0.7, rng.uniform(0.05, 0.15))
    angles[:, NECK, PITCH] += sway(2.0, rng.uniform(0.05, 0.2))
    angles[:, HEAD, YAW] += sway(4.0, rng.uniform(0.05, 0.2))
    angles[:, HEAD, PITCH] += sway(2.0, rng.uniform(0.05, 0.2))
    hang = rng.uniform(8.0, 14.0)
    for side in SIDES:
        set_shoulder(angles, side, abduction=np.radians(hang) + sway(1.5, breathing_rate),
                     flexion=np.radians(rng.uniform(0.0, 8.0)))
        set_elbow(angles, side, flexion=np.radians(rng.uniform(8.0, 20.0)))
    return ClipProgram(
        angles=angles,
        ankle_extra=np.zeros((n_frames, 2, 3)),
        turn_rate=np.zeros(n_frames),
        lower_foot_anchor=np.zeros(n_frames),
        lift=np.zeros(n_frames),
        airborne=np.zeros(n_frames),
    )


@lru_cache(maxsize=1)
def _sagittal_legs() -> dict[str, tuple[float, float, float, float]]:
    """Per leg, in the side view of the rest pose: thigh and shin lengths and their forward angles."""
    rest = default_skeleton().rest_joints.double().numpy()
    legs = {}
    for side in SIDES:
        thigh, shin = rest[KNEE[side]] - rest[HIP[side]], rest[ANKLE[side]] - rest[KNEE[side]]
        legs[side] = (float(np.hypot(thigh[1], thigh[2])), float(np.hypot(shin[1], shin[2])),
                      float(np.arctan2(thigh[2], -thigh[1])), float(np.arctan2(shin[2], -shin[1])))
    return legs


def _ankle_from_hip(side: str, flexion: np.ndarray, knee: np.ndarray) -> np.ndarray:
    """Side-view ankle position (forward, down) [..., 2] relative to the hip for pitch-only legs."""
    thigh, shin, thigh_angle, shin_angle = _sagittal_legs()[side]
    upper, lower = thigh_angle + flexion, shin_angle + flexion - knee
    return np.stack([thigh * np.sin(upper) + shin * np.sin(lower), thigh * np.cos(upper) + shin * np.cos(lower)], -1)


def _leg_for_ankle(side: str, ankle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hip and knee flexion that put this leg's ankle at the side-view (forward, down) position."""
    thigh, shin, thigh_angle, shin_angle = _sagittal_legs()[side]
    reach = np.hypot(ankle[..., 0], ankle[..., 1])
    bend = np.arccos(np.clip((reach**2 - thigh**2 - shin**2) / (2 * thigh * shin), -1.0, 1.0))
    line = np.arctan2(ankle[..., 0], ankle[..., 1])
    upper = line + np.arctan2(shin * np.sin(bend), thigh + shin * np.cos(bend))
    return upper - thigh_angle, bend - (thigh_angle - shin_angle)


def set_crouch(angles: np.ndarray, depth) -> None:
    """Bend both legs with flat feet, knees over the toes, pelvis and trunk tipped forward.

    depth 0 = standing, 1 = thighs about horizontal. Adds to the trunk and sets the legs. The
    SMPL legs differ in length by a centimetre or two, so the right leg is solved to move its ankle
    exactly as the left one moves: both feet then stay planted under a symmetric crouch.
    """
    depth = np.asarray(depth)
    thigh = np.radians(95.0) * depth  # thigh's forward angle from hanging straight down
    pelvis_tilt = 0.25 * thigh
    angles[:, PELVIS, PITCH] += pelvis_tilt
    flexion, knee = thigh + pelvis_tilt, thigh + np.radians(25.0) * depth  # relative to the pelvis
    set_hip(angles, "left", flexion=flexion)
    set_knee(angles, "left", knee)
    zero = np.zeros_like(flexion)
    moved = _ankle_from_hip("left", flexion, knee) - _ankle_from_hip("left", zero, zero)
    right_flexion, right_knee = _leg_for_ankle("right", _ankle_from_hip("right", zero, zero) + moved)
    set_hip(angles, "right", flexion=right_flexion)
    set_knee(angles, "right", right_knee)
    lean_trunk(angles, forward=np.radians(15.0) * depth)


def set_hip(angles: np.ndarray, side: str, flexion=0.0, lateral=0.0) -> None:
    angles[:, HIP[side], PITCH] = -np.asarray(flexion)
    angles[:, HIP[side], ROLL] = lateral


def set_knee(angles: np.ndarray, side: str, flexion) -> None:
    angles[:, KNEE[side], PITCH] = flexion


def set_shoulder(angles: np.ndarray, side: str, abduction, flexion=0.0) -> None:
    angles[:, SHOULDER[side], ROLL] = _SIDE_SIGN[side] * (np.asarray(abduction) - np.pi / 2)
    angles[:, SHOULDER[side], PITCH] = -np.asarray(flexion)


def set_elbow(angles: np.ndarray, side: str, flexion=0.0, up=0.0) -> None:
    angles[:, ELBOW[side], YAW] = -_SIDE_SIGN[side] * np.asarray(flexion)
    angles[:, ELBOW[side], ROLL] = _SIDE_SIGN[side] * np.asarray(up)


def shoulder_abduction(angles: np.ndarray, side: str) -> np.ndarray:
    """Inverse of set_shoulder's abduction, so actions can move the arm from the neutral hang."""
    return _SIDE_SIGN[side] * angles[:, SHOULDER[side], ROLL] + np.pi / 2


def lean_trunk(angles: np.ndarray, forward=0.0, twist=0.0) -> None:
    """Add a forward lean and a twist spread over the three spine joints."""
    for joint in (SPINE1, SPINE2, SPINE3):
        angles[:, joint, PITCH] += np.asarray(forward) / 3.0
        angles[:, joint, YAW] += np.asarray(twist) / 3.0


def other(side: str) -> str:
    return "right" if side == "left" else "left"
