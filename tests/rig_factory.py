"""Armatures to retarget onto, built in the tests: SMPL proportions under other names, rest poses and rolls."""
import bpy
import numpy as np

from flowmdm_blender import armature
from flowmdm_blender.retarget_maps import SCHEMES, SMPL_BODY
from model_core.motion import skeleton as sk

PARENTS = list(sk.SMPL_PARENTS[:22])
ARM_CHAINS = {"left": ("left_shoulder", "left_elbow", "left_wrist"), "right": ("right_shoulder", "right_elbow", "right_wrist")}


def smpl_like_heads(scale=1.0, a_pose_degrees=0.0) -> np.ndarray:
    """SMPL's upright rest joints [22,3], scaled, with the arms lowered by ``a_pose_degrees`` (an A-pose)."""
    heads = armature.rest_heads(sk.default_skeleton().rest_joints.numpy())[:22] * scale
    for side, chain in ARM_CHAINS.items():
        pivot = heads[SMPL_BODY.index(chain[0])].copy()
        angle = np.radians(a_pose_degrees) * (1 if side == "left" else -1)  # about +Y: the arm goes down
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        for joint in chain[1:]:
            j = SMPL_BODY.index(joint)
            heads[j] = pivot + rot @ (heads[j] - pivot)
    return heads


def build_rig(scene, names: dict, heads: np.ndarray, name="Character", roll_seed=0, extra_leaf=None):
    """An armature with a bone per SMPL body joint (named by ``names``), random rolls, bones towards
    their child; ``extra_leaf`` (name, parent joint) adds a bone no map uses."""
    data = bpy.data.armatures.new(name)
    ob = bpy.data.objects.new(name, data)
    scene.collection.objects.link(ob)
    previous = bpy.context.view_layer.objects.active
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    rng = np.random.default_rng(roll_seed)
    bones = {}
    for j, joint in enumerate(SMPL_BODY):
        bone = data.edit_bones.new(names[joint])
        children = [c for c, p in enumerate(PARENTS) if p == j]
        child = next((c for c in children if not SMPL_BODY[c].startswith(("left", "right"))), children[0] if children else None)
        direction = heads[child] - heads[j] if child is not None else heads[j] - heads[PARENTS[j]]
        bone.head = heads[j]
        bone.tail = heads[j] + direction / np.linalg.norm(direction) * max(np.linalg.norm(direction), 0.05)
        bone.roll = float(rng.uniform(-np.pi, np.pi))
        if PARENTS[j] >= 0:
            bone.parent = bones[PARENTS[j]]
        bones[j] = bone
    if extra_leaf is not None:
        leaf = data.edit_bones.new(extra_leaf[0])
        parent = bones[SMPL_BODY.index(extra_leaf[1])]
        leaf.head, leaf.tail, leaf.parent = parent.tail, parent.tail + (parent.tail - parent.head) * 0.3, parent
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.objects.active = previous
    return ob


def mixamo_names(prefix="mixamorig:"):
    return {joint: prefix + bone for joint, bone in SCHEMES["Mixamo"].items()}
