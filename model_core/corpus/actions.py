"""The corpus's action vocabulary: what each action is called and which generator makes it."""
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from . import gestures, jumps, locomotion
from .poses import ClipContext, ClipProgram

Generator = Callable[[np.random.Generator, ClipContext], ClipProgram]


@dataclass(frozen=True)
class ActionSpec:
    name: str
    phrasings: list[str]  # every text a segment of this action may carry
    generate: Generator
    gait: bool = False  # a stepping cycle: chains phase-continuously with other gaits
    min_seconds: float = 1.0  # shortest duration that fits one full repetition


def _gait(style_factory) -> Generator:
    return lambda rng, ctx: locomotion.gait_program(rng, ctx, style_factory(rng))


_SPECS = [
    ActionSpec("walk forward", [
        "walk forward", "a person walks forward", "walking ahead", "someone walks straight ahead",
        "a man walks forward at a steady pace", "walk", "the person takes a few steps forward",
    ], _gait(locomotion.walk_style), gait=True),
    ActionSpec("walk backward", [
        "walk backward", "a person walks backwards", "walking backwards", "someone steps back",
        "the person walks in reverse", "back up a few steps",
    ], _gait(partial(locomotion.walk_style, direction="backward")), gait=True),
    ActionSpec("turn left", [
        "turn left", "a person turns to the left", "turning left", "someone turns around to their left",
        "rotate to the left", "the person turns left on the spot",
    ], _gait(partial(locomotion.turn_style, left=True)), gait=True),
    ActionSpec("turn right", [
        "turn right", "a person turns to the right", "turning right", "someone turns around to their right",
        "rotate to the right", "the person turns right on the spot",
    ], _gait(partial(locomotion.turn_style, left=False)), gait=True),
    ActionSpec("side step left", [
        "side step left", "a person steps sideways to the left", "sidestepping to the left",
        "shuffle to the left", "someone moves sideways to their left",
    ], _gait(partial(locomotion.side_step_style, left=True)), gait=True),
    ActionSpec("side step right", [
        "side step right", "a person steps sideways to the right", "sidestepping to the right",
        "shuffle to the right", "someone moves sideways to their right",
    ], _gait(partial(locomotion.side_step_style, left=False)), gait=True),
    ActionSpec("run", [
        "run", "a person runs forward", "running", "jogging forward", "someone jogs ahead",
        "the person runs straight ahead",
    ], _gait(locomotion.run_style), gait=True),
    ActionSpec("jump in place", [
        "jump in place", "a person jumps up and down", "jumping on the spot", "someone hops in place",
        "jump", "the person jumps straight up",
    ], jumps.jump, min_seconds=1.2),
    ActionSpec("wave right hand", [
        "wave the right hand", "a person waves with their right hand", "waving the right arm",
        "someone waves hello with the right hand", "wave with the right hand",
    ], partial(gestures.wave, side="right")),
    ActionSpec("wave left hand", [
        "wave the left hand", "a person waves with their left hand", "waving the left arm",
        "someone waves hello with the left hand", "wave with the left hand",
    ], partial(gestures.wave, side="left")),
    ActionSpec("raise both arms", [
        "raise both arms", "a person raises both arms", "lifting both arms up",
        "someone puts their arms up in the air", "raise the arms above the head", "hands up",
    ], gestures.raise_arms),
    ActionSpec("squat", [
        "squat", "a person squats down", "squatting", "someone crouches down and stands back up",
        "do a squat", "bend the knees into a squat",
    ], gestures.squat),
    ActionSpec("kick", [
        "kick", "a person kicks", "kicking", "someone kicks forward with one leg", "a front kick",
        "the person kicks the air",
    ], gestures.kick),
    ActionSpec("jumping jacks", [
        "jumping jacks", "a person does jumping jacks", "doing jumping jacks", "someone performs star jumps",
        "jumping jack exercise",
    ], jumps.jumping_jacks, min_seconds=2.0),
    ActionSpec("stand still", [
        "stand still", "a person stands still", "standing", "someone stands in place", "idle", "stand",
    ], gestures.stand_still),
]

ACTIONS: dict[str, ActionSpec] = {spec.name: spec for spec in _SPECS}
ACTION_NAMES: tuple[str, ...] = tuple(ACTIONS)
