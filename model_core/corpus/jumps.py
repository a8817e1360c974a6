"""Jumps: jumping in place and jumping jacks, with ballistic flight.

The flight time fixes the jump height (h = g T^2 / 8); the assembler lifts the body along the
ballistic arc while `airborne` is set and keeps the feet planted (both, by their midpoint) on the
ground, so take-off and landing happen on the same spot.
"""
import numpy as np

from .assemble import leg_geometry
from .poses import (ELBOW, GRAVITY, HIP, KNEE, PITCH, SHOULDER, ClipContext, ClipProgram, fit_schedule,
                    neutral_program, set_crouch, set_elbow, set_hip, set_shoulder, shoulder_abduction, track)


def _add_flight(program: ClipProgram, t: np.ndarray, takeoff: float, duration: float) -> None:
    """Mark frames strictly inside (takeoff, takeoff + duration) airborne, with the ballistic lift."""
    tau = t - takeoff
    inside = (tau > 0) & (tau < duration)
    speed = 0.5 * GRAVITY * duration  # take-off vertical speed for this flight time
    program.lift[inside] = speed * tau[inside] - 0.5 * GRAVITY * tau[inside] ** 2
    program.airborne[inside] = 1.0


def _arm_flexion(angles: np.ndarray, side: str) -> np.ndarray:
    return -angles[:, SHOULDER[side], PITCH]


def jump(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Crouch with the arms back, spring up swinging them forward, fly, land softly, stand up."""
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    start, end = ctx.core_seconds
    flight = 2.0 * np.sqrt(2.0 * rng.uniform(0.12, 0.35) / GRAVITY)
    # crouch, push, flight, absorb, recover, pause
    nominal = [rng.uniform(0.3, 0.45), rng.uniform(0.12, 0.18), flight, rng.uniform(0.15, 0.25),
               rng.uniform(0.25, 0.4), rng.uniform(0.0, 0.3)]
    count = max(1, int((end - start) // sum(nominal)))
    phases = fit_schedule(nominal, (end - start) / count)
    margin = ((end - start) - count * sum(phases)) / 2  # stand still before and after
    dip, land_dip = rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.5)
    times, crouch, point = [start], [0.0], [0.0]
    arm_times, arms = [start], [0.0]
    for rep in range(count):
        begin = start + margin + rep * sum(phases)
        crouch_end = begin + phases[0]
        takeoff = crouch_end + phases[1]
        landing = takeoff + phases[2]
        times += [begin, crouch_end, takeoff, takeoff + phases[2] / 2, landing,
                  landing + phases[3], landing + phases[3] + phases[4]]
        crouch += [0.0, dip, 0.0, 0.1, 0.03, land_dip, 0.0]
        # the arms swing back in the crouch and forward-up until the top of the flight
        arm_times += [begin, crouch_end, takeoff + phases[2] / 2, landing + phases[3], landing + phases[3] + phases[4]]
        arms += [0.0, -1.0, 1.0, 0.2, 0.0]
        point += [0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]
        _add_flight(program, t, takeoff, phases[2])
    times.append(end)
    crouch, point = (track(t, times, values + [0.0]) for values in (crouch, point))
    arms = track(t, arm_times + [end], arms + [0.0])
    set_crouch(angles, crouch)
    swing = np.radians(70.0) * arms + np.radians(40.0) * arms**2  # -30 deg back .. 110 deg up
    for side in ("left", "right"):
        set_shoulder(angles, side, abduction=shoulder_abduction(angles, side),
                     flexion=_arm_flexion(angles, side) + swing)
    program.ankle_extra[:, :, PITCH] = np.radians(rng.uniform(20, 35)) * point[:, None]
    return program


def jumping_jacks(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Hop the feet apart while the arms swing overhead, hop them back together, repeat."""
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    start, end = ctx.core_seconds
    ground, flight = rng.uniform(0.15, 0.25), rng.uniform(0.3, 0.38)
    prepare, settle = rng.uniform(0.2, 0.3), rng.uniform(0.25, 0.4)
    cycles = max(1, int((end - start - prepare - settle) // (2 * (ground + flight))))
    nominal = [prepare] + [flight, ground] * (2 * cycles - 1) + [flight, settle]
    phases = fit_schedule(nominal, end - start)
    spread, bounce = np.radians(rng.uniform(12, 18)), rng.uniform(0.15, 0.3)
    clock = start + phases[0]
    leg_times, legs = [start], [0.0]
    arm_times = [start]
    crouch_times, crouch = [start, start + phases[0] / 2, clock], [0.0, bounce, 0.0]
    point_times, point = [start], [0.0]
    for hop in range(2 * cycles):
        takeoff, landing = clock, clock + phases[1 + 2 * hop]
        apart = 1.0 if hop % 2 == 0 else 0.0
        quarter = (landing - takeoff) / 4  # the feet move apart or together only high in the air
        leg_times += [takeoff + quarter, landing - quarter]
        legs += [1.0 - apart, apart]
        arm_times += [takeoff - 0.4 * phases[2 * hop], landing + 0.4 * phases[2 + 2 * hop]]  # also on the ground
        point_times += [takeoff, (takeoff + landing) / 2, landing]
        point += [0.0, 1.0, 0.0]
        _add_flight(program, t, takeoff, landing - takeoff)
        after = phases[2 + 2 * hop]  # ground time (or the final settle)
        crouch_times += [landing, landing + after / 2, landing + after]
        crouch += [0.03, bounce, 0.0]
        clock = landing + after
    legs_apart = track(t, leg_times + [end], legs + [0.0])
    set_crouch(angles, track(t, crouch_times, crouch))
    arms_up = track(t, arm_times + [end], legs + [0.0])
    overhead = np.radians(rng.uniform(155, 175))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        # The roll acts before the hip flexion, on the leg's extent along the thigh; the knee bend
        # shortens that extent, so the roll grows to keep each foot where it landed.
        thigh, shin = leg_geometry()[side][:2]
        knee = angles[:, KNEE[side], PITCH]
        shortening = (thigh + shin) / (thigh + shin * np.cos(knee))
        lateral = np.arcsin(np.clip(shortening * np.sin(spread * legs_apart), -1.0, 1.0))
        set_hip(angles, side, flexion=-angles[:, HIP[side], PITCH], lateral=sign * lateral)
        hang = shoulder_abduction(angles, side)
        set_shoulder(angles, side, abduction=hang + arms_up * (overhead - hang), flexion=_arm_flexion(angles, side))
        flexion = angles[:, ELBOW[side], 1] * (-1.0 if side == "left" else 1.0)
        set_elbow(angles, side, flexion=(1.0 - 0.6 * arms_up) * flexion)
    program.ankle_extra[:, :, PITCH] = np.radians(15.0) * track(t, point_times + [end], point + [0.0])[:, None]
    return program
