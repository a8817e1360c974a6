"""Timeline files: the official FlowMDM `{"text": [...], "lengths": [...]}` JSON.

Lengths are in the model's frames (30 fps Babel, 20 fps HumanML3D). Optional keys written by this
project: "start" (frame where each segment starts, for editors that place strips with gaps), "fps",
and "path" (one entry per segment, null where none: [[x, y], ...] metres on the ground plane,
relative to where the segment starts, that the root follows). Generation always packs the segments
end to end, as the official code does.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path


class TimelineError(ValueError):
    """A timeline file or list that cannot be used, with a message naming the problem."""


@dataclass
class Timeline:
    segments: list[tuple[str, int]]  # (text, frames)
    starts: list[int] | None = None
    fps: float | None = None
    paths: list | None = None  # per segment: [[x, y], ...] or None


def _whole_number(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def parse_timeline(data, source: str = "timeline") -> Timeline:
    """Validate a decoded timeline object; TimelineError says which key or segment is wrong."""
    if not isinstance(data, dict):
        raise TimelineError(f"{source}: expected a JSON object with 'text' and 'lengths' lists")
    missing = [key for key in ("text", "lengths") if key not in data]
    if missing:
        raise TimelineError(f"{source}: missing key(s) {', '.join(map(repr, missing))}; "
                            "expected {\"text\": [...], \"lengths\": [...]}")
    texts, lengths = data["text"], data["lengths"]
    if not isinstance(texts, list) or not isinstance(lengths, list):
        raise TimelineError(f"{source}: 'text' and 'lengths' must both be lists")
    if len(texts) != len(lengths):
        raise TimelineError(f"{source}: 'text' has {len(texts)} entries but 'lengths' has {len(lengths)}")
    if not texts:
        raise TimelineError(f"{source}: the timeline has no segments")
    for i, (text, length) in enumerate(zip(texts, lengths), start=1):
        if not isinstance(text, str) or not text.strip():
            raise TimelineError(f"{source}: segment {i} needs a non-empty text string, got {text!r}")
        if not _whole_number(length) or length <= 0:
            raise TimelineError(f"{source}: segment {i} ({text!r}) length must be a positive whole "
                                f"number of frames, got {length!r}")
    starts = data.get("start")
    if starts is not None:
        if not isinstance(starts, list) or len(starts) != len(texts):
            raise TimelineError(f"{source}: 'start' must list one frame per segment ({len(texts)})")
        if not all(_whole_number(s) and s >= 0 for s in starts):
            raise TimelineError(f"{source}: 'start' frames must be whole numbers ≥ 0")
    fps = data.get("fps")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps <= 0):
        raise TimelineError(f"{source}: 'fps' must be a positive number, got {fps!r}")
    paths = data.get("path")
    if paths is not None:
        paths = _parse_paths(paths, len(texts), source)
    return Timeline(list(zip(texts, lengths)), starts, fps, paths)


def _parse_paths(paths, count: int, source: str) -> list:
    from .paths import validate_path  # numpy only

    if not isinstance(paths, list) or len(paths) != count:
        raise TimelineError(f"{source}: 'path' must list one entry per segment ({count}), null where a "
                            "segment has none")
    parsed = []
    for i, path in enumerate(paths, start=1):
        if path is None:
            parsed.append(None)
            continue
        try:
            parsed.append(validate_path(path, f"{source}: segment {i} path").tolist())
        except ValueError as error:
            raise TimelineError(str(error)) from None
    return parsed


def load_timeline(path: str | Path) -> Timeline:
    path = Path(path)
    if not path.is_file():
        raise TimelineError(f"timeline file not found: {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise TimelineError(f"{path}: not valid JSON ({error})") from None
    return parse_timeline(data, str(path))


def read_timeline(path: str | Path) -> list[tuple[str, int]]:
    """The (text, frames) segments of a timeline file."""
    return load_timeline(path).segments


def write_timeline(path: str | Path, segments: list[tuple[str, int]], starts: list[int] | None = None,
                   fps: float | None = None, paths: list | None = None) -> None:
    """Write the official format (plus "start"/"fps"/"path" when given); validated like a read."""
    data: dict = {"text": [text for text, _ in segments], "lengths": [frames for _, frames in segments]}
    if starts is not None:
        data["start"] = list(starts)
    if fps is not None:
        data["fps"] = fps
    if paths is not None and any(p is not None for p in paths):
        data["path"] = [None if p is None else [list(map(float, point)) for point in p] for p in paths]
    parse_timeline(data, str(path))
    Path(path).write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
