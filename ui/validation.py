"""Validation messages for the panel and the overlay, computed from the scene on each redraw."""
from ..flowmdm_blender import preferences
from ..flowmdm_blender.properties import read_strips, scene_fps
from ..flowmdm_blender.strips import StripIssue, TrainedRange, validate


def scene_issues(context) -> list[StripIssue]:
    """Issues of the scene's strips against the selected model's trained range.

    Without the engine (torch not installed yet) only the timing checks run, and one issue says why.
    """
    scene = context.scene
    try:
        from ..flowmdm_blender import generate
        trained = generate.trained_range(generate.settings_from_preferences(preferences.get(context)))
        extra = []
    except ImportError as error:
        trained = TrainedRange(fps=scene_fps(scene), min_frames=1, max_frames=10**9)
        extra = [StripIssue(None, "WARNING", f"Engine unavailable ({error}): install the dependencies in Preferences.")]
    return validate(read_strips(scene), scene_fps(scene), trained) + extra
