"""One generation, in three parts that run in different places.

`snapshot_request` reads the scene and preferences into plain values on the main thread;
`run_request` runs the engine on those values (on the worker thread, never touching bpy);
`apply_result` writes the motion into the scene on the main thread as a new take.
`generate_blocking` chains them for background mode, tests and the batch command.
A request is a "compose" (every strip), a "regenerate" (some strips of a previous take, the rest
kept) or a "continue" (a previous take up to a frame, then new strips); edit_requests.py builds the
last two from the scene.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable

from . import jobs, model_cache
from .engine import submodule
from .strips import Strip, TrainedRange, has_errors, in_time_order, model_segments, validate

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


@dataclass
class GenerationRequest:
    strips: list[Strip]  # continue: only the strips after the kept part
    scene_fps: float
    seed: int
    settings: Settings
    scene_name: str = ""
    kind: str = "compose"  # "compose" | "regenerate" | "continue"
    previous: object = None  # regenerate / continue: the source take's Motion (take_source.motion_from_action)
    regenerate: tuple = ()  # regenerate: strips (0-based, time order) redone even if unchanged
    locked: tuple = ()  # regenerate: strips (time order) that must keep their motion
    at_frame: int | None = None  # continue: last kept model frame of `previous` (None: its last)
    frame_start: int | None = None  # continue: the scene frame `previous` starts on
    kept_strips: list = field(default_factory=list)  # continue: previous' strips that stay (the last cut)
    paths: list | None = None  # per strip in time order: model-frame [[x, y], ...] or None
    path_heading: bool = False
    seeds: list | None = None  # regenerate: one seed per strip (time order)
    rewrite: list | None = None  # continue: the scene's strip list once the take is written
    source_take: str = ""  # regenerate / continue: the action `previous` came from (its key signs are kept)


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
    from .edit_requests import sampled_paths
    return GenerationRequest(strips=strips, scene_fps=scene_fps(scene), seed=scene.flowmdm.seed,
                             settings=settings, scene_name=scene.name, paths=sampled_paths(scene, strips),
                             path_heading=scene.flowmdm.path_heading)


@dataclass
class Result:
    motion: object  # model_core.composition.Motion
    frame_start: int  # scene frame of the first strip
    strips: list = field(default_factory=list)  # what the take is made from, time order (take_source)
    kept: list | None = None  # regenerate: strips kept / regenerated (time order)
    regenerated: list | None = None


def run_request(request: GenerationRequest, progress: Callable[[int, int], None] | None = None, cancel=None) -> Result:
    """Load (or reuse) the model and compose, regenerate or continue. Off the main thread: no bpy here."""
    from .engine import model_core

    settings = request.settings
    device = model_cache.resolve_device(settings.device)
    model = model_cache.get_model(settings.checkpoint, settings.clip_path, device)
    segments, frame_start = model_segments(request.strips, request.scene_fps, model.config.fps)
    ordered = [request.strips[i] for i in in_time_order(request.strips)]
    options = dict(steps=settings.steps, guidance=settings.guidance, bpe_fraction=settings.bpe_fraction,
                   seed=request.seed, device=device, progress=progress, cancel=cancel, paths=request.paths,
                   path_heading=request.path_heading)
    if request.kind == "compose":
        return Result(model_core.compose(model, segments, **options), frame_start, ordered)
    if request.kind == "regenerate":
        plan = model_core.plan_edit(request.previous, segments, request.regenerate, request.paths)
        touched = [i for i in request.locked if i in plan.regenerated]
        if touched:
            raise ValueError(f"Strip {touched[0] + 1} ('{segments[touched[0]][0]}') is locked, but its text, length "
                             f"or path differs from the take: unlock it, or undo the change.")
        motion = model_core.regenerate(model, request.previous, segments, strips=request.regenerate,
                                       seeds=request.seeds, **options)
        return Result(motion, frame_start, ordered, plan.kept, plan.regenerated)
    if request.kind == "continue":
        motion = model_core.continue_from(model, request.previous, segments, at_frame=request.at_frame, **options)
        return Result(motion, request.frame_start, list(request.kept_strips) + ordered)
    raise ValueError(f"unknown request kind {request.kind!r}: use 'compose', 'regenerate' or 'continue'")


def apply_result(scene, request: GenerationRequest, result: Result):
    """Write the motion into `scene` as a new take (main thread); returns apply's TakeInfo."""
    from .apply import apply_motion

    import bpy

    from . import take_source
    from .properties import write_strips

    info = apply_motion(scene, result.motion, seed=request.seed, frame_start=result.frame_start,
                        smpl_model_path=request.settings.smpl_model_path)
    take_source.store(bpy.data.actions[info.action_name], result.motion, result.strips, result.frame_start,
                      request.scene_fps)
    source = bpy.data.actions.get(request.source_take) if request.source_take else None
    if source is not None:
        from .armature import find_armature
        from .key_signs import match_kept_signs
        match_kept_signs(find_armature(scene), bpy.data.actions[info.action_name], source)
    if request.rewrite is not None:
        write_strips(scene, request.rewrite, scene.flowmdm_strip_index)
    if scene.flowmdm.new_seed_each_take:
        scene.flowmdm.seed = request.seed + 1
    return info


def cancelled_error() -> type[BaseException]:
    return submodule("composition").Cancelled


def generate_blocking(scene, settings: Settings, on_progress: Callable[[jobs.Progress], None] | None = None,
                      request: GenerationRequest | None = None):
    """Snapshot (or take `request`), run and apply on this thread (background mode, tests, batch);
    returns TakeInfo."""
    request = request or snapshot_request(scene, settings)
    result = jobs.run_blocking(lambda progress, cancel: run_request(request, progress, cancel), on_progress)
    return apply_result(scene, request, result)
