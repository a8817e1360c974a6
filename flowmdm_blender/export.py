"""Export a take with Blender's own exporters (FBX, BVH, glTF binary), the format chosen by extension.

Only the armature (and the meshes parented to it) is exported, over the take's frame range; the
user's selection, active object and mode are restored afterwards.
"""
from __future__ import annotations

from pathlib import Path

import bpy

FORMATS = {".fbx": "FBX", ".bvh": "BVH", ".glb": "glTF binary"}
ADDONS = {".fbx": "io_scene_fbx", ".bvh": "io_anim_bvh", ".glb": "io_scene_gltf2"}


def export_format(path) -> str:
    """The extension of ``path`` if it is one this exports; ValueError otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"Cannot export {Path(path).name!r}: end the file name in .fbx, .bvh or .glb")
    return suffix


def _ensure_addon(suffix: str) -> None:
    import addon_utils
    module = ADDONS[suffix]
    if not addon_utils.check(module)[1]:
        addon_utils.enable(module, default_set=False)


def take_range(ob: bpy.types.Object) -> tuple[int, int]:
    ad = ob.animation_data
    if ad is None or ad.action is None:
        raise ValueError(f"{ob.name!r} has no active take to export: generate, retarget or pick one first")
    return tuple(int(round(f)) for f in ad.action.get("flowmdm_frame_range", ad.action.frame_range))


def export_take(ob: bpy.types.Object, path, scene: bpy.types.Scene | None = None) -> Path:
    """Write ``ob``'s active take to ``path`` (.fbx, .bvh or .glb); returns the path written."""
    suffix = export_format(path)
    if ob is None or ob.type != "ARMATURE":
        raise ValueError("Export needs an armature: select the SMPL armature or your retargeted character")
    scene = scene or bpy.context.scene
    start, end = take_range(ob)
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    _ensure_addon(suffix)
    view_layer = bpy.context.view_layer
    selected = [o for o in view_layer.objects if o.select_get()]
    active, mode = view_layer.objects.active, bpy.context.mode
    frame, frame_range = scene.frame_current, (scene.frame_start, scene.frame_end)
    try:
        if mode != "OBJECT" and active is not None:
            bpy.ops.object.mode_set(mode="OBJECT")
        for o in selected:
            o.select_set(False)
        for o in [ob, *(c for c in ob.children if c.type == "MESH")]:
            o.select_set(True)
        view_layer.objects.active = ob
        scene.frame_start, scene.frame_end = start, end
        if suffix == ".bvh":
            bpy.ops.export_anim.bvh(filepath=str(path), frame_start=start, frame_end=end, global_scale=1.0)
        elif suffix == ".fbx":
            bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={"ARMATURE", "MESH"},
                                     bake_anim=True, add_leaf_bones=False, bake_anim_use_nla_strips=False,
                                     bake_anim_use_all_actions=False, bake_anim_simplify_factor=0.0)
        else:
            bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", use_selection=True,
                                      export_animations=True, export_frame_range=True, export_force_sampling=True)
    finally:
        scene.frame_start, scene.frame_end = frame_range
        scene.frame_set(frame)
        for o in view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = active
        if mode == "POSE" and active is not None and active.type == "ARMATURE":
            bpy.ops.object.mode_set(mode="POSE")
    return path
