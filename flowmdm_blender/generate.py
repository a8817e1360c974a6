"""One generation, in three parts that run in different places.

`snapshot_request` reads the scene and preferences into plain values on the main thread;
`run_request` runs the engine on those values (on the worker thread, never touching bpy);
`apply_result` writes the motion into the scene on the main thread as a new take.
`generate_blocking` chains them for background mode, tests and the batch command.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Callable

from . import jobs, model_cache, provenance
from .engine import submodule
from .strips import Strip, TrainedRange, has_errors, model_segments, validate

# preference enum → the dataset whose trained range applies before a model is loaded
CHOICE_DATASET = {'DEMO': "procedural", 'BABEL': "babel", 'HUMANML': "humanml", 'CUSTOM': "babel"}


@dataclass
class Settings:
    """What the preferences decide, as plain values (batch mode fills it from the command line)."""
    checkpoint: str
    clip_path: str | None = None
    device: str = "auto"  # auto, cpu, cuda, cuda:N, mps
    steps: int = 50
    guidance: float | None = None  # None: the model's default
    bpe_fraction: float | None = None
    dataset_hint: str = "procedural"
    smpl_model_path: str | None = None  # the user's SMPL/SMPL-H file: exact rest joints and a body mesh
    sampler: str = "ddpm"
    precision: str = "auto"


@dataclass
class GenerationRequest:
    strips: list[Strip]
    scene_fps: float
    seed: int
    settings: Settings
    scene_name: str = ""
    reproduces: str = ""  # the take this request re-runs (Reproduce Take), else ""


def bundled_checkpoint() -> str:
    """The demo model shipped inside model_core (the default when nothing else is chosen)."""
    return str(submodule("demo").DEMO_CHECKPOINT)


def settings_from_preferences(prefs) -> Settings:
    """Settings from the add-on preferences, or the bundled defaults when `prefs` is None."""
    if prefs is None:
        return Settings(checkpoint=bundled_checkpoint())
    paths = {'DEMO': bundled_checkpoint(), 'BABEL': prefs.babel_checkpoint,
             'HUMANML': prefs.humanml_checkpoint, 'CUSTOM': prefs.custom_checkpoint}
    device = {'AUTO': "auto", 'CPU': "cpu", 'MPS': "mps", 'CUDA': f"cuda:{prefs.cuda_index}"}[prefs.device]
    return Settings(
        checkpoint=_absolute(paths[prefs.checkpoint_choice]),
        clip_path=_absolute(prefs.clip_path) if prefs.checkpoint_choice != 'DEMO' and prefs.clip_path else None,
        device=device,
        steps=prefs.default_steps,
        guidance=prefs.default_guidance if prefs.override_guidance else None,
        bpe_fraction=prefs.default_bpe_fraction if prefs.override_bpe else None,
        dataset_hint=CHOICE_DATASET[prefs.checkpoint_choice],
        smpl_model_path=_absolute(prefs.smpl_model_path) if prefs.smpl_model_path else None,
    )


def _absolute(path: str) -> str:
    """Blender's `//relative` paths → absolute (bpy.path knows the .blend's folder)."""
    if path.startswith("//"):
        import bpy
        return bpy.path.abspath(path)
    return os.path.expanduser(path)


def trained_range(settings: Settings) -> TrainedRange:
    """The loaded model's trained range if it is this checkpoint's, else the dataset's defaults."""
    model = model_cache.loaded_model(settings.checkpoint)
    config = getattr(model, "config", None)
    if config is None:
        defaults = submodule("config").DATASET_DEFAULTS[settings.dataset_hint]
        return TrainedRange(defaults["fps"], defaults["min_segment_frames"], defaults["max_segment_frames"])
    return TrainedRange(config.fps, config.min_segment_frames, config.max_segment_frames, config.max_total_frames)


def selected_model_fps(prefs) -> float:
    """The frame rate of the model the preferences select (timeline files are measured in it)."""
    return trained_range(settings_from_preferences(prefs)).fps


def snapshot_request(scene, settings: Settings) -> GenerationRequest:
    """Plain values for the worker; raises ValueError when the strips cannot be generated."""
    from .properties import read_strips, scene_fps

    strips = read_strips(scene)
    issues = validate(strips, scene_fps(scene), trained_range(settings))
    if has_errors(issues):
        raise ValueError("; ".join(issue.message for issue in issues if issue.level == "ERROR"))
    return GenerationRequest(strips=strips, scene_fps=scene_fps(scene), seed=scene.flowmdm.seed,
                             settings=settings, scene_name=scene.name)


def request_from_take(action, scene) -> GenerationRequest:
    """A request that re-runs a take with the settings it recorded; ValueError when it cannot."""
    from . import provenance
    record = provenance.read(action)
    if record is None:
        raise ValueError(f"Take '{action.name}' has no record of its settings (made before records were kept).")
    path = record["checkpoint"]
    if not os.path.isfile(path):
        raise ValueError(f"Take '{action.name}' was made with {path}, which is not there any more.")
    if provenance.checkpoint_sha256(path) != record["checkpoint_sha256"]:
        raise ValueError(f"{path} has changed since take '{action.name}' was made: its motion cannot be reproduced.")
    texts = json.loads(record["strip_texts"])
    strips = [Strip(text, start, length) for text, start, length in
              zip(texts, record["strip_starts"], record["strip_lengths"])]
    settings = Settings(checkpoint=path, clip_path=record["clip_path"] or None, device=record["device"],
                        steps=record["steps"], guidance=record["guidance"], bpe_fraction=record["bpe_fraction"],
                        smpl_model_path=record["smpl_model_path"] or None, sampler=record["sampler"],
                        precision=record["precision"])
    return GenerationRequest(strips=strips, scene_fps=record["scene_fps"], seed=record["seed"], settings=settings,
                             scene_name=scene.name, reproduces=action.name)


@dataclass
class Result:
    motion: object  # model_core.composition.Motion
    frame_start: int  # scene frame of the first strip
    provenance: dict | None = None  # provenance.describe(...) of this run


def run_request(request: GenerationRequest, progress: Callable[[int, int], None] | None = None, cancel=None) -> Result:
    """Load (or reuse) the model and compose the strips. Runs off the main thread: no bpy here."""
    settings = request.settings
    device = model_cache.resolve_device(settings.device)
    model = model_cache.get_model(settings.checkpoint, settings.clip_path, device)
    segments, frame_start = model_segments(request.strips, request.scene_fps, model.config.fps)
    config = model.config
    guidance = config.guidance if settings.guidance is None else settings.guidance
    if config.cond_mask_prob == 0:
        guidance = 1.0  # trained without text dropout: compose fixes it at 1, the record says so
    bpe_fraction = config.bpe_fraction if settings.bpe_fraction is None else settings.bpe_fraction
    precision = submodule("precision").resolve_precision(settings.precision, device).name
    composition = submodule("composition")
    try:
        motion = composition.compose(
            model, segments, steps=settings.steps, guidance=guidance, bpe_fraction=bpe_fraction,
            seed=request.seed, device=device, precision=precision, sampler=settings.sampler,
            progress=progress, cancel=cancel)
    except composition.Cancelled:
        raise Cancelled("generation cancelled") from None
    record = provenance.describe(settings, request.strips, request.scene_fps, request.seed, guidance=guidance,
                                 bpe_fraction=bpe_fraction, precision=precision, device=str(device))
    return Result(motion=motion, frame_start=frame_start, provenance=record)


def apply_result(scene, request: GenerationRequest, result: Result):
    """Write the motion into `scene` as a new take (main thread); returns apply's TakeInfo."""
    import bpy

    from .apply import apply_motion

    last_frame = max(strip.end for strip in request.strips) - 1  # frame_end is inclusive
    info = apply_motion(scene, result.motion, seed=request.seed, frame_start=result.frame_start,
                        smpl_model_path=request.settings.smpl_model_path, frame_end=last_frame)
    if result.provenance is not None:
        provenance.write(bpy.data.actions[info.action_name], result.provenance)
    if request.reproduces:
        return info  # a re-run leaves the scene's next seed alone
    scene.flowmdm.seed = request.seed + 1 if scene.flowmdm.new_seed_each_take else request.seed
    return info


class Cancelled(Exception):
    """The run stopped at the user's request (composition's Cancelled, without importing torch)."""


def generate_blocking(scene, settings: Settings, on_progress: Callable[[jobs.Progress], None] | None = None,
                      request: GenerationRequest | None = None):
    """Snapshot (or take ``request``), compose and apply on this thread (background mode, tests,
    batch); returns TakeInfo."""
    request = request or snapshot_request(scene, settings)
    result = jobs.run_blocking(lambda progress, cancel: run_request(request, progress, cancel), on_progress)
    return apply_result(scene, request, result)
