"""Jumps: jumping in place and jumping jacks, with ballistic flight.

The pelvis height is planned first: on the ground it dips and pushes off (or lands and brakes) so
that its vertical speed meets the flight's ballistic take-off and touch-down speeds; in the air it
follows the parabola (flight time T gives height g T^2 / 8). The knees then follow the plan: a
table of standing heights by crouch depth turns each planned height into a depth. The assembler
keeps both feet planted by their midpoint, so take-off and landing happen on the same spot.
"""
from functools import lru_cache

import numpy as np

from .assemble import airborne_spans, leg_geometry, standing_heights
from .poses import (ELBOW, GRAVITY, HIP, KNEE, PITCH, SHOULDER, ClipContext, ClipProgram, ease, fit_schedule,
                    neutral_program, set_crouch, set_elbow, set_hip, set_shoulder, shoulder_abduction, track)


def _arm_flexion(angles: np.ndarray, side: str) -> np.ndarray:
    return -angles[:, SHOULDER[side], PITCH]


@lru_cache(maxsize=1)
def _crouch_table() -> tuple[np.ndarray, np.ndarray]:
    """Standing root height for crouch depths 0..1 (decreasing), to invert height -> depth."""
    depths = np.linspace(0.0, 1.0, 101)
    angles = np.zeros((len(depths), 22, 3))
    set_crouch(angles, depths)
    return depths, standing_heights(angles)


def _depth_for_height(height: np.ndarray) -> np.ndarray:
    depths, heights = _crouch_table()
    return np.interp(height, heights[::-1], depths[::-1])


def _height_for_depth(depth: float) -> float:
    depths, heights = _crouch_table()
    return float(np.interp(depth, depths, heights))


def _set_flights(program: ClipProgram, height: np.ndarray, flying: np.ndarray) -> None:
    """Hand the planned pelvis height in flight to the assembler.

    The assembler bridges the standing height linearly across each flight and adds `lift`; giving
    it the plan relative to that bridge makes the pelvis follow the plan exactly.
    """
    program.airborne = flying.astype(np.float64)
    for first, stop in airborne_spans(program.airborne):
        before, after = max(first - 1, 0), min(stop, len(height) - 1)
        bridge = height[before] + np.linspace(0.0, 1.0, stop - first + 2)[1:-1] * (height[after] - height[before])
        program.lift[first:stop] = height[first:stop] - bridge


def jump(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Crouch with the arms back, spring up swinging them forward, fly, land softly, stand up.

    The pelvis height is planned first and the knees follow it: an eased dip, a push with constant
    acceleration that reaches the take-off speed as the legs straighten, the ballistic flight, and
    a landing that brakes from the same speed at constant deceleration. The pelvis velocity is
    therefore continuous through take-off and landing.
    """
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    start, end = ctx.core_seconds
    flight = 2.0 * np.sqrt(2.0 * rng.uniform(0.12, 0.35) / GRAVITY)
    dip, land_dip, extended = rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.5), 0.03
    stand, bottom, takeoff_height, landed = (_height_for_depth(d) for d in (0.0, dip, extended, land_dip))
    crouch_time, recover_time, pause = rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.45), rng.uniform(0.0, 0.3)

    def physics(flight: float) -> list[float]:
        """Push, flight and braking durations: pushing over a distance d up to the take-off
        speed v at constant acceleration takes 2 d / v, and braking likewise."""
        speed = 0.5 * GRAVITY * flight
        return [2 * (takeoff_height - bottom) / speed, flight, 2 * (takeoff_height - landed) / speed]

    count = max(1, int((end - start) // (crouch_time + recover_time + pause + sum(physics(flight)))))
    available = (end - start) / count
    crouch_time, recover_time, pause = fit_schedule([crouch_time, recover_time, pause],
                                                    max(0.5 * (crouch_time + recover_time), available - sum(physics(flight))))
    while sum(physics(flight)) > available - crouch_time - recover_time - pause and flight > 0.2:
        flight *= 0.95  # a short clip: jump lower (a lower jump also pushes for longer, hence the loop)
    push, flight, absorb = physics(flight)
    speed = 0.5 * GRAVITY * flight
    period = crouch_time + push + flight + absorb + recover_time + pause
    margin = max(0.0, ((end - start) - count * period) / 2)  # stand still before and after

    height = np.full(len(t), stand)
    flying = np.zeros(len(t), dtype=bool)
    airtime = np.zeros(len(t))  # 0 -> 1 through each flight
    times, point, arm_times, arms = [start], [0.0], [start], [0.0]
    for rep in range(count):
        begin = start + margin + rep * period
        crouch_end = begin + crouch_time
        takeoff = crouch_end + push
        landing = takeoff + flight
        braked = landing + absorb
        stood = braked + recover_time
        phase = [(t >= begin) & (t < crouch_end), (t >= crouch_end) & (t < takeoff),
                 (t >= takeoff) & (t < landing), (t >= landing) & (t < braked), (t >= braked) & (t < stood)]
        height = np.select(phase, [
            stand + (bottom - stand) * ease((t - begin) / crouch_time),
            bottom + 0.5 * (speed / push) * (t - crouch_end) ** 2,
            takeoff_height,
            takeoff_height - speed * (t - landing) + 0.5 * (speed / absorb) * (t - landing) ** 2,
            landed + (stand - landed) * ease((t - braked) / recover_time),
        ], height)
        flying |= phase[2]
        airtime[phase[2]] = (t[phase[2]] - takeoff) / flight
        height[phase[2]] += speed * (t[phase[2]] - takeoff) - 0.5 * GRAVITY * (t[phase[2]] - takeoff) ** 2
        times += [takeoff + 0.3 * flight, takeoff + flight / 2, landing - 0.3 * flight]  # toes point high up
        point += [0.0, 1.0, 0.0]
        # the arms swing back in the crouch and forward-up until the top of the flight
        arm_times += [begin, crouch_end, takeoff + flight / 2, braked, stood]
        arms += [0.0, -1.0, 1.0, 0.2, 0.0]
    times.append(end)
    point = track(t, times, point + [0.0])
    arms = track(t, arm_times + [end], arms + [0.0])
    _set_flights(program, height, flying)
    tuck = 0.12 * np.sin(np.pi * airtime)  # knees draw up a little at the top of the flight
    set_crouch(angles, np.where(flying, extended + tuck, _depth_for_height(height)))
    swing = np.radians(70.0) * arms + np.radians(40.0) * arms**2  # -30 deg back .. 110 deg up
    for side in ("left", "right"):
        set_shoulder(angles, side, abduction=shoulder_abduction(angles, side),
                     flexion=_arm_flexion(angles, side) + swing)
    program.ankle_extra[:, :, PITCH] = np.radians(rng.uniform(20, 35)) * point[:, None]
    return program


def _hermite(t: np.ndarray, t0: float, t1: float, z0: float, v0: float, z1: float, v1: float) -> np.ndarray:
    """Cubic from (t0, z0, slope v0) to (t1, z1, slope v1)."""
    span = t1 - t0
    x = (t - t0) / span
    h00, h10, h01, h11 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x, -2 * x**3 + 3 * x**2, x**3 - x**2
    return h00 * z0 + h10 * span * v0 + h01 * z1 + h11 * span * v1


def _set_jack_legs(angles: np.ndarray, depth: np.ndarray, apart: np.ndarray, spread: float) -> None:
    """Crouch to `depth` with the feet `apart` (0 together .. 1 = legs rolled out by `spread`)."""
    set_crouch(angles, depth)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        # The roll acts before the hip flexion, on the leg's extent along the thigh; the knee bend
        # shortens that extent, so the roll grows to keep each foot where it landed.
        thigh, shin = leg_geometry()[side][:2]
        knee = angles[:, KNEE[side], PITCH]
        shortening = (thigh + shin) / (thigh + shin * np.cos(knee))
        lateral = np.arcsin(np.clip(shortening * np.sin(spread * apart), -1.0, 1.0))
        set_hip(angles, side, flexion=-angles[:, HIP[side], PITCH], lateral=sign * lateral)


def _jack_depth(height: np.ndarray, apart: np.ndarray, spread: float) -> np.ndarray:
    """Crouch depth that gives each frame its planned standing height, for its feet spread."""
    depths, levels = np.linspace(0.0, 1.0, 41), np.linspace(0.0, 1.0, 5)
    grid_depth, grid_apart = np.meshgrid(depths, levels, indexing="ij")
    angles = np.zeros((grid_depth.size, 22, 3))
    _set_jack_legs(angles, grid_depth.ravel(), grid_apart.ravel(), spread)
    heights = standing_heights(angles).reshape(len(depths), len(levels))
    per_level = np.stack([np.interp(height, heights[::-1, k], depths[::-1]) for k in range(len(levels))], axis=1)
    return np.array([np.interp(a, levels, row) for a, row in zip(apart, per_level)])


def jumping_jacks(rng: np.random.Generator, ctx: ClipContext) -> ClipProgram:
    """Hop the feet apart while the arms swing overhead, hop them back together, repeat.

    As in `jump`, the pelvis height is planned (cubic pushes and landings that meet each flight's
    ballistic take-off and touch-down speeds) and the knees follow it.
    """
    program = neutral_program(rng, ctx.n_frames)
    angles, t = program.angles, ctx.times
    start, end = ctx.core_seconds
    ground, flight = rng.uniform(0.2, 0.28), rng.uniform(0.27, 0.32)
    prepare, settle = rng.uniform(0.3, 0.4), rng.uniform(0.4, 0.5)
    cycles = max(1, int(round((end - start - prepare - settle) / (2 * (ground + flight)))))
    if cycles > 1 and prepare + settle + 2 * cycles * (ground + flight) > 1.15 * (end - start):
        cycles -= 1  # rather stand a moment than hop much faster than chosen
    nominal = [prepare] + [flight, ground] * (2 * cycles - 1) + [flight, settle]
    phases = fit_schedule(nominal, end - start)
    start += max(0.0, (end - start) - sum(phases)) / 2  # centre the routine in the clip
    spread, dip, extended = np.radians(rng.uniform(12, 18)), rng.uniform(0.2, 0.3), 0.03

    # Hop schedule: (take-off, landing, feet apart after landing)
    hops, clock = [], start + phases[0]
    for hop in range(2 * cycles):
        hops.append((clock, clock + phases[1 + 2 * hop], 1.0 if hop % 2 == 0 else 0.0))
        clock += phases[1 + 2 * hop] + phases[2 + 2 * hop]
    leg_times, legs, arm_times, point_times, point = [start], [0.0], [start], [start], [0.0]
    for index, (takeoff, landing, apart) in enumerate(hops):
        quarter = (landing - takeoff) / 4  # the feet move apart or together only high in the air
        leg_times += [takeoff + quarter, landing - quarter]
        legs += [1.0 - apart, apart]
        arm_times += [takeoff - 0.4 * phases[2 * index], landing + 0.4 * phases[2 + 2 * index]]  # also on the ground
        point_times += [takeoff + 0.3 * (landing - takeoff), (takeoff + landing) / 2, landing - 0.3 * (landing - takeoff)]
        point += [0.0, 1.0, 0.0]
    legs_apart = track(t, leg_times + [end], legs + [0.0])
    arms_up = track(t, arm_times + [end], legs + [0.0])

    # Pelvis plan: standing heights come from the pose table, the flights are ballistic.
    def standing(depth: float, apart: float) -> float:
        pose = np.zeros((1, 22, 3))
        _set_jack_legs(pose, np.array([depth]), np.array([apart]), spread)
        return float(standing_heights(pose)[0])

    stand = standing(0.0, 0.0)
    height, flying, airtime = np.full(len(t), stand), np.zeros(len(t), dtype=bool), np.zeros(len(t))
    velocities = []
    for takeoff, landing, apart in hops:
        up, down = standing(extended, 1.0 - apart), standing(extended, apart)
        duration = landing - takeoff
        rise = (down - up) / duration + 0.5 * GRAVITY * duration  # take-off speed that lands at `down`
        inside = (t >= takeoff) & (t < landing)
        tau = t[inside] - takeoff
        height[inside] = up + rise * tau - 0.5 * GRAVITY * tau**2
        flying |= inside
        airtime[inside] = tau / duration
        velocities.append((up, rise, down, rise - GRAVITY * duration))
    crouch_start, crouch_end = start, start + 0.6 * phases[0]
    bottom = standing(dip, 0.0)
    segments = [(crouch_end, hops[0][0], bottom, 0.0, velocities[0][0], velocities[0][1])]
    for (_, landing, _), (next_takeoff, _, _), arrival, departure in zip(hops, hops[1:], velocities, velocities[1:]):
        segments.append((landing, next_takeoff, arrival[2], arrival[3], departure[0], departure[1]))
    last_landing, absorbed = hops[-1][1], hops[-1][1] + 0.5 * phases[-1]
    segments.append((last_landing, absorbed, velocities[-1][2], velocities[-1][3], bottom, 0.0))
    for t0, t1, z0, v0, z1, v1 in segments:
        inside = (t >= t0) & (t < t1)
        height[inside] = _hermite(t[inside], t0, t1, z0, v0, z1, v1)
    dipping = (t >= crouch_start) & (t < crouch_end)
    height[dipping] = stand + (bottom - stand) * ease((t[dipping] - crouch_start) / (crouch_end - crouch_start))
    stood = absorbed + 0.5 * phases[-1]
    rising = (t >= absorbed) & (t < stood)
    height[rising] = bottom + (stand - bottom) * ease((t[rising] - absorbed) / (stood - absorbed))
    _set_flights(program, height, flying)
    depth = np.where(flying, extended + 0.1 * np.sin(np.pi * airtime), _jack_depth(height, legs_apart, spread))
    _set_jack_legs(angles, depth, legs_apart, spread)
    overhead = np.radians(rng.uniform(155, 175))
    for side in ("left", "right"):
        hang = shoulder_abduction(angles, side)
        set_shoulder(angles, side, abduction=hang + arms_up * (overhead - hang), flexion=_arm_flexion(angles, side))
        flexion = angles[:, ELBOW[side], 1] * (-1.0 if side == "left" else 1.0)
        set_elbow(angles, side, flexion=(1.0 - 0.6 * arms_up) * flexion)
    program.ankle_extra[:, :, PITCH] = np.radians(15.0) * track(t, point_times + [end], point + [0.0])[:, None]
    return program
