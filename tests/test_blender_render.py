"""Headless renders of an applied motion show the jerk-coloured trajectories."""
import bpy
import numpy as np
import pytest

from flowmdm_blender import apply, render
from motion_factory import synthetic_motion

pytestmark = pytest.mark.blender


@pytest.fixture(autouse=True)
def scene(scene_30fps):
    return scene_30fps


def _pixels(path):
    image = bpy.data.images.load(str(path))
    try:
        width, height = image.size
        rgba = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(rgba)
        return rgba.reshape(height, width, 4)
    finally:
        bpy.data.images.remove(image)


def _hue_fractions(rgb):
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return {"blue": np.mean((b > r + 0.15) & (b > g + 0.1)),
            "green": np.mean((g > r + 0.15) & (g > b + 0.15)),
            "purple": np.mean((r > g + 0.15) & (b > g + 0.15))}


def test_engine_ids_follow_the_blender_version():
    assert render.engine_id("workbench") == "BLENDER_WORKBENCH"
    assert render.engine_id("EEVEE") == ("BLENDER_EEVEE" if bpy.app.version >= (5, 0, 0) else "BLENDER_EEVEE_NEXT")
    assert render.engine_id("BLENDER_EEVEE_NEXT") == render.engine_id("EEVEE")
    with pytest.raises(ValueError, match="Unknown render engine"):
        render.engine_id("POVRAY")


def test_workbench_preview_is_not_blank_and_shows_the_trajectory_hues(scene, tmp_path):
    apply.apply_motion(scene, synthetic_motion(frames=90, seed=21), seed=0, frame_start=1)
    path = render.render_preview(scene, tmp_path / "preview.png", resolution=(320, 180))
    rgb = _pixels(path)[..., :3]
    assert rgb.shape == (180, 320, 3)
    assert rgb.std() > 0.02
    fractions = _hue_fractions(rgb)
    assert all(f > 0.001 for f in fractions.values()), fractions
    assert scene.camera is not None and scene.camera.name == render.CAMERA_NAME


def _png_text_chunks(path) -> dict[str, str]:
    data, chunks, at = path.read_bytes(), {}, 8
    while at < len(data):
        size, kind = int.from_bytes(data[at:at + 4], "big"), data[at + 4:at + 8]
        if kind == b"tEXt":
            key, _, value = data[at + 8:at + 8 + size].partition(b"\0")
            chunks[key.decode()] = value.decode()
        at += 12 + size
    return chunks


def test_preview_metadata_leaves_out_the_blend_files_path(scene, tmp_path):
    apply.apply_motion(scene, synthetic_motion(frames=30), seed=0)
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    assert scene.render.use_stamp_filename  # Blender's default: it would write the path
    chunks = _png_text_chunks(render.render_preview(scene, tmp_path / "preview.png", resolution=(64, 36)))
    assert "Frame" in chunks  # the other metadata is still written
    assert not any(str(tmp_path) in value for value in chunks.values()), chunks
    assert bpy.context.scene.render.use_stamp_filename  # the user's setting is restored


def test_a_users_camera_is_kept(scene, tmp_path):
    apply.apply_motion(scene, synthetic_motion(frames=30), seed=0)
    camera = bpy.data.objects.new("Mine", bpy.data.cameras.new("Mine"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    render.prepare(scene, "WORKBENCH", (64, 36))
    assert scene.camera == camera and render.CAMERA_NAME not in bpy.data.objects


def test_animation_writes_a_video_or_frames(scene, tmp_path):
    apply.apply_motion(scene, synthetic_motion(frames=8), seed=0, frame_start=1)
    out = render.render_animation(scene, tmp_path / "anim.mp4", resolution=(64, 36))
    if render.ffmpeg_available():
        assert out.suffix == ".mp4" and out.stat().st_size > 0
    else:
        assert len(list(out.glob("*.png"))) == 8


def test_cycles_shows_the_colours_through_the_material(scene, tmp_path):
    apply.apply_motion(scene, synthetic_motion(frames=60, seed=22, spin=False), seed=0, frame_start=1)
    scene.cycles.samples = 4
    rgb = _pixels(render.render_preview(scene, tmp_path / "cycles.png", engine="CYCLES", resolution=(160, 90)))[..., :3]
    fractions = _hue_fractions(rgb)
    assert all(f > 0.001 for f in fractions.values()), fractions


def test_without_ffmpeg_the_animation_falls_back_to_png_frames(scene, tmp_path, monkeypatch):
    apply.apply_motion(scene, synthetic_motion(frames=5), seed=0, frame_start=1)
    monkeypatch.setattr(render, "ffmpeg_available", lambda: False)
    with pytest.warns(RuntimeWarning, match="no FFmpeg"):
        out = render.render_animation(scene, tmp_path / "anim.mp4", resolution=(64, 36))
    assert out == tmp_path / "anim_frames"
    assert sorted(p.name for p in out.glob("*.png")) == [f"{i:04d}.png" for i in range(1, 6)]


def test_the_camera_looks_at_the_characters_front(scene):
    motion = synthetic_motion(frames=20, spin=False)
    apply.apply_motion(scene, motion, seed=0, frame_start=1)
    camera = render.ensure_camera(scene, (320, 180))
    joints = motion.joints
    forward = np.cross(joints[:, 1] - joints[:, 2], [0.0, 0.0, 1.0]).mean(0)
    to_camera = np.array(camera.location) - joints[:, 0].mean(0)
    assert np.dot(to_camera[:2], forward[:2]) > 0.7 * np.linalg.norm(to_camera[:2]) * np.linalg.norm(forward[:2])
    assert to_camera[2] > 0


# ---- contact sheet --------------------------------------------------------------------------------------
def _render_state(scene):
    r = scene.render
    return (r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.filepath, r.use_file_extension,
            r.use_stamp, r.use_stamp_note, r.stamp_note_text, r.stamp_font_size, tuple(r.stamp_foreground),
            r.use_stamp_date, r.use_stamp_frame, r.image_settings.file_format, r.image_settings.color_mode,
            scene.display.shading.color_type, scene.display.shading.light, scene.view_settings.view_transform,
            scene.camera, scene.world, scene.frame_current,
            len(bpy.data.objects), len(bpy.data.cameras), len(bpy.data.lights), len(bpy.data.worlds),
            len(bpy.data.images), tuple(ob.hide_render for ob in scene.objects))


def test_contact_sheet_tiles_follow_the_body_are_labelled_and_the_scene_is_left_as_it_was(scene, tmp_path):
    from flowmdm_blender import contact_sheet
    from flowmdm_blender.strips import Strip

    motion = synthetic_motion(frames=90, seed=4)
    apply.apply_motion(scene, motion, seed=0, frame_start=1)
    strips = [Strip("walk forward", 1, 45), Strip("turn around and wave the right hand", 46, 45)]
    camera = bpy.data.objects.new("Mine", bpy.data.cameras.new("Mine"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.engine = "CYCLES"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 1234, 567, 50
    scene.render.filepath = "//renders/shot_"
    scene.render.stamp_note_text = "the user's note"
    scene.frame_set(17)
    before = _render_state(scene)
    tubes = contact_sheet._trajectory_tubes(scene)
    assert len(tubes) == 3 and not any(ob.hide_render for ob in tubes)  # root and hands, hidden only in tiles

    path = contact_sheet.render_contact_sheet(scene, tmp_path / "sheet.png", strips, per_strip=2, tile=(160, 160))
    assert _render_state(scene) == before  # every setting, the camera, the frame and the data blocks

    pixels = _pixels(path)[::-1]  # top row first
    assert pixels.shape == (160, 4 * 160, 4)  # 2 strips x 2 frames in one row of 4
    tiles = [pixels[:, i * 160:(i + 1) * 160, :3] for i in range(4)]
    labels = [tile[:16] for tile in tiles]  # Blender's stamp band at the top of each tile
    assert all((band > 0.9).any() for band in labels)  # white label text
    assert not np.array_equal(labels[0], labels[2])  # each tile its own label
    for tile in tiles:
        body = tile[20:]
        background = np.median(body.reshape(-1, 3), axis=0)
        rows = np.flatnonzero((np.abs(body - background).sum(-1) > 0.1).any(1))
        assert rows.size and rows[-1] - rows[0] > 0.5 * body.shape[0]  # the figure spans most of the tile
    assert [t[2] for t in contact_sheet.sheet_frames(strips, 2)] == [12, 34, 57, 79]
    assert contact_sheet.label(2, "turn around and wave the right hand", 79) == \
        "2. turn around and wave the right hand · frame 79"
    with pytest.raises(ValueError, match="1 or 2"):
        contact_sheet.sheet_frames(strips, 3)


def test_a_users_object_named_like_ours_is_never_taken_for_our_camera(scene):
    apply.apply_motion(scene, synthetic_motion(frames=30), seed=0)
    users = bpy.data.objects.new(render.CAMERA_NAME, bpy.data.cameras.new("users"))
    scene.collection.objects.link(users)
    users.location = (1.0, 2.0, 3.0)
    render.prepare(scene, "WORKBENCH", (64, 36))
    ours = scene.camera
    assert ours != users and ours.get(render.ROLE) == render.CAMERA_ROLE
    assert tuple(users.location) == (1.0, 2.0, 3.0)
    scene.camera = users  # the user's choice of camera is kept, whatever its name
    render.prepare(scene, "WORKBENCH", (64, 36))
    assert scene.camera == users and tuple(users.location) == (1.0, 2.0, 3.0)
    scene.camera = ours
    render.prepare(scene, "WORKBENCH", (64, 36))  # ours again: re-aimed, not duplicated
    assert scene.camera == ours and sum(ob.get(render.ROLE) == render.CAMERA_ROLE for ob in scene.objects) == 1


def _render_settings(scene) -> dict:
    r, shading = scene.render, scene.display.shading
    return dict(engine=r.engine, resolution=(r.resolution_x, r.resolution_y, r.resolution_percentage),
                output=(r.filepath, r.use_file_extension, r.image_settings.file_format),
                shading=(shading.light, shading.color_type), view=scene.view_settings.view_transform,
                samples=(scene.cycles.samples, scene.eevee.taa_render_samples), range=(scene.frame_start, scene.frame_end),
                frame=scene.frame_current, world=scene.world, worlds=len(bpy.data.worlds))


@pytest.mark.parametrize("kind", ["preview", "animation"])
def test_a_render_gives_back_every_render_setting_it_changed(scene, tmp_path, kind):
    apply.apply_motion(scene, synthetic_motion(frames=6), seed=0, frame_start=1)
    r = scene.render
    r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage = "CYCLES", 1920, 1080, 50
    r.filepath, r.image_settings.file_format = "//renders/shot_", "JPEG"
    scene.display.shading.color_type = "OBJECT"
    scene.view_settings.view_transform = "AgX" if "AgX" in [i.identifier for i in
        scene.view_settings.bl_rna.properties["view_transform"].enum_items] else "Filmic"
    scene.cycles.samples, scene.frame_current = 512, 3
    scene.frame_start, scene.frame_end = 1, 6
    before = _render_settings(scene)
    if kind == "preview":
        render.render_preview(scene, tmp_path / "preview.png", resolution=(64, 36))
    else:
        render.render_animation(scene, tmp_path / "anim.mp4", resolution=(64, 36), frame_range=(2, 4))
    assert _render_settings(scene) == before
