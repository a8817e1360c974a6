"""Put a generated Motion into the scene: armature, a new take, markers, jerk channel, trajectories.

This is the one entry point the generate operator and the batch command call with a result. It writes
bpy data, so it runs on the main thread only (the worker thread hands the Motion over a queue).
"""
from __future__ import annotations

import json
import threading
import time

import bpy
import numpy as np

from . import keyframes, takes, trajectories
from .armature import (ARMATURE_NAME, add_proxy_body, add_smpl_mesh_from_file, build_smpl_armature,
                       find_armature, skeleton_of)
from .engine import submodule
from .properties import scene_fps
from .takes import TakeInfo


def show_attribute_colors(screens=None) -> None:
    """Let Solid-mode 3D views show colour attributes, so the trajectories appear coloured there."""
    for screen in screens if screens is not None else bpy.data.screens:
        for area in screen.areas:
            for space in area.spaces:
                if space.type == "VIEW_3D" and space.shading.type == "SOLID":
                    space.shading.color_type = "VERTEX"


def apply_motion(scene: bpy.types.Scene, motion, *, seed: int | None, skeleton=None,
                 frame_start: int | None = None, show_trajectories: bool = True,
                 smpl_model_path=None) -> TakeInfo:
    """Write ``motion`` as a new take on the scene's FlowMDM armature (built on first use).

    ``skeleton`` (a model_core Skeleton) shapes a new armature; an existing one keeps its own rest
    joints. A new armature gets a body: the skinned SMPL mesh from ``smpl_model_path`` (the user's
    SMPL file), else a limb-prism proxy.
    The scene's frame range is set to cover the motion, resampled to the scene's fps.
    """
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("apply_motion writes Blender data: call it from the main thread")
    ob = find_armature(scene)
    if ob is None:
        if skeleton is None:
            sk = submodule("skeleton")
            skeleton = sk.load_smpl_skeleton(smpl_model_path) if smpl_model_path else sk.default_skeleton()
        ob = build_smpl_armature(scene, skeleton, name=ARMATURE_NAME)
        if smpl_model_path:
            add_smpl_mesh_from_file(ob, smpl_model_path)
        else:
            add_proxy_body(ob)
    skeleton = skeleton_of(ob)

    start = scene.frame_start if frame_start is None else int(frame_start)
    fps = scene_fps(scene)
    sampled = keyframes.sample_motion(motion, skeleton, fps, start)

    action, number = takes.new_take(ob, seed)
    began = time.perf_counter()
    n_keys = keyframes.write_pose_action(ob, action, sampled)
    keyframes.write_jerk_channel(ob, action, sampled.frames, keyframes.frame_jerk(motion, sampled))
    keyframe_seconds = time.perf_counter() - began
    end = int(sampled.frames[-1])
    action["flowmdm_texts"] = json.dumps(list(motion.texts))
    action["flowmdm_frame_range"] = [start, end]

    action["flowmdm_markers"] = json.dumps(keyframes.set_boundary_markers(scene, motion, start, fps))
    transitions = trajectories.transition_metrics(motion, frame_start=start, target_fps=fps)
    trajectories.store_transition_metrics(ob, transitions, action)

    scene.frame_start, scene.frame_end = start, end
    if show_trajectories:
        import torch
        joints = submodule("skeleton").forward_kinematics(
            skeleton, torch.from_numpy(sampled.rotmats()), torch.from_numpy(sampled.translation), include_hands=True)
        # model_core's world is armature space; the armature may have been moved since.
        mw = np.array(ob.matrix_world)
        world = joints.numpy() @ mw[:3, :3].T + mw[:3, 3]
        trajectories.build_trajectories(scene, world)
        show_attribute_colors()
    else:
        trajectories.remove_trajectories()
    return TakeInfo(action_name=action.name, number=number, seed=seed, frame_start=start, frame_end=end,
                    transitions=transitions, n_keys=n_keys, keyframe_seconds=keyframe_seconds)
