"""The corpus's action vocabulary: what each action is called and which generator makes it."""
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from . import gestures, jumps, locomotion
from .phrases import FIXED
from .poses import ClipContext, ClipProgram

Generator = Callable[[np.random.Generator, ClipContext], ClipProgram]


@dataclass(frozen=True)
class ActionSpec:
    name: str
    phrasings: list[str]  # the fixed phrasings (phrases.py); the rich generator says more
    generate: Generator
    gait: bool = False  # a stepping cycle: chains phase-continuously with other gaits
    min_seconds: float = 1.0  # shortest duration that fits one full repetition


def _gait(style_factory) -> Generator:
    return lambda rng, ctx: locomotion.gait_program(rng, ctx, style_factory(rng))


def _spec(name: str, generate: Generator, **options) -> ActionSpec:
    return ActionSpec(name, FIXED[name], generate, **options)


_SPECS = [
    _spec("walk forward", _gait(locomotion.walk_style), gait=True),
    _spec("walk backward", _gait(partial(locomotion.walk_style, direction="backward")), gait=True),
    _spec("turn left", _gait(partial(locomotion.turn_style, left=True)), gait=True),
    _spec("turn right", _gait(partial(locomotion.turn_style, left=False)), gait=True),
    _spec("side step left", _gait(partial(locomotion.side_step_style, left=True)), gait=True),
    _spec("side step right", _gait(partial(locomotion.side_step_style, left=False)), gait=True),
    _spec("run", _gait(locomotion.run_style), gait=True),
    _spec("jump in place", jumps.jump, min_seconds=1.2),
    _spec("wave right hand", partial(gestures.wave, side="right")),
    _spec("wave left hand", partial(gestures.wave, side="left")),
    _spec("raise both arms", gestures.raise_arms),
    _spec("squat", gestures.squat),
    _spec("kick", gestures.kick),
    _spec("jumping jacks", jumps.jumping_jacks, min_seconds=2.0),
    _spec("stand still", gestures.stand_still),
]

ACTIONS: dict[str, ActionSpec] = {spec.name: spec for spec in _SPECS}
ACTION_NAMES: tuple[str, ...] = tuple(ACTIONS)
