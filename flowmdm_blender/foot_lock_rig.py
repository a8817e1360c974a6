"""Foot locking on an armature's take: read the legs per frame, pin and solve (``foot_lock``), key.

Works on the SMPL armature and on a retargeted character (its legs from the take's bone map). Only
the thigh, shin and foot rotations are re-keyed in the active take, so everything above the hips is
unchanged and no constraint is left behind. Skating is measured as model_core's evaluation does it
(mean horizontal speed of the ankle and toe joints while below 5 cm), in world metres.
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from .armature import is_flowmdm_armature
from .engine import model_core
from .foot_lock import ContactSettings, LegPose, detect_contacts, horizontal_speed, lock_leg
from .pose_space import continuous, matrix_to_quat

SIDES = ("left", "right")
LOCK_PROPERTY = "flowmdm_foot_lock"  # action property: JSON {"before": m/s, "after": m/s, "contacts": n}


def leg_bones(ob: bpy.types.Object, action: bpy.types.Action | None = None) -> dict[str, tuple]:
    """Per side (thigh, shin, foot, toe or None) bone names: SMPL's, or the take's retarget map."""
    if is_flowmdm_armature(ob):
        bone_map = {n: n for n in ob["flowmdm_joint_names"]}
    elif action is not None and "flowmdm_bone_map" in action:
        bone_map = json.loads(action["flowmdm_bone_map"])
    else:
        from .retarget import resolve_bone_map
        bone_map = resolve_bone_map(ob, None)
    return {side: (bone_map[f"{side}_hip"], bone_map[f"{side}_knee"], bone_map[f"{side}_ankle"],
                   bone_map.get(f"{side}_foot")) for side in SIDES}


def _sample(scene, ob, names: list[str], frames: np.ndarray) -> dict[str, np.ndarray]:
    """Armature-space pose matrices [K,4,4] of ``names`` at each frame (Blender's own evaluation)."""
    out = {n: np.empty((len(frames), 4, 4)) for n in names}
    current = scene.frame_current
    try:
        for k, frame in enumerate(frames):
            scene.frame_set(int(frame))
            for n in names:
                out[n][k] = np.array(ob.pose.bones[n].matrix)
    finally:
        scene.frame_set(current)
    return out


def _points(matrices: dict, legs: dict, ob) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per side, ankle and toe positions [K,3] in armature space."""
    out = {}
    for side, (_, _, foot, toe) in legs.items():
        ankle = matrices[foot][:, :3, 3]
        if toe is not None:
            tip = matrices[toe][:, :3, 3]
        else:
            length = ob.data.bones[foot].length
            tip = ankle + matrices[foot][:, :3, 1] * length
        out[side] = (ankle, tip)
    return out


def skating(ob: bpy.types.Object, points: dict, fps: float) -> float:
    """model_core's foot skating (m/s) of the ankle and toe joints, in world space."""
    mw = np.array(ob.matrix_world)
    joints = np.zeros((len(points["left"][0]), 12, 3))
    for (ankle_index, toe_index), side in zip(((7, 10), (8, 11)), SIDES):
        for index, p in zip((ankle_index, toe_index), points[side]):
            joints[:, index] = p @ mw[:3, :3].T + mw[:3, 3]
    return float(model_core.foot_skating(joints, fps))


def _rotations(m: np.ndarray) -> np.ndarray:
    return m[:, :3, :3] / np.linalg.norm(m[:, :3, :3], axis=-2, keepdims=True)


def lock_feet(ob: bpy.types.Object, scene: bpy.types.Scene | None = None,
              settings: ContactSettings = ContactSettings()) -> dict:
    """Pin the feet of ``ob``'s active take during their floor contacts and re-key the legs in it.

    Returns (and stores on the take) {"before": m/s, "after": m/s, "contacts": number pinned}.
    """
    scene = scene or bpy.context.scene
    action = ob.animation_data.action if ob.animation_data is not None else None
    if action is None:
        raise ValueError(f"{ob.name!r} has no active take to lock the feet of: generate or retarget one first")
    if not any(k in action for k in ("flowmdm_take", "flowmdm_retargeted_from")):
        raise ValueError(f"{action.name!r} is not a FlowMDM take: foot locking re-keys only takes this extension made")
    legs = leg_bones(ob, action)
    start, end = (int(round(f)) for f in action.get("flowmdm_frame_range", action.frame_range))
    frames = np.arange(start, end + 1, dtype=np.float64)
    fps = scene.render.fps / scene.render.fps_base
    names = sorted({n for chain in legs.values() for n in chain if n}
                   | {ob.pose.bones[chain[0]].parent.name for chain in legs.values() if ob.pose.bones[chain[0]].parent}
                   | {ob.pose.bones[chain[2]].parent.name for chain in legs.values()})
    matrices = _sample(scene, ob, names, frames)
    points = _points(matrices, legs, ob)
    before = skating(ob, points, fps)
    mw = np.array(ob.matrix_world)
    contacts = 0
    for side, (thigh, shin, foot, _) in legs.items():
        ankle, tip = points[side]
        world_ankle, world_tip = (p @ mw[:3, :3].T + mw[:3, 3] for p in (ankle, tip))
        low = np.minimum(world_ankle[:, 2], world_tip[:, 2])
        height = low - np.percentile(low, 5)  # above the lowest the foot gets: its floor
        speed = 0.5 * (horizontal_speed(world_ankle, fps) + horizontal_speed(world_tip, fps))
        contact = detect_contacts(height, speed, settings)
        contacts += len(np.nonzero(np.diff(np.concatenate([[0], contact.astype(int)])) == 1)[0])
        leg = LegPose(matrices[thigh][:, :3, 3], matrices[shin][:, :3, 3], ankle, tip,
                      _rotations(matrices[thigh]), _rotations(matrices[shin]), _rotations(matrices[foot]))
        locked, _ = lock_leg(leg, contact, settings.blend_frames)
        _key_leg(ob, action, frames, matrices, (thigh, shin, foot),
                 ((locked.thigh, locked.hip), (locked.shin, locked.knee), (locked.foot, locked.ankle)))
    after = skating(ob, _points(_sample(scene, ob, names, frames), legs, ob), fps)
    result = {"before": before, "after": after, "contacts": contacts}
    action[LOCK_PROPERTY] = json.dumps(result)
    return result


def _key_leg(ob, action, frames, matrices, bones, targets) -> None:
    """Key the three bones so their pose matrices become ``targets`` [(rotation [K,3,3], head [K,3])]."""
    from .retarget import _write_rotation
    new = {}
    for name, (rotation, head) in zip(bones, targets):
        pb = ob.pose.bones[name]
        desired = np.tile(np.eye(4), (len(frames), 1, 1))
        desired[:, :3, :3], desired[:, :3, 3] = rotation, head
        parent = pb.parent.name if pb.parent else None
        if parent is None:
            parent_pose = np.tile(np.eye(4), (len(frames), 1, 1))
            rel = np.array(pb.bone.matrix_local)
        else:
            parent_pose = matrices[parent]
            # A parent moved by this solve (directly, or a helper bone following one) moves with it.
            chain = [pb.parent.name] + [p.name for p in pb.parent.parent_recursive]
            moved = next((n for n in chain if n in new), None)  # the nearest one
            if moved is not None:
                parent_pose = new[moved] @ np.linalg.inv(matrices[moved]) @ matrices[parent]
            rel = np.linalg.inv(np.array(pb.parent.bone.matrix_local)) @ np.array(pb.bone.matrix_local)
        basis = np.linalg.inv(parent_pose @ rel) @ desired
        new[name] = desired
        quats = matrix_to_quat(basis[:, :3, :3] / np.linalg.norm(basis[:, :3, :3], axis=-2, keepdims=True))
        _write_rotation(action, ob, name, frames, continuous(quats))
