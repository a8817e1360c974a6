"""Timeline JSON and timeline markers ↔ strips, without bpy.

The file format is FlowMDM's own `{"text": [...], "lengths": [...]}` with lengths in model frames,
so files round-trip with the official `runners/generate.py`. We add `"start"` (first frame of each
segment, in the same model frames as `lengths`) and `"fps"` (the frame rate of those numbers);
official tools ignore both. This module does not import the engine, so timelines can be edited in
Blender before torch is installed.
"""
from __future__ import annotations

import json
import os

from .strips import Strip, to_model_frames, to_scene_frames


class TimelineFormatError(ValueError):
    pass


def read_timeline_file(path: str, scene_fps: float, default_model_fps: float, scene_start: int = 1) -> list[Strip]:
    """Strips in scene frames from a timeline JSON file.

    Without `"start"`, the segments are laid end to end from `scene_start`; without `"fps"`, the
    lengths are taken to be at `default_model_fps` (the selected model's rate).
    """
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
    except FileNotFoundError:
        raise TimelineFormatError(f"Timeline file not found: {path}") from None
    except json.JSONDecodeError as error:
        raise TimelineFormatError(f"{path} is not valid JSON ({error}).") from None
    return strips_from_dict(data, scene_fps, default_model_fps, scene_start, source=os.path.basename(path))


def strips_from_dict(data, scene_fps: float, default_model_fps: float, scene_start: int = 1, source: str = "timeline") -> list[Strip]:
    if not isinstance(data, dict) or "text" not in data or "lengths" not in data:
        raise TimelineFormatError(f'{source}: expected an object {{"text": [...], "lengths": [...]}} (FlowMDM format).')
    texts, lengths = data["text"], data["lengths"]
    if not isinstance(texts, list) or not isinstance(lengths, list) or len(texts) != len(lengths):
        raise TimelineFormatError(f'{source}: "text" and "lengths" must be lists of the same length '
                                  f'(got {len(texts) if isinstance(texts, list) else "?"} and '
                                  f'{len(lengths) if isinstance(lengths, list) else "?"}).')
    for i, (text, length) in enumerate(zip(texts, lengths)):
        if not isinstance(text, str) or not text.strip():
            raise TimelineFormatError(f"{source}: segment {i + 1} has no text (got {text!r}).")
        if isinstance(length, bool) or not isinstance(length, (int, float)) or length <= 0 or length != int(length):
            raise TimelineFormatError(f"{source}: segment {i + 1} length must be a positive whole number of frames (got {length!r}).")
    fps = float(data.get("fps", default_model_fps))
    if fps <= 0:
        raise TimelineFormatError(f'{source}: "fps" must be positive (got {fps}).')
    starts = data.get("start")
    if starts is not None and (not isinstance(starts, list) or len(starts) != len(texts)):
        raise TimelineFormatError(f'{source}: "start" must list one frame per segment ({len(texts)}).')

    strips = []
    frame = scene_start
    for i, (text, length) in enumerate(zip(texts, lengths)):
        duration = to_scene_frames(int(length), scene_fps, fps)
        if starts is not None:
            start = scene_start + round(float(starts[i]) * scene_fps / fps)
        else:
            start = frame
        strips.append(Strip(text=text.strip(), start=start, duration=duration))
        frame = start + duration
    return strips


def timeline_dict(strips: list[Strip], scene_fps: float, model_fps: float, scene_start: int | None = None) -> dict:
    """The JSON object for `strips` in time order, lengths and starts in model frames."""
    ordered = sorted(strips, key=lambda s: s.start)
    origin = ordered[0].start if (ordered and scene_start is None) else (scene_start or 0)
    return {
        "text": [s.text for s in ordered],
        "lengths": [to_model_frames(s.duration, scene_fps, model_fps) for s in ordered],
        "start": [round((s.start - origin) * model_fps / scene_fps) for s in ordered],
        "fps": model_fps,
    }


def write_timeline_file(path: str, strips: list[Strip], scene_fps: float, model_fps: float) -> None:
    if not strips:
        raise TimelineFormatError("Nothing to export: the strip list is empty.")
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(timeline_dict(strips, scene_fps, model_fps), handle, indent=2)
        handle.write("\n")


def strips_from_markers(markers: list[tuple[str, int]], scene_end: int, default_duration: int) -> list[Strip]:
    """One strip per named marker, lasting until the next marker.

    The last strip lasts until the scene's end frame (inclusive) or `default_duration` if the scene
    ends before it. Markers with empty names are skipped.
    """
    named = sorted(((name.strip(), frame) for name, frame in markers if name.strip()), key=lambda m: m[1])
    strips = []
    for (name, frame), following in zip(named, named[1:] + [None]):
        if following is not None:
            duration = following[1] - frame
        else:
            duration = scene_end + 1 - frame if scene_end >= frame + 1 else default_duration
        if duration > 0:
            strips.append(Strip(text=name, start=frame, duration=duration))
    return strips
