"""Editing cost: regenerate one 3-s strip of a 10-strip and of a 60-strip timeline (bundled demo model).

An edit denoises a window around the strip (the strip, its blend margins and one relative horizon of
context each side), so its cost should not grow with the timeline. The source results are made with
one denoising step: only their length matters for the timing.
"""
from __future__ import annotations

import statistics
import time

import torch

from .checkpoint import load_model
from .composition import compose
from .corpus.actions import ACTIONS
from .demo import DEMO_CHECKPOINT
from .editing import regenerate

STRIP_SECONDS = 3.0


def timeline(strips: int, fps: float) -> list[tuple[str, int]]:
    names = [name for name in ACTIONS if name != "jumping jacks"]
    return [(names[i % len(names)], int(STRIP_SECONDS * fps)) for i in range(strips)]


def time_regenerate(model, strips: int, steps: int, repeats: int) -> list[float]:
    segments = timeline(strips, model.config.fps)
    source = compose(model, segments, steps=1, seed=0)
    middle = strips // 2
    edited = list(segments)
    edited[middle] = ("kick" if segments[middle][0] != "kick" else "squat", segments[middle][1])
    regenerate(model, source, edited, steps=2, seed=0)  # warm-up (text features, kernels)
    seconds = []
    for repeat in range(repeats):
        started = time.perf_counter()
        regenerate(model, source, edited, steps=steps, seed=repeat)
        seconds.append(time.perf_counter() - started)
    return seconds


def print_editing_table(steps: int = 20, repeats: int = 5) -> None:
    model = load_model(DEMO_CHECKPOINT, precision="auto")
    print(f"\nEditing: regenerate the middle 3-s strip (bundled demo model, {steps} steps, precision auto, "
          f"{torch.get_num_threads()} torch threads, {repeats} runs each)")
    print(f"{'timeline':<22}{'frames':>8}{'min s':>8}{'median s':>10}{'max s':>8}")
    medians = {}
    for strips in (10, 60):
        seconds = time_regenerate(model, strips, steps, repeats)
        medians[strips] = statistics.median(seconds)
        frames = int(strips * STRIP_SECONDS * model.config.fps)
        print(f"{f'{strips} strips of 3 s':<22}{frames:>8}{min(seconds):>8.2f}{medians[strips]:>10.2f}"
              f"{max(seconds):>8.2f}", flush=True)
    print(f"60-strip / 10-strip median: {medians[60] / medians[10]:.2f}x")
