"""The headless batch command: planning (pure) and end to end in a subprocess with a tiny model."""
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flowmdm_blender import batch

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[1]


def args(*argv):
    return batch.build_parser().parse_args([str(a) for a in argv])


def write_timeline(path, texts=("walk forward", "jump in place"), lengths=(40, 35)):
    path.write_text(json.dumps({"text": list(texts), "lengths": list(lengths)}))
    return path


def test_folder_mode_maps_each_timeline_to_outputs_and_shards_split_it(tmp_path):
    for name in "abcde":
        write_timeline(tmp_path / f"{name}.json")
    jobs, skipped = batch.plan_jobs(args(tmp_path, "--out", tmp_path / "out", "--render", tmp_path / "png", "--shard", "2/2"))
    assert [j.timeline.name for j in jobs] == ["b.json", "d.json"] and skipped == []
    assert jobs[0].blend == tmp_path / "out" / "b.blend" and jobs[0].render == tmp_path / "png" / "b.png"
    all_shards = [j.timeline.name for i in (1, 2, 3) for j in batch.plan_jobs(args(tmp_path, "--out", tmp_path / "o", "--shard", f"{i}/3"))[0]]
    assert sorted(all_shards) == [f"{n}.json" for n in "abcde"]


def test_existing_outputs_are_never_replaced_without_overwrite(tmp_path, capsys):
    timeline = write_timeline(tmp_path / "t.json")
    existing = tmp_path / "scene.blend"
    existing.write_bytes(b"keep me")
    assert batch.main([str(timeline), "--out", str(existing)]) == 2
    assert "scene.blend exists; pass --overwrite to replace it" in capsys.readouterr().err
    assert existing.read_bytes() == b"keep me"
    jobs, _ = batch.plan_jobs(args(timeline, "--out", existing, "--overwrite"))
    assert [j.blend for j in jobs] == [existing]

    folder = tmp_path / "many"
    folder.mkdir()
    write_timeline(folder / "a.json"), write_timeline(folder / "b.json")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "a.blend").write_bytes(b"done")
    jobs, skipped = batch.plan_jobs(args(folder, "--out", tmp_path / "out"))
    assert [j.timeline.name for j in jobs] == ["b.json"] and [j.timeline.name for j in skipped] == ["a.json"]


@pytest.mark.parametrize("argv, message", [
    (["missing.json", "--out", "x.blend"], "timeline not found"),
    (["{t}", "--out", "x.txt"], "expected a .blend file path"),
    (["{t}", "--out", "x.blend", "--shard", "1/2"], "splits a folder"),
    (["{d}", "--out", "o", "--shard", "3/2"], "between 1 and n"),
    (["{d}", "--out", "o", "--shard", "two"], "expected i/n"),
    (["{t}", "--out", "x.blend", "--steps", "0"], "at least 1"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, argv, message):
    timeline = write_timeline(tmp_path / "t.json")
    argv = [a.format(t=timeline, d=tmp_path) for a in argv]
    assert batch.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err


def run_batch(*argv):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop("BLENDER_USER_RESOURCES")  # the command makes its own temporary user folder
    return subprocess.run([sys.executable, "-m", "flowmdm_blender.batch", *map(str, argv)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def test_batch_writes_a_blend_that_reopens_animated(tmp_path, tiny_checkpoint_path, flowmdm_extension):
    import bpy

    timeline = write_timeline(tmp_path / "walk.json")
    out = tmp_path / "scenes" / "walk.blend"
    result = run_batch(timeline, "--out", out, "--checkpoint", tiny_checkpoint_path, "--steps", 2, "--seed", 7)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2/2" in result.stderr  # the tqdm bar reached the last step
    assert f"wrote {out} (FlowMDM take 1 · seed 7, frames 1–75)" in result.stdout
    assert sorted(p.name for p in out.parent.iterdir()) == ["walk.blend"]

    bpy.ops.wm.open_mainfile(filepath=str(out))
    try:
        scene = bpy.context.scene
        assert scene.render.fps == 30 and (scene.frame_start, scene.frame_end) == (1, 75)
        assert [(s.text, s.start, s.duration) for s in scene.flowmdm_strips] == [("walk forward", 1, 40), ("jump in place", 41, 35)]
        armature = next(ob for ob in scene.objects if ob.type == 'ARMATURE')
        assert armature.animation_data.action.name == "FlowMDM take 1 · seed 7"
        pelvis = armature.pose.bones["pelvis"]
        poses = set()
        for frame in (1, 20, 40, 60, 75):
            scene.frame_set(frame)
            poses.add(tuple(round(v, 6) for v in (*pelvis.location, *pelvis.rotation_quaternion)))
        assert len(poses) == 5
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)

    again = run_batch(timeline, "--out", out, "--checkpoint", tiny_checkpoint_path, "--steps", 2)
    assert again.returncode == 2 and "exists; pass --overwrite" in again.stderr


def test_inside_blender_the_installed_extension_runs_the_batch_directly(tmp_path, tiny_checkpoint_path, flowmdm_extension):
    """What `blender -b --python-expr "...flowmdm_blender import batch; batch.main(argv)"` does."""
    import bpy

    installed = importlib.import_module("bl_ext.user_default.flowmdm.flowmdm_blender.batch")
    folder = tmp_path / "timelines"
    folder.mkdir()
    write_timeline(folder / "a.json", ("wave the right hand",), (45,))
    write_timeline(folder / "b.json")
    try:
        assert installed.main([str(folder), "--out", str(tmp_path / "out"), "--checkpoint", tiny_checkpoint_path,
                               "--steps", "2", "--fps", "24"]) == 0
        scene = bpy.context.scene
        assert scene.render.fps == 24 and (scene.frame_start, scene.frame_end) == (1, 60)  # b: 75 model frames at 30 fps
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.blend", "b.blend"]


def test_top_level_main_in_a_process_that_already_has_bpy(tmp_path, tiny_checkpoint_path, flowmdm_extension):
    """`batch.main` imported as the top-level package reuses this session's enabled extension."""
    import bpy

    out = tmp_path / "walk.blend"
    try:
        assert batch.main([str(write_timeline(tmp_path / "walk.json")), "--out", str(out),
                           "--checkpoint", tiny_checkpoint_path, "--steps", "2"]) == 0
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    assert out.is_file() and "bl_ext.user_default.flowmdm" in bpy.context.preferences.addons
