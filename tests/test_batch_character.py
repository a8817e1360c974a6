"""The batch command's --target-rig, --foot-lock and --export, run by the installed extension in-process."""
import importlib
import json

import pytest

from flowmdm_blender import batch, batch_character

pytestmark = pytest.mark.blender


def _timeline(path):
    path.write_text(json.dumps({"text": ["walk forward"], "lengths": [40]}))
    return path


def _rig_file(tmp_path):
    import bpy
    from rig_factory import build_rig, mixamo_names, smpl_like_heads
    rig = build_rig(bpy.context.scene, mixamo_names(), smpl_like_heads(1.2, a_pose_degrees=30.0), name="Hero")
    path = tmp_path / "hero.blend"
    bpy.data.libraries.write(str(path), {rig})
    bpy.ops.wm.read_homefile(use_empty=True)
    return path


def test_target_rig_foot_lock_and_export(tmp_path, tiny_checkpoint_path, flowmdm_extension, capsys):
    import bpy
    rig = _rig_file(tmp_path)
    installed = importlib.import_module("bl_ext.user_default.flowmdm.flowmdm_blender.batch")
    out, exported = tmp_path / "walk.blend", tmp_path / "walk.fbx"
    try:
        assert installed.main([str(_timeline(tmp_path / "walk.json")), "--out", str(out), "--checkpoint",
                               tiny_checkpoint_path, "--steps", "2", "--target-rig", f"{rig}:Hero", "--foot-lock",
                               "--export", str(exported)]) == 0
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    printed = capsys.readouterr().out
    assert "retargeted onto Hero as 'FlowMDM take 1 · seed 42 → Hero'" in printed
    assert printed.count("foot lock ") == 2 and "skating " in printed
    assert f"exported {exported}" in printed and exported.stat().st_size > 1000
    bpy.ops.wm.open_mainfile(filepath=str(out))
    try:
        hero = bpy.context.scene.objects["Hero"]
        assert hero.animation_data.action["flowmdm_retargeted_from"] == "FlowMDM take 1 · seed 42"
        assert "flowmdm_foot_lock" in hero.animation_data.action
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)


def test_bad_character_options_are_one_line_errors(tmp_path, capsys):
    timeline = _timeline(tmp_path / "walk.json")
    assert batch.main([str(timeline), "--out", str(tmp_path / "a.blend"), "--export", str(tmp_path / "a.obj")]) == 2
    assert "end the file name in .fbx, .bvh or .glb" in capsys.readouterr().err
    assert batch.main([str(timeline), "--out", str(tmp_path / "a.blend"), "--target-rig", str(tmp_path / "no.blend")]) == 2
    assert "expected an existing RIG.blend[:OBJECT]" in capsys.readouterr().err
    assert batch_character.parse_rig(r"C:\rigs\hero.blend:Hero") == (batch_character.Path(r"C:\rigs\hero.blend"), "Hero")
    assert batch_character.parse_rig("/rigs/hero.blend") == (batch_character.Path("/rigs/hero.blend"), None)


def test_a_rig_file_without_that_armature_is_refused(tmp_path, flowmdm_extension):
    import bpy
    rig = _rig_file(tmp_path)
    with pytest.raises(ValueError, match=r"no armature 'Villain' \(armatures: Hero\)"):
        batch_character.append_rig(rig, "Villain", bpy.context.scene)
    assert not bpy.data.objects  # nothing appended is left behind
