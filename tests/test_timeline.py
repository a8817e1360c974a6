import json
from pathlib import Path

import pytest

from model_core.timeline import TimelineError, load_timeline, parse_timeline, read_timeline, write_timeline

SCENARIOS = Path(__file__).resolve().parents[1] / "model_core" / "data" / "scenarios"


@pytest.mark.parametrize("name, segments, frames", [
    ("composition_babel.json", 32, 1780), ("composition_humanml.json", 32, 5205)])
def test_bundled_official_demo_timelines_read(name, segments, frames):
    timeline = read_timeline(SCENARIOS / name)
    assert len(timeline) == segments and sum(f for _, f in timeline) == frames
    assert timeline[0][0] == json.loads((SCENARIOS / name).read_text())["text"][0]


def test_write_then_read_round_trips_with_starts_and_fps(tmp_path):
    path = tmp_path / "t.json"
    segments = [("walk forward", 60), ("wave with the left hand", 45)]
    write_timeline(path, segments, starts=[0, 70], fps=30)
    timeline = load_timeline(path)
    assert timeline.segments == segments and timeline.starts == [0, 70] and timeline.fps == 30
    assert json.loads(path.read_text())["lengths"] == [60, 45]


@pytest.mark.parametrize("data, message", [
    ([], "expected a JSON object"),
    ({"text": ["a"]}, "missing key.*'lengths'"),
    ({"text": "walk", "lengths": [10]}, "must both be lists"),
    ({"text": ["a", "b"], "lengths": [10]}, "'text' has 2 entries but 'lengths' has 1"),
    ({"text": [], "lengths": []}, "no segments"),
    ({"text": ["walk", " "], "lengths": [10, 10]}, "segment 2 needs a non-empty text"),
    ({"text": ["walk", 3], "lengths": [10, 10]}, "segment 2 needs a non-empty text"),
    ({"text": ["walk"], "lengths": [12.5]}, "segment 1 .*positive whole number"),
    ({"text": ["walk"], "lengths": [True]}, "positive whole number"),
    ({"text": ["walk"], "lengths": [0]}, "positive whole number"),
    ({"text": ["walk"], "lengths": [10], "start": [0, 5]}, "one frame per segment"),
    ({"text": ["walk"], "lengths": [10], "start": [-3]}, "≥ 0"),
    ({"text": ["walk"], "lengths": [10], "fps": 0}, "'fps' must be a positive number"),
])
def test_bad_timelines_are_named_clearly(data, message):
    with pytest.raises(TimelineError, match=message):
        parse_timeline(data)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(TimelineError, match="not found"):
        read_timeline(tmp_path / "nope.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"text": [')
    with pytest.raises(TimelineError, match="not valid JSON"):
        read_timeline(broken)
    with pytest.raises(TimelineError, match="no segments"):
        write_timeline(tmp_path / "empty.json", [])
