import math

import numpy as np
import pytest
import torch

from model_factory import tiny_model, write_own_checkpoint
from model_core.evaluation import demo as evaluate_demo
from model_core.motion.codecs import BabelCodec
from model_core.corpus.actions import ACTIONS
from model_core.corpus.generate import generate_clip
from model_core.evaluation.features import FEATURE_NAMES, NearestNeighbourClassifier, motion_features
from model_core.evaluation.reference import labelled_clips
from model_core.evaluation.scenarios import HELD_OUT_CLIP_SEED, LIBRARY_SEED, held_out_compositions
from model_core.evaluation.transitions import smoothness, transition_windows
from model_core.motion.metrics import jerk_curve
from model_core.text.learned import LearnedTextConfig, LearnedTextEncoder
from model_core.loaded_model import LoadedModel


def test_classifier_recognises_held_out_real_clips():
    library, labels = labelled_clips(LIBRARY_SEED, per_action=8)
    held_out, truth = labelled_clips(HELD_OUT_CLIP_SEED, per_action=2)
    assert library.shape == (8 * len(ACTIONS), len(FEATURE_NAMES)) and np.isfinite(library).all()
    assert NearestNeighbourClassifier(library, labels, k=5).accuracy(held_out, truth) >= 0.9


def test_features_ignore_heading_and_start_position():
    joints = generate_clip("walk forward", np.random.default_rng(3), duration=2.0).joints.numpy().astype(np.float64)
    angle = 1.1
    turn = np.array([[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1]])
    moved = joints @ turn.T + np.array([4.0, -2.5, 0.0])
    assert np.allclose(motion_features(joints, 30), motion_features(moved, 30), atol=1e-6)
    # but walking the other way round (time reversed) reads as a different motion
    assert not np.allclose(motion_features(joints, 30), motion_features(joints[::-1], 30), atol=1e-2)


def test_jerk_windows_are_centred_at_the_boundaries():
    T, boundary, elsewhere = 120, 50, 100
    rng = np.random.default_rng(0)
    joints = np.repeat(rng.normal(size=(1, 22, 3)), T, axis=0)       # a still pose
    jump = np.array([0.2, -0.1, 0.3])
    joints[boundary:, 5] += jump                                      # one joint jumps at the boundary
    joints[elsewhere:, 7] += 10 * jump                                # a bigger jump away from any boundary
    windows = transition_windows(joints, [boundary, 3, T - 5])         # the last two do not fit: skipped
    assert windows.shape == (1, 30, 22, 3) and np.array_equal(windows[0], joints[boundary - 15: boundary + 15])
    curve = np.asarray(jerk_curve(windows))
    # the third difference of a step is (1, -2, 1) x jump over the three values straddling it,
    # i.e. curve indices 12..14 of the window that starts 15 frames before the boundary
    l1 = np.abs(jump).sum()
    assert np.allclose(curve[12:15], [l1, 2 * l1, l1]) and np.allclose(np.delete(curve, [12, 13, 14]), 0)
    peak, area = smoothness(windows, reference=0.01)
    # AUJ: the three values above J_GT give (l1 + 2 l1 + l1) - 3 J_GT, the 24 zeros 24 J_GT
    assert peak == pytest.approx(2 * l1) and area == pytest.approx(4 * l1 - 3 * 0.01 + 24 * 0.01)


def test_held_out_compositions_are_reproducible_and_well_formed():
    compositions = held_out_compositions(6, seed=5)
    assert [c.texts for c in compositions] == [c.texts for c in held_out_compositions(6, seed=5)]
    assert [c.lengths for c in compositions] != [c.lengths for c in held_out_compositions(6, seed=6)]
    for c in compositions:
        assert 6 <= len(c.actions) <= 10 and len(c.texts) == len(c.lengths) == len(c.actions)
        assert all(a != b for a, b in zip(c.actions, c.actions[1:]))
        assert all(t in ACTIONS[a].phrasings for a, t in zip(c.actions, c.texts))
        for action, frames in zip(c.actions, c.lengths):
            assert max(45, math.ceil(ACTIONS[action].min_seconds * 30)) <= frames <= max(90, math.ceil(ACTIONS[action].min_seconds * 30))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    model = tiny_model(seed=0, dataset="procedural")
    torch.manual_seed(0)
    model = LoadedModel(model, LearnedTextEncoder(LearnedTextConfig(buckets=256, dim=32, layers=1, heads=2, ff_size=64)).eval(), BabelCodec.bundled())
    return write_own_checkpoint(tmp_path_factory.mktemp("evaluation") / "tiny.pt", model)


def test_evaluate_demo_runs_end_to_end_on_a_tiny_model(tiny_checkpoint, tmp_path, capsys):
    report = tmp_path / "report.md"
    assert evaluate_demo.main(["--checkpoint", str(tiny_checkpoint), "--quick", "--compositions", "1",
                               "--steps", "4", "--library-clips", "5", "--precision", "fp32",
                               "--markdown", str(report)]) == 0
    printed = capsys.readouterr().out
    assert printed.strip() == report.read_text().strip()
    rows = {line.split("|")[2].strip(): line.split("|") for line in printed.splitlines() if line.startswith("| 4 |")}
    assert set(rows) == {"BPE (0.125)", "absolute only", "relative only"}
    for cells in rows.values():
        correct, total = cells[3].split("(")[1].rstrip(") ").split("/")
        assert 0 <= int(correct) <= int(total) and 6 <= int(total) <= 10
        assert all(math.isfinite(float(cells[i])) for i in (4, 5, 6))
    # the three samplings start from the same noise but denoise differently
    assert rows["absolute only"][4:6] != rows["relative only"][4:6]
    assert "real corpus (held-out)" in printed and "J_GT = " in printed


def test_evaluate_demo_names_a_missing_checkpoint(tmp_path):
    with pytest.raises(SystemExit, match="checkpoint not found"):
        evaluate_demo.main(["--checkpoint", str(tmp_path / "absent.pt"), "--quick"])


def test_evaluate_demo_scores_paraphrases_and_the_action_names(tiny_checkpoint, tmp_path, capsys):
    phrases = tmp_path / "few.json"
    phrases.write_text('{"paraphrases": {"run": ["go for a quick run", "sprinting"], "squat": ["crouch low"]}}')
    report = tmp_path / "language.md"
    assert evaluate_demo.main(["--checkpoint", str(tiny_checkpoint), "--quick", "--steps", "2", "--library-clips",
                               "5", "--precision", "fp32", "--paraphrases", str(phrases),
                               "--markdown", str(report)]) == 0
    printed = capsys.readouterr().out
    assert printed.strip() == report.read_text().strip()
    assert "- held-out paraphrases (few.json): " in printed and "/3)" in printed
    assert "- the corpus' own action names: " in printed and "/15)" in printed
    names = [line.split("|")[1].strip() for line in printed.splitlines()
             if line.startswith("| ") and line.split("|")[1].strip() in ACTIONS and line.count("|") == 4
             and line.split("|")[3].strip() in ("ok", "miss")]
    assert names == list(ACTIONS)  # one row per action name, in the corpus order
    assert "| run | " in printed and "| squat | " in printed  # per-action rows of the paraphrases


def test_evaluate_demo_names_a_missing_paraphrase_file(tiny_checkpoint, tmp_path):
    with pytest.raises(SystemExit, match="paraphrase set not found"):
        evaluate_demo.main(["--checkpoint", str(tiny_checkpoint), "--quick", "--steps", "2",
                            "--paraphrases", str(tmp_path / "absent.json")])


def test_bpe_study_records_each_segment_in_its_situations(tiny_checkpoint, capsys):
    assert evaluate_demo.main(["--checkpoint", str(tiny_checkpoint), "--quick", "--compositions", "1",
                               "--steps", "2", "--library-clips", "5", "--precision", "fp32", "--bpe-study"]) == 0
    printed = capsys.readouterr().out
    segments = len(held_out_compositions(1)[0].actions)
    rows = {line.split("|")[1].strip(): line.split("|") for line in printed.splitlines() if line.startswith("| ")}
    assert int(rows["all segments"][2]) == segments
    assert int(rows["at an end (one neighbour)"][2]) == 2 and int(rows["inside (two neighbours)"][2]) == segments - 2
    by_length = sum(int(rows[r][2]) for r in ("short (< 2 s)", "medium (2-2.5 s)", "long (>= 2.5 s)") if r in rows)
    assert by_length == segments
    assert {"BPE (0.125)", "relative only"} <= set(rows) and "absolute only" not in rows  # the shared-miss table


def test_bpe_study_situations_name_mirror_twins_and_gaits():
    from model_core.evaluation.bpe_study import SegmentRecord, situations

    turning = SegmentRecord("BPE", 0, 1, "turn left", "turn right", 50, ("turn right", "squat"))
    rows = situations(turning, 30.0)
    assert "a neighbour is its mirror twin" in rows and "gait beside another gait" in rows and "short (< 2 s)" in rows
    assert turning.pulled and not turning.correct
    waving = SegmentRecord("BPE", 0, 0, "wave left hand", "wave left hand", 80, ("run",))
    assert situations(waving, 30.0) == ["all segments", "long (>= 2.5 s)", "at an end (one neighbour)",
                                        "in-place action"]
    assert not waving.pulled
