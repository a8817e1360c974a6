"""Timeline strip logic on plain dataclasses, so it is testable without Blender.

A strip is a text prompt with a start frame and a duration, both in *scene* frames. The model
composes one continuous motion from segments measured in *model* frames (30 fps Babel and the demo
model, 20 fps HumanML3D), so everything that crosses that border goes through the fps helpers here.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, replace


@dataclass
class Strip:
    text: str
    start: int  # first scene frame
    duration: int  # scene frames
    lock: bool = False  # keep this strip's motion: edits never regenerate it
    seed: int = 0  # this strip's seed when it is regenerated; 0: the scene's seed + its position
    selected: bool = False  # marked for Regenerate Selected
    path: object = None  # a curve Object to follow (main thread only; requests carry sampled points)

    @property
    def end(self) -> int:
        """First scene frame after the strip."""
        return self.start + self.duration


@dataclass(frozen=True)
class TrainedRange:
    """What the model was trained on: segment lengths in model frames at the model's fps."""
    fps: float
    min_frames: int
    max_frames: int
    max_total_frames: int | None = None


@dataclass(frozen=True)
class StripIssue:
    index: int | None  # list index of the strip, None for the whole timeline
    level: str  # "ERROR" blocks generation, "WARNING" does not
    message: str


def to_model_frames(scene_frames: int, scene_fps: float, model_fps: float) -> int:
    """Scene frames → model frames (at least 1), rounding to the nearest frame."""
    return max(1, round(scene_frames * model_fps / scene_fps))


def to_scene_frames(model_frames: int, scene_fps: float, model_fps: float) -> int:
    return max(1, round(model_frames * scene_fps / model_fps))


def in_time_order(strips: list[Strip]) -> list[int]:
    """List indices sorted by start frame (stable, so equal starts keep list order)."""
    return sorted(range(len(strips)), key=lambda i: strips[i].start)


def validate(strips: list[Strip], scene_fps: float, trained: TrainedRange) -> list[StripIssue]:
    """Everything an animator should fix or know before generating, in time order."""
    issues: list[StripIssue] = []
    if not strips:
        return [StripIssue(None, "ERROR", "No strips: add at least one strip to generate motion.")]
    for i, strip in enumerate(strips):
        if not strip.text.strip():
            issues.append(StripIssue(i, "ERROR", f"Strip {i + 1} has no text: describe the action."))
        if strip.duration <= 0:
            issues.append(StripIssue(i, "ERROR", f"Strip {i + 1} has duration {strip.duration}: it must be at least 1 frame."))
            continue
        frames = to_model_frames(strip.duration, scene_fps, trained.fps)
        lo_s, hi_s = trained.min_frames / trained.fps, trained.max_frames / trained.fps
        if frames < trained.min_frames or frames > trained.max_frames:
            kind = "short" if frames < trained.min_frames else "long"
            issues.append(StripIssue(i, "WARNING", (
                f"Strip {i + 1} is too {kind} ({frames / trained.fps:.1f} s): the model was trained on "
                f"{lo_s:.1f}–{hi_s:.1f} s ({trained.min_frames}–{trained.max_frames} frames at "
                f"{trained.fps:g} fps); expect weaker motion.")))
    order = in_time_order(strips)
    for a, b in zip(order, order[1:]):
        first, second = strips[a], strips[b]
        if second.start < first.end:
            issues.append(StripIssue(b, "ERROR", (
                f"Strip {b + 1} overlaps strip {a + 1} by {first.end - second.start} frames: FlowMDM "
                f"composes one action at a time; move it or use Pack.")))
        elif second.start > first.end:
            issues.append(StripIssue(a, "WARNING", (
                f"Gap of {second.start - first.end} frames after strip {a + 1}: its action is extended "
                f"to fill the gap (use Pack to close it).")))
    if trained.max_total_frames:
        total = sum(to_model_frames(s.duration, scene_fps, trained.fps) for s in strips if s.duration > 0)
        if total > trained.max_total_frames:
            issues.append(StripIssue(None, "ERROR", (
                f"The timeline is {total} model frames long; this model supports at most "
                f"{trained.max_total_frames}. Remove or shorten strips.")))
    return issues


def has_errors(issues: list[StripIssue]) -> bool:
    return any(issue.level == "ERROR" for issue in issues)


def model_segments(strips: list[Strip], scene_fps: float, model_fps: float) -> tuple[list[tuple[str, int]], int]:
    """The (text, model_frames) segments to compose, in time order, and the scene frame they start on.

    A strip lasts until the next one starts, so a gap extends the earlier action and the segment
    boundaries land on the strip starts the animator sees.
    """
    if not strips:
        raise ValueError("No strips to compose: add at least one strip.")
    ordered = [strips[i] for i in in_time_order(strips)]
    segments = []
    for strip, following in zip(ordered, ordered[1:] + [None]):
        span = (following.start - strip.start) if following is not None else strip.duration
        if span <= 0:
            raise ValueError(f"Strip '{strip.text}' at frame {strip.start} overlaps the next strip; fix the overlap first.")
        segments.append((strip.text.strip(), to_model_frames(span, scene_fps, model_fps)))
    return segments, ordered[0].start


def pack(strips: list[Strip], start: int | None = None) -> list[Strip]:
    """Strips end to end in list order, starting at `start` (default: the earliest start)."""
    if not strips:
        return []
    frame = min(s.start for s in strips) if start is None else start
    packed = []
    for strip in strips:
        packed.append(replace(strip, start=frame))
        frame += strip.duration
    return packed


def split(strips: list[Strip], index: int, frame: int) -> list[Strip]:
    """Cut strip `index` at scene frame `frame`; both halves keep the text."""
    strip = strips[index]
    if not strip.start < frame < strip.end:
        raise ValueError(f"Frame {frame} is not inside strip {index + 1} ({strip.start}–{strip.end - 1}): "
                         f"move the current frame into the strip to split it.")
    left = replace(strip, duration=frame - strip.start)
    right = replace(strip, start=frame, duration=strip.end - frame)
    return strips[:index] + [left, right] + strips[index + 1:]


def duplicate(strips: list[Strip], index: int) -> list[Strip]:
    """Insert a copy right after strip `index`, rippling later strips to make room."""
    strip = strips[index]
    copy = replace(strip, start=strip.end)
    shifted = [replace(s, start=s.start + strip.duration) if s.start >= strip.end else s for s in strips]
    return shifted[:index + 1] + [copy] + shifted[index + 1:]


def move(strips: list[Strip], index: int, delta: int) -> list[Strip]:
    """Swap strip `index` with its neighbour `index + delta` (±1) in list and in time.

    The pair keeps the span it occupied and the gap between them; each keeps its duration.
    """
    other = index + delta
    if delta not in (-1, 1) or not 0 <= other < len(strips):
        return list(strips)
    a, b = sorted((index, other))
    first, second = strips[a], strips[b]
    if second.start < first.start:
        first, second = second, first
    gap = second.start - first.end
    new_first = replace(second, start=first.start)
    new_second = replace(first, start=new_first.end + gap)
    result = list(strips)
    result[a], result[b] = new_first, new_second
    return result


def new_strip_after(strips: list[Strip], text: str, duration: int, default_start: int) -> Strip:
    """A fresh strip starting where the last one ends."""
    start = max((s.end for s in strips), default=default_start)
    return Strip(text=text, start=start, duration=duration)


def strip_keys(strips: list[Strip], scene_fps: float, model_fps: float) -> list[tuple]:
    """What decides whether a strip keeps its motion, per strip in time order: (text, duration, path
    curve name, model frames of its span as `model_segments` measures them — None while strips overlap)."""
    ordered = [strips[i] for i in in_time_order(strips)]
    try:
        spans = [frames for _, frames in model_segments(strips, scene_fps, model_fps)[0]]
    except ValueError:  # overlapping strips: the other fields still say what changed
        spans = [None] * len(ordered)
    return [(s.text.strip(), s.duration, s.path if isinstance(s.path, str) else getattr(s.path, "name", ""), span)
            for s, span in zip(ordered, spans)]


def changed_flags(current: list, recorded: list) -> list[bool]:
    """Per current strip: True where it differs from what the take was made from.

    Strips are compared at the same position; when strips were added or removed (the counts
    differ), in order by sequence alignment, as model_core.plan_edit matches them. Spans are
    compared only when the current strips have them (they do not overlap).
    """
    if any(key[-1] is None for key in current):
        current, recorded = [key[:-1] for key in current], [key[:-1] for key in recorded]
    if len(current) == len(recorded):
        return [a != b for a, b in zip(current, recorded)]
    flags = [True] * len(current)
    matcher = difflib.SequenceMatcher(a=recorded, b=current, autojunk=False)
    for block in matcher.get_matching_blocks():
        for k in range(block.size):
            flags[block.b + k] = False
    return flags


def effective_seeds(strips: list[Strip], scene_seed: int) -> list[int]:
    """One seed per strip in time order: its own, or (0) the scene's seed plus its position, so a
    regenerated strip gets new noise when the scene seed changes and the same noise when pinned."""
    ordered = [strips[i] for i in in_time_order(strips)]
    return [s.seed if s.seed > 0 else scene_seed + i for i, s in enumerate(ordered)]
