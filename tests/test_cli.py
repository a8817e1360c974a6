import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model_factory import equipped_model, write_own_checkpoint
from model_core.cli import compose as cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    write_own_checkpoint(path, equipped_model(seed=0))
    return path


def _timeline(folder, lengths=(40, 32), **extra):
    path = folder / "timeline.json"
    path.write_text(json.dumps({"text": ["walk forward", "turn left"], "lengths": list(lengths), **extra}))
    return path


def _run(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "model_core", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_compose_end_to_end_in_a_subprocess(tmp_path, checkpoint):
    out = tmp_path / "sub" / "motion.npz"
    result = _run("compose", _timeline(tmp_path), "--out", out, "--checkpoint", checkpoint,
                  "--steps", 3, "--seed", 5, "--precision", "fp32")
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stdout and "72 frames" in result.stdout
    assert "3/3" in result.stderr  # the tqdm bar reached the last step
    with np.load(out) as data:
        assert data["joints"].shape == (72, 22, 3) and data["rotations"].shape == (72, 22, 3, 3)
        assert data["translation"].shape == (72, 3)
        assert list(data["lengths"]) == [40, 32] and list(data["texts"]) == ["walk forward", "turn left"]
        assert float(data["fps"]) == 30.0 and np.isfinite(data["joints"]).all()


def test_errors_are_one_line_with_exit_code_2_in_a_subprocess(tmp_path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    result = _run("compose", _timeline(tmp_path), "--out", tmp_path / "m.npz", "--checkpoint", broken)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")


def test_same_seed_gives_the_same_file_and_fps_is_converted(tmp_path, checkpoint, capsys):
    outs = []
    for name, timeline in (("a", _timeline(tmp_path)), ("b", _timeline(tmp_path))):
        outs.append(tmp_path / f"{name}.npz")
        assert cli.main(["compose", str(timeline), "--out", str(outs[-1]), "--checkpoint", str(checkpoint),
                         "--steps", "2", "--seed", "9"]) == 0
    with np.load(outs[0]) as a, np.load(outs[1]) as b:
        assert np.array_equal(a["joints"], b["joints"])

    at_60fps = _timeline(tmp_path, lengths=(80, 64), fps=60)
    assert cli.main(["compose", str(at_60fps), "--out", str(tmp_path / "c.npz"), "--checkpoint",
                     str(checkpoint), "--steps", "1"]) == 0
    assert "converted to the model's 30 fps" in capsys.readouterr().err
    with np.load(tmp_path / "c.npz") as data:
        assert list(data["lengths"]) == [40, 32]


@pytest.mark.parametrize("args, message", [
    (["--steps", "0"], "steps must be a whole number from 1 to"),
    (["--device", "gpu7"], "unknown device 'gpu7'"),
])
def test_bad_options_print_one_clear_line(tmp_path, checkpoint, capsys, args, message):
    code = cli.main(["compose", str(_timeline(tmp_path)), "--out", str(tmp_path / "m.npz"),
                     "--checkpoint", str(checkpoint), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err


def test_bad_timeline_and_missing_demo_model(tmp_path, capsys, monkeypatch):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"text": ["walk", "run"], "lengths": [40]}))
    assert cli.main(["compose", str(bad), "--out", str(tmp_path / "m.npz")]) == 2
    assert "'text' has 2 entries but 'lengths' has 1" in capsys.readouterr().err

    monkeypatch.setattr(cli, "DEMO_CHECKPOINT", tmp_path / "absent" / "demo_model.pt")
    assert cli.main(["compose", str(_timeline(tmp_path)), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err
    assert "bundled demo model is missing" in err and "--checkpoint PATH" in err


# ---- output safety ----------------------------------------------------------------------------------------
def _compose(timeline, out, checkpoint, *extra):
    return cli.main(["compose", str(timeline), "--out", str(out), "--checkpoint", str(checkpoint),
                     "--steps", "1", *map(str, extra)])


def test_existing_out_is_refused_without_overwrite_and_replaced_with_it(tmp_path, checkpoint, capsys):
    out = tmp_path / "motion.npz"
    out.write_bytes(b"the user's file")
    assert _compose(_timeline(tmp_path), out, checkpoint) == 2
    err = capsys.readouterr().err
    assert f"{out} exists; pass --overwrite to replace it" in err and len(err.strip().splitlines()) == 1
    assert out.read_bytes() == b"the user's file"
    assert _compose(_timeline(tmp_path), out, checkpoint, "--overwrite") == 0
    with np.load(out) as data:
        assert data["joints"].shape == (72, 22, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motion.npz", "timeline.json"]  # no temporary left


def test_out_never_writes_through_a_symlink(tmp_path, checkpoint, capsys):
    target = tmp_path / "elsewhere.npz"
    target.write_bytes(b"precious")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    dangling = tmp_path / "dangling.npz"
    dangling.symlink_to(tmp_path / "nothing-here.npz")
    for path in (link, dangling):
        assert _compose(_timeline(tmp_path), path, checkpoint, "--overwrite") == 2
        assert "is a symbolic link" in capsys.readouterr().err
    assert target.read_bytes() == b"precious" and not (tmp_path / "nothing-here.npz").exists()
    assert link.is_symlink() and dangling.is_symlink()


def test_out_may_not_be_the_timeline_or_the_checkpoint(tmp_path, checkpoint, capsys):
    timeline = _timeline(tmp_path)
    kept = timeline.read_bytes()
    assert _compose(timeline, timeline, checkpoint, "--overwrite") == 2
    assert "is also an input of this command" in capsys.readouterr().err
    assert timeline.read_bytes() == kept
    copy = tmp_path / "model.pt"
    copy.write_bytes(checkpoint.read_bytes())
    assert _compose(timeline, copy, copy, "--overwrite") == 2
    assert "is also an input of this command" in capsys.readouterr().err
    assert copy.read_bytes() == checkpoint.read_bytes()
    # the same file reached through another spelling of the path
    assert _compose(timeline, tmp_path / "." / "timeline.json", checkpoint, "--overwrite") == 2
    assert timeline.read_bytes() == kept


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, checkpoint, monkeypatch):
    from model_core.composition import Motion

    out = tmp_path / "motion.npz"
    out.write_bytes(b"old result")

    def half_written(self, path):
        Path(path).write_bytes(b"half")
        raise OSError("disk full")
    monkeypatch.setattr(Motion, "save_npz", half_written)
    assert _compose(_timeline(tmp_path), out, checkpoint, "--overwrite") == 2
    assert out.read_bytes() == b"old result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motion.npz", "timeline.json"]


def test_publish_without_overwrite_never_replaces_a_file_that_appeared_meanwhile(tmp_path):
    from model_core.cli.safe_output import OutputError, atomic_output

    out = tmp_path / "race.npz"
    with pytest.raises(OutputError, match="appeared while it was being written"):
        with atomic_output(out, overwrite=False) as temporary:
            temporary.write_bytes(b"mine")
            out.write_bytes(b"the other process's")
    assert out.read_bytes() == b"the other process's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["race.npz"]


def test_stale_temporaries_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    from model_core.cli.safe_output import TEMP_TAG, remove_stale_temporaries

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".scene{TEMP_TAG}{int(dead.stdout)}.blend"
    live = tmp_path / f".scene{TEMP_TAG}{os.getpid()}.blend"
    user = tmp_path / ".scene.blend"
    for path in (stale, live, user):
        path.write_bytes(b"x")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, user.name])


def test_from_may_not_be_overwritten_by_its_own_result(tmp_path, checkpoint, capsys):
    first = tmp_path / "first.npz"
    assert _compose(_timeline(tmp_path), first, checkpoint) == 0
    kept = first.read_bytes()
    assert _compose(_timeline(tmp_path), first, checkpoint, "--from", first, "--overwrite") == 2
    assert "is also an input of this command (" in capsys.readouterr().err
    assert first.read_bytes() == kept
