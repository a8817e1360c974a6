"""Gaits: walking forward and backward, running, turning on the spot, side steps.

All gaits share one leg cycle. A phase u (cycles) drives both legs half a cycle apart; the left
leg is in stance for u mod 1 in [0, beta). What is animated is the angle of each leg's
hip-to-ankle line. During stance it decreases at a rate common to both legs, (2A / beta) * env per
cycle (env = the start/stop envelope), so when both feet are down they slide back under the body
together and neither skids. During swing the foot first only rises (the line keeps the stance rate,
so the foot stands still in the world), then is carried forward with an eased motion, then only
sinks onto its next strike position; every piece is C2. Strike positions are chosen so each stance
is centred under the hip (or, for side steps, starts or ends under it). The knee bends in swing to
lift the foot; feet stay flat (the assembler computes the ankles), and the root translation that
keeps the stance foot fixed is derived after forward kinematics, so the travel speed always matches
the stride.
"""
from dataclasses import dataclass

import numpy as np

from .assemble import leg_geometry
from .poses import (ELBOW, FPS, PITCH, SHOULDER, YAW, ClipContext, ClipProgram, ease, lean_trunk, neutral_program,
                    set_elbow, set_hip, set_knee, shoulder_abduction, set_shoulder)


@dataclass
class GaitStyle:
    """One gait's random parameters (angles in radians)."""

    freq: float  # leg cycles (two steps) per second
    beta: float  # stance fraction of the cycle
    stride: float  # swing of the hip-to-ankle line either side of plumb (forward/backward gaits)
    lateral: float  # sideways range of the hip-to-ankle line per step (side steps)
    stance_knee: float
    swing_knee: float
    lean: float
    arm_swing: float  # shoulder swing amplitude, as a multiple of `stride`
    elbow: float
    direction: str  # "forward", "backward", "left", "right" (side steps) or "turn"
    turn: float = 0.0  # total heading change for turns (+ = left)
    hold: float = 0.2  # fraction of the swing at each end where the foot only rises or sinks


def _uniform_deg(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.radians(rng.uniform(low, high)))


def walk_style(rng, direction="forward") -> GaitStyle:
    backward = direction == "backward"
    return GaitStyle(
        freq=rng.uniform(0.7, 0.9) if backward else rng.uniform(0.85, 1.05),
        beta=rng.uniform(0.6, 0.66) if backward else rng.uniform(0.58, 0.64),
        stride=_uniform_deg(rng, 10, 16) if backward else _uniform_deg(rng, 16, 24),
        lateral=0.0, stance_knee=_uniform_deg(rng, 2, 7),
        swing_knee=_uniform_deg(rng, 40, 55) if backward else _uniform_deg(rng, 50, 65),
        lean=_uniform_deg(rng, -3, 2) if backward else _uniform_deg(rng, 2, 6),
        arm_swing=rng.uniform(0.3, 0.6) if backward else rng.uniform(0.6, 1.0),
        elbow=_uniform_deg(rng, 12, 30), direction=direction,
    )


def run_style(rng) -> GaitStyle:
    return GaitStyle(
        freq=rng.uniform(1.25, 1.5), beta=rng.uniform(0.5, 0.54), stride=_uniform_deg(rng, 28, 36),
        lateral=0.0, stance_knee=_uniform_deg(rng, 18, 28), swing_knee=_uniform_deg(rng, 90, 110),
        lean=_uniform_deg(rng, 8, 14), arm_swing=rng.uniform(1.0, 1.4), elbow=_uniform_deg(rng, 75, 95),
        direction="forward", hold=0.12,  # a run's swing is short: carry the foot over more of it
    )


def turn_style(rng, left: bool) -> GaitStyle:
    angle = _uniform_deg(rng, 70, 180)
    return GaitStyle(
        freq=rng.uniform(0.8, 1.0), beta=rng.uniform(0.6, 0.66), stride=_uniform_deg(rng, 3, 7),
        lateral=0.0, stance_knee=_uniform_deg(rng, 3, 8), swing_knee=_uniform_deg(rng, 45, 60),
        lean=_uniform_deg(rng, 0, 4), arm_swing=rng.uniform(0.2, 0.5), elbow=_uniform_deg(rng, 12, 30),
        direction="turn", turn=angle if left else -angle,
    )


def side_step_style(rng, left: bool) -> GaitStyle:
    return GaitStyle(
        freq=rng.uniform(0.7, 0.9), beta=rng.uniform(0.6, 0.66), stride=0.0,
        lateral=_uniform_deg(rng, 14, 22), stance_knee=_uniform_deg(rng, 3, 8),
        swing_knee=_uniform_deg(rng, 45, 60), lean=_uniform_deg(rng, 0, 4), arm_swing=0.0,
        elbow=_uniform_deg(rng, 12, 30), direction="left" if left else "right",
    )


MAX_TURN_RATE = np.radians(85.0)  # mean heading change per second a short turn is held to
KNEE_FADE_SECONDS = 0.25  # the stance knees bend before the stride grows (and straighten after)


def _swing_parts(v: np.ndarray, beta: float, hold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For leg phase v: step index n, in-stance flag, swing carry in [0, 1], knee lift in [0, 1]."""
    step = np.floor(v)
    frac = v - step
    stance = frac < beta
    x = np.clip((frac - beta) / (1.0 - beta), 0.0, 1.0)  # swing progress
    carry = np.where(stance, 0.0, ease((x - hold) / (1.0 - 2.0 * hold)))
    lift = np.where(stance, 0.0, ease(x / 0.3) * ease((1.0 - x) / 0.3))
    return step, stance, carry, lift


def leg_angles(phase: np.ndarray, envelope: np.ndarray, leg_offset: float, beta: float,
               amplitude: float, bias: float = 0.0, hold: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Hip-to-ankle line angle [T] of one leg and its knee lift [T].

    amplitude: the line swings between +/- amplitude at full envelope. bias = 0 centres each stance
    under the hip; +1 makes it run from +2 * amplitude to 0 (the leading leg of a side step), -1
    from 0 to -2 * amplitude (the trailing leg).
    """
    rate = 2.0 * amplitude / beta
    # progress[k] = integral of the envelope over phase: the stance travel so far, in units of rate
    progress = np.concatenate([[0.0], np.cumsum(0.5 * (envelope[1:] + envelope[:-1]) * np.diff(phase))])
    far = 10.0  # extrapolate beyond the clip with the envelope's end values
    knots = np.concatenate([[phase[0] - far], phase, [phase[-1] + far]])
    values = np.concatenate([[progress[0] - far * envelope[0]], progress, [progress[-1] + far * envelope[-1]]])

    def progress_at(u):
        return np.interp(u, knots, values)

    def stance_offset(step):
        start = step - leg_offset  # phase where this leg's stance number `step` begins
        return 0.5 * rate * ((1.0 + bias) * progress_at(start + beta) + (1.0 - bias) * progress_at(start))

    step, _, carry, lift = _swing_parts(phase + leg_offset, beta, hold)
    step_length = stance_offset(step + 1) - stance_offset(step)
    offset = stance_offset(step) + carry * step_length
    # No step, no lift: a foot is raised only as much as its step is long (fully from a 20th of a
    # full step), so a gait starting or stopping never drags a half-lifted foot along the floor.
    lift = lift * np.clip(20.0 * np.abs(step_length) / rate, 0.0, 1.0)
    return offset - rate * progress, lift


def _ramp(ctx: ClipContext, fade_frames: int, delay_frames: int) -> np.ndarray:
    """1 inside the core; eased from / to 0 at the core's edges where the gait starts or stops."""
    k = np.arange(ctx.n_frames)
    start, end = ctx.core
    envelope = np.ones(ctx.n_frames)
    if ctx.fade_in:
        envelope *= ease((k - start - delay_frames) / fade_frames)
    if ctx.fade_out:
        envelope *= ease((end - 1 - delay_frames - k) / fade_frames)
    return envelope


def _phase(ctx: ClipContext, freq: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase track; a gait that continues another keeps its rate through the cross-fade, then eases."""
    rate = np.full(ctx.n_frames, freq)
    if ctx.freq0 is not None:
        k = np.arange(ctx.n_frames)
        rate = ctx.freq0 + (freq - ctx.freq0) * ease((k - ctx.core[0]) / (0.5 * FPS))
    phase = ctx.phase0 + np.concatenate([[0.0], np.cumsum(rate[:-1]) / FPS])
    return phase, rate


def gait_program(rng: np.random.Generator, ctx: ClipContext, style: GaitStyle) -> ClipProgram:
    program = neutral_program(rng, ctx.n_frames)
    angles = program.angles
    core_frames = ctx.core[1] - ctx.core[0]
    knee_fade = max(2, min(int(KNEE_FADE_SECONDS * FPS), core_frames // 6))
    stride_fade = max(2, min(int(rng.uniform(0.4, 0.7) * FPS), core_frames // 4))
    knee_envelope = _ramp(ctx, knee_fade, delay_frames=0)
    envelope = _ramp(ctx, stride_fade, delay_frames=knee_fade)
    phase, rate = _phase(ctx, style.freq)

    side_step = style.direction in ("left", "right")
    amplitude = 0.5 * style.lateral if side_step else style.stride
    line, lifts = {}, {}
    for side, leg_offset in (("left", 0.0), ("right", 0.5)):
        bias = (1.0 if side == style.direction else -1.0) if side_step else 0.0
        line[side], lifts[side] = leg_angles(phase, envelope, leg_offset, style.beta, amplitude, bias, style.hold)

    for side in ("left", "right"):
        thigh, shin, rest_forward, rest_left = leg_geometry()[side]
        knee = knee_envelope * style.stance_knee + (style.swing_knee - style.stance_knee) * lifts[side]
        # The angle the knee bend opens between thigh and hip-to-ankle line: flexing the hip by it
        # lifts the foot straight up instead of swinging it back.
        knee_offset = np.arctan2(shin * np.sin(knee), thigh + shin * np.cos(knee))
        forward = {"forward": line[side], "turn": line[side], "backward": -line[side]}.get(style.direction, 0.0)
        leftward = {"left": line[side], "right": -line[side]}.get(style.direction, 0.0)
        set_hip(angles, side, flexion=forward - rest_forward + knee_offset, lateral=leftward - rest_left)
        set_knee(angles, side, knee)

    # Arms swing smoothly against the legs: the left arm is furthest forward at right foot strike.
    forward = -1.0 if style.direction == "backward" else 1.0
    arm_forward = {"left": -1.0, "right": 1.0}
    swing = forward * style.arm_swing * style.stride * envelope * np.cos(2 * np.pi * phase)
    lean_trunk(angles, forward=envelope * style.lean, twist=-0.3 * swing)
    for side in ("left", "right"):
        base_flexion = -angles[:, SHOULDER[side], PITCH]
        set_shoulder(angles, side, abduction=shoulder_abduction(angles, side),
                     flexion=base_flexion + arm_forward[side] * swing)
        base_elbow = -angles[:, ELBOW[side], YAW] * (1.0 if side == "left" else -1.0)
        set_elbow(angles, side, flexion=base_elbow + envelope * (style.elbow - base_elbow))

    if style.direction == "turn":
        program.turn_rate = _turn_rate(ctx, style, lifts["left"] + lifts["right"])
    program.lower_foot_anchor = np.ones(ctx.n_frames)
    program.phase, program.freq = phase, rate
    return program


def _turn_rate(ctx: ClipContext, style: GaitStyle, swing_lift: np.ndarray) -> np.ndarray:
    """Heading change per frame, concentrated in single support (one foot in the air).

    Turning while both feet are planted would drag one of them; turning on one foot only pivots it.
    """
    k = np.arange(ctx.n_frames)
    start, end = ctx.core
    ramp = max(2, (end - start) // 4)
    profile = ease((k - start) / ramp) * ease((end - 1 - k) / ramp)
    weights = profile * (0.02 + swing_lift)
    seconds = (end - start) / FPS
    angle = np.sign(style.turn) * min(abs(style.turn), MAX_TURN_RATE * seconds)
    return angle * weights / weights.sum()
