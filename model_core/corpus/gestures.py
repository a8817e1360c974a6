"""Actions done on the spot: standing, waving, raising the arms, squatting, kicking.

Each is a few eased key poses laid over the neutral standing program and fitted into the clip's
core (repeated when the clip is long, compressed when it is short). Both feet stay planted except
in the kick, where the stance foot is planted.
"""
import numpy as np

from .assemble import leg_geometry
from .poses import (ELBOW, PITCH, SHOULDER, ROLL, SPINE1, SPINE2, SPINE3, WRIST, ClipContext, ClipProgram,
                    fit_schedule, lean_trunk, neutral_program, other, set_crouch, set_elbow, set_hip,
                    set_knee, set_shoulder, shoulder_abduction, track)


def _repetitions(ctx: ClipContext, nominal: float) -> tuple[int, float]:
    """How many repetitions of a `nominal`-second move fill the core, and the time scale to use."""
    start, end = ctx.core_seconds
    count = max(1, int(round((end - start) / nominal)))
    return count, (end - start) / (count * nominal)


def _hold_track(ctx: ClipContext, ramp_up: float, ramp_down: float) -> np.ndarray:
    """0 -> 1 over ramp_up after the core starts, 1 -> 0 over ramp_down before it ends."""
    start, end = ctx.core_seconds
    ramp_up, ramp_down = fit_schedule([ramp_up, ramp_down], 0.8 * (end - start))
    return track(ctx.times, [start, start + ramp_up, end - ramp_down, end], [0.0, 1.0, 1.0, 0.0])


def _elbow_flexion(angles: np.ndarray, side: str) -> np.ndarray:
    return angles[:, ELBOW[side], 1] * (-1.0 if side == "left" else 1.0)


def stand_still(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    return neutral_program(rng, ctx.n_frames)


def wave(rng: np.random.Generator, ctx: ClipContext, side: str) -> ClipProgram:
    """Raise one arm sideways with the forearm up and swing the forearm side to side."""
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    raised = _hold_track(ctx, rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.6))
    hang = shoulder_abduction(angles, side)
    abduction = hang + raised * (np.radians(rng.uniform(95, 130)) - hang)
    set_shoulder(angles, side, abduction=abduction, flexion=raised * np.radians(rng.uniform(5, 25)))
    rate = rng.uniform(1.5, 3.0)  # waves per second
    swing = np.radians(rng.uniform(15, 30)) * np.sin(2 * np.pi * rate * (t - ctx.core_seconds[0]))
    up = raised * np.radians(rng.uniform(70, 100)) + raised**2 * swing
    set_elbow(angles, side, flexion=(1.0 - raised) * _elbow_flexion(angles, side), up=up)
    angles[:, WRIST[side], ROLL] += raised**2 * 0.4 * swing * (1.0 if side == "left" else -1.0)
    for joint in (SPINE1, SPINE2, SPINE3):  # lean a little away from the raised arm
        angles[:, joint, ROLL] += raised * np.radians(rng.uniform(0, 2)) * (-1.0 if side == "left" else 1.0)
    return program


def raise_arms(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Lift both arms overhead (sideways or to the front), hold, and lower them; maybe repeated."""
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    up_time, hold, down_time = rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.6, 1.0)
    count, scale = _repetitions(ctx, up_time + hold + down_time)
    times, values = [], []
    for rep in range(count):
        begin = ctx.core_seconds[0] + rep * scale * (up_time + hold + down_time)
        times += [begin, begin + scale * up_time, begin + scale * (up_time + hold)]
        values += [0.0, 1.0, 1.0]
    raised = track(t, times + [ctx.core_seconds[1]], values + [0.0])
    peak = np.radians(rng.uniform(150, 175))
    sideways = rng.random() < 0.5
    for side in ("left", "right"):
        hang = shoulder_abduction(angles, side)
        flexion = -angles[:, SHOULDER[side], PITCH]
        if sideways:
            set_shoulder(angles, side, abduction=hang + raised * (peak - hang), flexion=flexion)
        else:
            set_shoulder(angles, side, abduction=hang, flexion=flexion + raised * (peak - flexion))
        set_elbow(angles, side, flexion=(1.0 - 0.7 * raised) * _elbow_flexion(angles, side))
    lean_trunk(angles, forward=-raised * np.radians(rng.uniform(0, 5)))  # a slight stretch back
    return program


def squat(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Bend the knees into a squat with the arms forward for balance and stand back up."""
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    down, hold, up, pause = rng.uniform(0.6, 1.0), rng.uniform(0.0, 0.4), rng.uniform(0.6, 1.0), rng.uniform(0.0, 0.3)
    count, scale = _repetitions(ctx, down + hold + up + pause)
    times, values = [], []
    for rep in range(count):
        begin = ctx.core_seconds[0] + rep * scale * (down + hold + up + pause)
        times += [begin, begin + scale * down, begin + scale * (down + hold), begin + scale * (down + hold + up)]
        values += [0.0, 1.0, 1.0, 0.0]
    depth = track(t, times + [ctx.core_seconds[1]], values + [0.0]) * rng.uniform(0.5, 1.0)
    set_crouch(angles, depth)
    reach = np.radians(rng.uniform(50, 90))
    for side in ("left", "right"):
        hang = shoulder_abduction(angles, side)
        flexion = -angles[:, SHOULDER[side], PITCH]
        set_shoulder(angles, side, abduction=hang, flexion=flexion + depth * reach)
    return program


def kick(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Lift one foot, chamber the knee, snap the leg out with the toes pointed, retract, step down.

    Keys are on the hip-to-ankle line and the knee (as in the gaits), so the foot leaves and meets
    the floor vertically while the other foot holds the body.
    """
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    side = "left" if rng.random() < 0.5 else "right"
    # lift, chamber, extend, hold, retract, lower, put down, pause
    phases = [rng.uniform(0.15, 0.2), rng.uniform(0.15, 0.2), rng.uniform(0.12, 0.2), rng.uniform(0.0, 0.15),
              rng.uniform(0.15, 0.25), rng.uniform(0.15, 0.2), rng.uniform(0.15, 0.2), rng.uniform(0.1, 0.3)]
    count, scale = _repetitions(ctx, sum(phases))
    lift_knee, chamber_knee = np.radians(rng.uniform(55, 70)), np.radians(rng.uniform(95, 115))
    chamber_line, kick_line = np.radians(rng.uniform(15, 30)), np.radians(rng.uniform(65, 85))
    kick_knee = np.radians(rng.uniform(5, 15))
    times, lines, knees, points = [], [], [], []
    for rep in range(count):
        begin = ctx.core_seconds[0] + rep * scale * sum(phases)
        times += list(begin + scale * np.cumsum([0.0] + phases[:-1]))
        lines += [0.0, 0.0, chamber_line, kick_line, kick_line, chamber_line, 0.0, 0.0]
        knees += [0.0, lift_knee, chamber_knee, kick_knee, kick_knee, chamber_knee, lift_knee, 0.0]
        points += [0.0, 0.2, 0.5, 1.0, 1.0, 0.5, 0.2, 0.0]
    times.append(ctx.core_seconds[1])
    line, knee, point = (track(t, times, values + [0.0]) for values in (lines, knees, points))
    thigh, shin = leg_geometry()[side][:2]
    hip = line + np.arctan2(shin * np.sin(knee), thigh + shin * np.cos(knee))
    set_hip(angles, side, flexion=hip)
    set_knee(angles, side, knee)
    # Toes pointed: undo the flat-foot ankle's tilt with the shin, then plantar-flex.
    program.ankle_extra[:, 0 if side == "left" else 1, PITCH] = point * (knee - hip + np.radians(35))
    effort = line / kick_line  # 0 until the foot is off the floor
    set_knee(angles, other(side), effort * np.radians(rng.uniform(5, 12)))
    lean_trunk(angles, forward=-effort * np.radians(rng.uniform(5, 15)))
    for arm in ("left", "right"):
        hang = shoulder_abduction(angles, arm)
        set_shoulder(angles, arm, abduction=hang + effort * np.radians(rng.uniform(15, 35)),
                     flexion=-angles[:, SHOULDER[arm], PITCH])
    program.lower_foot_anchor = np.ones(ctx.n_frames)
    return program
