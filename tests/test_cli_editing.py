"""`python -m model_core compose --from OLD.npz [--regenerate I ...]` and `--continue-from`: the contract."""
import json

import numpy as np
import pytest

from model_factory import equipped_model, write_own_checkpoint
from model_core.cli import compose as cli

TEXTS = ["walk forward", "turn left", "jump in place"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    write_own_checkpoint(path, equipped_model(seed=0))
    return path


def _timeline(file, texts=TEXTS, lengths=(40, 32, 36), **extra):
    file.write_text(json.dumps({"text": list(texts), "lengths": list(lengths), **extra}))
    return file


@pytest.fixture(scope="module")
def old(tmp_path_factory, checkpoint):
    folder = tmp_path_factory.mktemp("old")
    out = folder / "old.npz"
    assert cli.main(["compose", str(_timeline(folder / "t.json")), "--out", str(out), "--checkpoint",
                     str(checkpoint), "--steps", "2", "--precision", "fp32"]) == 0
    return out


def _compose(tmp_path, checkpoint, *extra, timeline=None):
    out = tmp_path / "new.npz"
    timeline = timeline or _timeline(tmp_path / "t.json")
    code = cli.main(["compose", str(timeline), "--out", str(out), "--checkpoint", str(checkpoint),
                     "--steps", "2", "--precision", "fp32", *map(str, extra)])
    return code, out


def test_from_keeps_unchanged_strips_and_lists_them(tmp_path, checkpoint, old, capsys):
    timeline = _timeline(tmp_path / "t.json", texts=["walk forward", "kick", "jump in place"])
    code, out = _compose(tmp_path, checkpoint, "--from", old, timeline=timeline)
    assert code == 0
    assert "kept strips: 0 2; regenerated strips: 1" in capsys.readouterr().out
    with np.load(old) as before, np.load(out) as after:
        np.testing.assert_array_equal(after["features"][:25], before["features"][:25])
        np.testing.assert_array_equal(after["features"][-20:], before["features"][-20:])
        assert list(after["texts"]) == ["walk forward", "kick", "jump in place"]


def test_regenerate_also_redoes_unchanged_strips(tmp_path, checkpoint, old, capsys):
    code, _ = _compose(tmp_path, checkpoint, "--from", old, "--regenerate", 0, 2)
    assert code == 0
    assert "kept strips: 1; regenerated strips: 0 2" in capsys.readouterr().out


def test_appended_strips_are_generated_after_the_old_ones(tmp_path, checkpoint, old, capsys):
    timeline = _timeline(tmp_path / "t.json", texts=TEXTS + ["run"], lengths=(40, 32, 36, 40))
    code, out = _compose(tmp_path, checkpoint, "--from", old, timeline=timeline)
    assert code == 0 and "regenerated strips: 3" in capsys.readouterr().out
    with np.load(old) as before, np.load(out) as after:
        np.testing.assert_array_equal(after["features"][:93], before["features"][:93])


def test_continue_from_starts_after_the_old_motion(tmp_path, checkpoint, old):
    timeline = _timeline(tmp_path / "t.json", texts=["run"], lengths=(40,))
    code, out = _compose(tmp_path, checkpoint, "--continue-from", old, timeline=timeline)
    assert code == 0
    with np.load(old) as before, np.load(out) as after:
        assert list(after["lengths"]) == [40, 32, 36, 40]
        np.testing.assert_array_equal(after["features"][:108], before["features"])


def test_a_timeline_path_is_read_and_followed(tmp_path, checkpoint):
    path = [[0, 0], [1.5, 0], [1.5, 1.0]]
    timeline = _timeline(tmp_path / "t.json", path=[None, path, None])
    code, out = _compose(tmp_path, checkpoint, timeline=timeline)
    assert code == 0
    with np.load(out) as data:
        root = data["translation"][39:72, :2] - data["translation"][39, :2]
        assert json.loads(str(data["paths"]))[1] == [[0.0, 0.0], [1.5, 0.0], [1.5, 1.0]]
    np.testing.assert_allclose(root[-1], [1.5, 1.0], atol=1e-3)


@pytest.mark.parametrize("extra, message", [
    (["--regenerate", "3"], "--regenerate 3: out of range, the timeline has 3 strips"),
    (["--regenerate", "-1"], "out of range"),
])
def test_index_errors_write_nothing(tmp_path, checkpoint, old, capsys, extra, message):
    code, out = _compose(tmp_path, checkpoint, "--from", old, *extra)
    assert code == 2 and message in capsys.readouterr().err and not out.exists()


def test_regenerate_without_from_is_refused(tmp_path, checkpoint, capsys):
    code, out = _compose(tmp_path, checkpoint, "--regenerate", "1")
    assert code == 2 and "--regenerate needs --from" in capsys.readouterr().err and not out.exists()


def test_old_from_another_model_is_refused(tmp_path, checkpoint, old, capsys):
    other = tmp_path / "other.pt"
    write_own_checkpoint(other, equipped_model(seed=7))
    code, out = _compose(tmp_path, other, "--from", old, "--regenerate", "1")
    assert code == 2 and "another model" in capsys.readouterr().err and not out.exists()


def test_old_at_another_fps_is_refused(tmp_path, checkpoint, old, capsys):
    with np.load(old) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["fps"] = np.float64(20.0)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    code, out = _compose(tmp_path, checkpoint, "--from", bad)
    assert code == 2 and "20 fps" in capsys.readouterr().err and not out.exists()


def test_old_without_features_is_refused(tmp_path, checkpoint, old, capsys):
    with np.load(old) as data:
        arrays = {k: data[k] for k in data.files if k != "features"}
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    code, out = _compose(tmp_path, checkpoint, "--from", bad)
    assert code == 2 and "features" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("path, message", [
    ([[0, 0]], "at least 2"), ([[0, 0], [1, "x"]], "two numbers"), ([[0, 0], [1, 1e999]], "not finite")])
def test_bad_paths_are_refused_before_anything_loads(tmp_path, checkpoint, capsys, path, message):
    timeline = tmp_path / "t.json"
    timeline.write_text(json.dumps({"text": TEXTS, "lengths": [40, 32, 36], "path": [None, path, None]})
                        .replace("Infinity", "1e999"))
    code, out = _compose(tmp_path, checkpoint, timeline=timeline)
    err = capsys.readouterr().err
    assert code == 2 and message in err and "segment 2 path" in err and not out.exists()
