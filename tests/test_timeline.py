import json
import unicodedata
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
    ({"text": ["walk"], "lengths": [10], "fps": 0}, "'fps' must be a finite number from 1 to 240"),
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


INT32_MAX = 2**31 - 1


@pytest.mark.parametrize("data, message", [
    ({"text": ["walk"], "lengths": [INT32_MAX + 1]}, "segment 1 .*at most 2147483647"),
    ({"text": ["walk"], "lengths": [10], "start": [INT32_MAX]}, "start.*2147483647"),
    ({"text": ["walk"], "lengths": [10], "start": [2**70]}, "start.*2147483647"),
    ({"text": ["walk"], "lengths": [10], "fps": float("nan")}, "'fps' must be a finite number from 1 to 240"),
    ({"text": ["walk"], "lengths": [10], "fps": float("inf")}, "'fps' must be a finite number from 1 to 240"),
    ({"text": ["walk"], "lengths": [10], "fps": 0.5}, "from 1 to 240"),
    ({"text": ["walk"], "lengths": [10], "fps": 1000}, "from 1 to 240"),
    ({"text": ["walk"], "lengths": [10], "fps": True}, "from 1 to 240"),
    ({"text": ["\x00\u200b\x07"], "lengths": [10]}, "segment 1 has no printable text"),
    ({"text": ["\ud800"], "lengths": [10]}, "segment 1 has no printable text"),
])
def test_out_of_range_numbers_and_unprintable_texts_are_refused(data, message):
    with pytest.raises(TimelineError, match=message):
        parse_timeline(data)


def test_texts_lose_control_and_zero_width_characters():
    timeline = parse_timeline({"text": ["  walk\x00 for\u200bward\ud83d\n", "wave\u200d\u2060 \ttwice\ufeff"],
                               "lengths": [10, 12]})
    assert timeline.segments == [("walk forward", 10), ("wave twice", 12)]


def test_a_bom_is_accepted_and_deep_nesting_or_huge_numbers_are_one_line_errors(tmp_path):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps({"text": ["walk"], "lengths": [30]}).encode())
    assert read_timeline(path) == [("walk", 30)]
    for name, body in (("deep", "[" * 200_000 + "]" * 200_000),
                       ("deep_object", '{"text": ' + "[" * 5000 + "]" * 5000 + ', "lengths": [1]}'),
                       ("digits", '{"text": ["walk"], "lengths": [' + "9" * 5000 + "]}"),
                       ("binary", "\x00\xff")):
        bad = tmp_path / f"{name}.json"
        bad.write_text(body, encoding="utf-8", errors="surrogateescape") if name != "binary" else bad.write_bytes(b"\xff\xfe\x00")
        with pytest.raises(TimelineError) as caught:
            read_timeline(bad)
        assert "\n" not in str(caught.value) and str(bad) in str(caught.value)


def _odd_values(rng):
    pool = [0, -1, 1, 48, 2**31 - 1, 2**31, 2**63, -(2**63), 10**30, 1.5, 48.0, float("inf"), float("-inf"),
            float("nan"), 1e308, True, False, None, "", " ", "walk", "\x00", "\ud800", "\udfff x", "\u200b",
            "a" * 2000, [], [1], [[1]], {}, {"a": 1}, "\U0001F600 jump", "\x1b[31mred"]
    return rng.choice(pool)


def _odd_timeline(rng):
    kind = rng.randrange(6)
    if kind == 0:
        return _odd_values(rng)
    n = rng.randrange(0, 4)
    data = {"text": [_odd_values(rng) if rng.random() < 0.5 else "walk" for _ in range(n)],
            "lengths": [_odd_values(rng) if rng.random() < 0.5 else 30 for _ in range(n + (kind == 1))]}
    if rng.random() < 0.5:
        data["start"] = [_odd_values(rng) if rng.random() < 0.5 else 0 for _ in range(n)]
    if rng.random() < 0.5:
        data["fps"] = _odd_values(rng)
    if kind == 2:
        data = {"text": data["text"], "lengths": data["lengths"][::-1], "extra": [[[[]]]]}
    return data


def test_fuzzed_timelines_parse_or_fail_with_a_timeline_error():
    import random
    rng = random.Random(10)
    accepted = 0
    for _ in range(600):
        data = _odd_timeline(rng)
        try:
            timeline = parse_timeline(data)
        except TimelineError as error:
            assert "\n" not in str(error)
            continue
        accepted += 1
        for text, length in timeline.segments:
            assert text == text.strip() and text and 1 <= length <= INT32_MAX
            assert not any(unicodedata.category(c) in {"Cc", "Cf", "Cs"} for c in text)
            text.encode("utf-8")
        assert timeline.fps is None or 1 <= timeline.fps <= 240
        for start, (_, length) in zip(timeline.starts or [], timeline.segments):
            assert 0 <= start and start + length <= INT32_MAX
    assert accepted > 20  # the generator also makes good files, so acceptance is exercised


def test_the_cli_reports_a_deeply_nested_file_in_one_line(tmp_path):
    import subprocess
    import sys
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    run = subprocess.run([sys.executable, "-m", "model_core", "compose", str(deep), "--out", str(tmp_path / "x.npz")],
                         capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode != 0 and "Traceback" not in run.stderr
    lines = [line for line in (run.stderr + run.stdout).splitlines() if line.strip()]
    assert len(lines) == 1 and f"{deep}: nested deeper than a timeline can be" in lines[0], lines
    assert not (tmp_path / "x.npz").exists()
