"""Chain actions into sequences with cross-faded transitions, and build a corpus from a seed.

Each segment's action is generated a little longer than the segment (half a transition on each
side it has a neighbour) and neighbouring clips are cross-faded over 0.3-0.6 s centred on the
boundary, by blending their joint-angle programs. Gaits that follow gaits continue the same step
phase, so a walk turns into a run without a stumble; a gait next to a non-gait starts or stops
from standing. The blended program is realised once per sequence (assemble.py), so heading and
position are continuous by construction and the feet stay planted through transitions too.
"""
import math
from dataclasses import dataclass

import numpy as np
from torch import Tensor

from .actions import ACTION_NAMES, ACTIONS
from .assemble import realise
from .phrases import draw_phrase
from .poses import FPS, ClipContext, ClipProgram, ease

SECONDS_PER_ACTION = (1.0, 5.0)
TRANSITION_SECONDS = (0.3, 0.6)
_BLENDED_FIELDS = ("angles", "ankle_extra", "turn_rate", "lower_foot_anchor", "lift", "airborne")


@dataclass
class Sample:
    """One corpus sequence: SMPL-H / SMPL local rotations, Z-up root translation, 30 fps."""

    rotmats: Tensor  # [T, 22, 3, 3] local rotations; [:, 0] is the global orientation (Z-up world)
    translation: Tensor  # [T, 3] metres, Z up, floor at z = 0
    texts: list[str]  # one phrasing per segment
    lengths: list[int]  # frames per segment, summing to T
    actions: list[str]  # action name per segment (keys of ACTIONS)
    joints: Tensor  # [T, 22, 3] forward kinematics of the above on the default skeleton

    @property
    def n_frames(self) -> int:
        return self.rotmats.shape[0]


def _pick_actions(rng: np.random.Generator, count: int) -> list[str]:
    """Uniform random actions, never the same one twice in a row."""
    names = [str(rng.choice(ACTION_NAMES))]
    while len(names) < count:
        names.append(str(rng.choice([n for n in ACTION_NAMES if n != names[-1]])))
    return names


def _cross_fade_weights(pre: int, frames: int, post: int) -> np.ndarray:
    """Weight of a clip over its generated frames; neighbours' weights sum to 1 in the overlaps."""
    weights = np.ones(pre + frames + post)
    if pre:
        weights[: 2 * pre] = ease((np.arange(2 * pre) + 0.5) / (2 * pre))
    if post:
        weights[frames + pre - post:] = 1.0 - ease((np.arange(2 * post) + 0.5) / (2 * post))
    return weights


def generate_sequence(rng: np.random.Generator, n_actions: int | None = None,
                      actions: list[str] | None = None, durations: list[float] | None = None,
                      phrasing: str = "fixed") -> Sample:
    """A sequence of 1-4 random actions (or the given ones) with random durations and transitions.

    The texts are drawn last, so a phrasing ("fixed" or "rich", phrases.py) changes the words, never the motion.
    """
    if actions is None:
        actions = _pick_actions(rng, n_actions if n_actions is not None else int(rng.integers(1, 5)))
    unknown = [a for a in actions if a not in ACTIONS]
    if unknown or not actions:
        raise ValueError(f"unknown or no actions {unknown or actions}; choose from {list(ACTION_NAMES)}")
    shortest = [max(SECONDS_PER_ACTION[0], ACTIONS[a].min_seconds) for a in actions]
    if durations is None:
        durations = [rng.uniform(low, SECONDS_PER_ACTION[1]) for low in shortest]
    if len(durations) != len(actions) or any(d < low - 1e-9 for d, low in zip(durations, shortest)):
        raise ValueError(f"need one duration per action of at least {shortest} s, got {durations}")
    lengths = [int(round(d * FPS)) for d in durations]
    halves = [int(round(rng.uniform(*TRANSITION_SECONDS) * FPS / 2)) for _ in actions[1:]]
    pres, posts = [0] + halves, halves + [0]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    total = int(sum(lengths))

    blended = ClipProgram(np.zeros((total, 22, 3)), np.zeros((total, 2, 3)), *(np.zeros(total) for _ in range(4)))
    previous: ClipProgram | None = None
    for i, name in enumerate(actions):
        pre, frames, post = pres[i], lengths[i], posts[i]
        spec = ACTIONS[name]
        after_gait = i > 0 and ACTIONS[actions[i - 1]].gait and spec.gait
        before_gait = i + 1 < len(actions) and ACTIONS[actions[i + 1]].gait and spec.gait
        fade_in = not after_gait and (i > 0 or rng.random() < 0.5)
        ctx = ClipContext(
            n_frames=pre + frames + post, core=(2 * pre, pre + frames - post), fade_in=fade_in,
            fade_out=not before_gait and (i + 1 < len(actions) or rng.random() < 0.5),
            # from standing: both feet down, either foot leads; else already mid-stride
            phase0=float(rng.choice([0.0, 0.5])) if fade_in else float(rng.random()),
        )
        if after_gait:  # continue the previous gait's step cycle through the cross-fade
            overlap = pres[i - 1] + lengths[i - 1] - pre
            ctx.phase0, ctx.freq0 = float(previous.phase[overlap]), float(previous.freq[overlap])
        program = spec.generate(rng, ctx)
        weights = _cross_fade_weights(pre, frames, post)
        span = slice(starts[i] - pre, starts[i] + frames + post)
        for field in _BLENDED_FIELDS:
            values = getattr(program, field)
            getattr(blended, field)[span] += weights.reshape((-1,) + (1,) * (values.ndim - 1)) * values
        previous = program

    rotmats, translation, joints = realise(blended, heading0=rng.uniform(0.0, 2.0 * math.pi))
    texts = [draw_phrase(rng, name, phrasing) for name in actions]
    return Sample(rotmats, translation, texts, lengths, list(actions), joints)


def generate_clip(action: str, rng: np.random.Generator, duration: float | None = None) -> Sample:
    """A single-action sequence (a "real corpus clip" of that action)."""
    return generate_sequence(rng, actions=[action], durations=None if duration is None else [duration])


def build_corpus(seed: int, n_sequences: int, phrasing: str = "fixed") -> list[Sample]:
    """n_sequences random sequences; sequence k depends only on (seed, k), never on n_sequences."""
    children = np.random.SeedSequence(seed).spawn(n_sequences)
    return [generate_sequence(np.random.default_rng(child), phrasing=phrasing) for child in children]
