"""A contact sheet of a take: one or two frames per strip, each tile labelled with its strip's text and
frame number, the camera following the body so the figure fills each tile (trajectory tubes hidden).

Tiles are rendered by Blender (Workbench by default, as previews are; the label burnt in with Blender's
own stamp "note"), read back with `bpy.data.images`, laid out with numpy and saved as one PNG. Every
render setting and scene field touched is put back afterwards; the camera, light and world made for the
sheet are removed again, so the scene is left exactly as it was found.
"""
from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np

from .armature import HEAD_TOP, find_armature
from .render import _set_file_format, aim_camera, engine_id, kept_settings
from .trajectories import ATTRIBUTE, armature_joints

LABEL_CHARS = 44
BACKGROUND = (0.12, 0.12, 0.12, 1.0)


def sheet_frames(strips, per_strip: int) -> list[tuple[int, str, int]]:
    """(strip number from 1, text, scene frame) for every tile: the middle of each strip, or its quarter
    and three-quarter points with two per strip."""
    if per_strip not in (1, 2):
        raise ValueError(f"frames per strip must be 1 or 2, got {per_strip}")
    tiles = []
    for number, strip in enumerate(strips, 1):
        start, length = int(strip.start), max(1, int(strip.duration))
        points = (0.5,) if per_strip == 1 else (0.25, 0.75)
        frames = dict.fromkeys(start + min(length - 1, int(length * p)) for p in points)
        tiles += [(number, strip.text, frame) for frame in frames]
    return tiles


def label(number: int, text: str, frame: int) -> str:
    text = " ".join(text.split())
    if len(text) > LABEL_CHARS:
        text = text[:LABEL_CHARS - 1] + "…"
    return f"{number}. {text} · frame {frame}"


def _stamp_fields(render) -> list[str]:
    return [p.identifier for p in render.bl_rna.properties if p.identifier.startswith("use_stamp")]


def _kept(scene: bpy.types.Scene):
    """render.kept_settings plus what only the sheet changes (its stamp, transparency, the tubes'
    visibility and the scene camera)."""
    render = scene.render
    extra = [(render, name) for name in ("stamp_note_text", "stamp_font_size", "stamp_foreground",
                                         "stamp_background", "film_transparent", *_stamp_fields(render))]
    extra += [(scene, "camera")] + [(ob, "hide_render") for ob in _trajectory_tubes(scene)]
    return kept_settings(scene, extra)


def _trajectory_tubes(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    """The take's trajectory tubes, known by the jerk colour attribute they carry: the whole take's paths
    would wrap every tile's figure, so tiles show the body alone (the preview shows the paths)."""
    return [ob for ob in scene.objects if ob.type == "MESH" and ATTRIBUTE in ob.data.attributes]


def _prepare_tiles(scene: bpy.types.Scene, engine: str, tile: tuple[int, int]) -> None:
    for ob in _trajectory_tubes(scene):
        ob.hide_render = True
    render = scene.render
    render.engine = engine_id(engine)
    render.resolution_x, render.resolution_y = tile
    render.resolution_percentage = 100
    render.film_transparent = False
    render.use_file_extension = False
    _set_file_format(scene, "PNG")
    render.image_settings.color_mode = "RGBA"
    for name in _stamp_fields(render):
        setattr(render, name, False)
    render.use_stamp = True          # burn the label into the image
    render.use_stamp_note = True
    render.stamp_font_size = max(10, tile[1] // 22)
    render.stamp_foreground = (1.0, 1.0, 1.0, 1.0)
    render.stamp_background = (0.0, 0.0, 0.0, 0.75)
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"  # the body as its material shows it
    if render.engine == "BLENDER_WORKBENCH":
        scene.view_settings.view_transform = "Standard"


def _read_pixels(path: Path) -> np.ndarray:
    image = bpy.data.images.load(str(path))
    try:
        width, height = image.size
        pixels = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(height, width, 4)  # bottom row first, as Blender stores images
    finally:
        bpy.data.images.remove(image)


def _save_png(pixels: np.ndarray, path: Path) -> None:
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("FlowMDM contact sheet", width, height, alpha=False)
    try:
        image.pixels.foreach_set(pixels.astype(np.float32).ravel())
        image.filepath_raw = str(path)
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def render_contact_sheet(scene: bpy.types.Scene, filepath, strips=None, per_strip: int = 2,
                         tile: tuple[int, int] = (320, 320), columns: int | None = None,
                         engine: str = "WORKBENCH") -> Path:
    """Render the sheet of `strips` (objects with text, start, duration; default the scene's strip list)
    and the scene's take to a PNG at `filepath`; returns the path."""
    armature = find_armature(scene)
    strips = list(scene.flowmdm_strips if strips is None else strips)
    if armature is None or not strips:
        raise ValueError("the contact sheet needs strips and a generated take in the scene: generate first")
    tiles = sheet_frames(strips, per_strip)
    columns = columns or (4 if per_strip == 2 else 5)
    columns = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / columns)
    width, height = int(tile[0]), int(tile[1])
    sheet = np.empty((rows * height, columns * width, 4), dtype=np.float32)
    sheet[:] = BACKGROUND
    path = Path(filepath).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="flowmdm-sheet-"))
    made = []
    images_before = set(bpy.data.images)
    try:
        with _kept(scene):
            camera = bpy.data.objects.new("FlowMDM sheet camera", bpy.data.cameras.new("FlowMDM sheet camera"))
            made.append(camera)
            scene.collection.objects.link(camera)
            scene.camera = camera
            if not any(ob.type == "LIGHT" for ob in scene.objects):
                light = bpy.data.objects.new("FlowMDM sheet light", bpy.data.lights.new("FlowMDM sheet light", "SUN"))
                light.data.energy = 3.0
                light.rotation_euler = (math.radians(40), math.radians(10), math.radians(30))
                scene.collection.objects.link(light)
                made.append(light)
            if scene.world is None:  # removed again by kept_settings
                scene.world = bpy.data.worlds.new("FlowMDM sheet world")
            _prepare_tiles(scene, engine, (width, height))
            for index, (number, text, frame) in enumerate(tiles):
                joints = armature_joints(armature, frame, frame)  # [1, J, 3] world positions
                # the proxy body is wider than its joints; room above the head for the label band
                body = np.concatenate([joints[0], joints[0, 15:16] + [0.0, 0.0, HEAD_TOP + 0.25]])
                points = np.concatenate([body + offset for offset in np.eye(3) * 0.12] + [body - [0, 0, 0.08]])
                aim_camera(camera, points, joints, (width, height), margin=1.1)
                scene.frame_set(frame)
                scene.render.stamp_note_text = label(number, text, frame)
                scene.render.filepath = str(folder / f"tile{index}.png")
                bpy.ops.render.render(write_still=True, scene=scene.name)
                row, column = divmod(index, columns)
                top = (rows - 1 - row) * height  # Blender images run bottom-up
                sheet[top:top + height, column * width:(column + 1) * width] = _read_pixels(folder / f"tile{index}.png")
        sheet[..., 3] = 1.0
        _save_png(sheet, path)
    finally:
        for ob in made:
            data = ob.data
            bpy.data.objects.remove(ob)
            if data is not None and data.users == 0:
                (bpy.data.cameras if isinstance(data, bpy.types.Camera) else bpy.data.lights).remove(data)
        for image in set(bpy.data.images) - images_before:
            if image.type == "RENDER_RESULT":  # made by the tile renders, not the user's
                bpy.data.images.remove(image)
        shutil.rmtree(folder, ignore_errors=True)
    return path
