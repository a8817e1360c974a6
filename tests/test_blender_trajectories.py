"""Jerk colouring: the pure mapping, the tube meshes' colour attribute, material, and transition metrics."""
import json

import bpy
import numpy as np
import pytest

from flowmdm_blender import apply, jerk_colors, takes, trajectories
from model_core.motion import metrics
from motion_factory import fk, synthetic_motion

pytestmark = pytest.mark.blender


@pytest.fixture(autouse=True)
def scene(scene_30fps):
    return scene_30fps


def test_jerk_value_is_one_at_the_median_and_saturates_at_two_std():
    jerk = np.array([1.0, 2.0, 3.0, 4.0, 100.0])
    value = jerk_colors.jerk_value(jerk, darken=0.85)
    median, two_std = 3.0, 2 * jerk.std()
    assert value[2] == 1.0
    np.testing.assert_allclose(value[:2], 1 - 0.85 * np.abs(jerk[:2] - median) / two_std)
    assert value[4] == pytest.approx(0.15)  # |100 − 3| > 2·std: the darkest shade
    assert (value >= 0.15).all() and (value <= 1.0).all()


def test_constant_jerk_keeps_the_base_colour():
    rgba = jerk_colors.jerk_colors(np.full(7, 0.3), (0.1, 0.2, 0.9))
    np.testing.assert_allclose(rgba, np.tile([0.1, 0.2, 0.9, 1.0], (7, 1)))


def test_hues_are_blue_purple_green():
    root, left, right = (np.array(jerk_colors.BASE_COLORS[k]) for k in ("root", "left_hand", "right_hand"))
    assert root.argmax() == 2 and left[[0, 2]].min() > left[1] and right.argmax() == 1


def test_tube_geometry_rings_surround_the_points():
    points = np.stack([np.linspace(0, 1, 20), np.sin(np.linspace(0, 3, 20)), np.zeros(20)], -1)
    verts, faces = trajectories.tube_geometry(points, radius=0.02, ring=8)
    assert verts.shape == (160, 3) and faces.shape == (152, 4)
    distances = np.linalg.norm(verts.reshape(20, 8, 3) - points[:, None], axis=-1)
    np.testing.assert_allclose(distances, 0.02, atol=1e-9)
    assert faces.max() == 159 and faces.min() == 0


def _colors(ob):
    attribute = ob.data.color_attributes["jerk_color"]
    rgba = np.empty(4 * len(attribute.data), dtype=np.float32)
    attribute.data.foreach_get("color", rgba)
    return rgba.reshape(-1, trajectories.RING, 4)


def test_trajectory_colours_equal_the_mapping_of_model_core_jerk(scene):
    motion = synthetic_motion(frames=80, seed=11)
    apply.apply_motion(scene, motion, seed=0, frame_start=1)
    collection = bpy.data.collections["FlowMDM Trajectories"]
    assert collection.name in scene.collection.children
    # The trajectories trace the armature, i.e. FK of the motion's rotations (in float64: third
    # differences of float32 positions are mostly rounding noise).
    jerk = metrics.per_joint_jerk(fk(motion)[:, [0, 20, 21]])
    for k, (name, joint, _) in enumerate(trajectories.TRACKS):
        ob = collection.objects[f"FlowMDM {name} trajectory"]
        mesh = ob.data
        assert mesh.color_attributes.active_color.name == "jerk_color"
        assert mesh.color_attributes["jerk_color"].domain == "POINT"
        assert mesh.color_attributes["jerk_color"].data_type == "FLOAT_COLOR"
        rgba = _colors(ob)
        assert (rgba == rgba[:, :1]).all()  # one colour per ring
        expected = jerk_colors.jerk_colors(jerk[:, k], jerk_colors.BASE_COLORS[name])
        np.testing.assert_allclose(rgba[:, 0], expected, atol=2e-6)
        centres = np.array([tuple(v.co) for v in mesh.vertices]).reshape(-1, trajectories.RING, 3).mean(1)
        np.testing.assert_allclose(centres, motion.joints[:, joint], atol=1e-4)
        assert rgba[:, 0, :3].std(0).max() > 0.01  # the jerk does vary along the curve


def test_material_reads_the_colour_attribute(scene):
    apply.apply_motion(scene, synthetic_motion(frames=30), seed=0)
    ob = bpy.data.collections["FlowMDM Trajectories"].objects[0]
    tree = ob.active_material.node_tree
    attribute = next(n for n in tree.nodes if n.type == "ATTRIBUTE")
    assert (attribute.attribute_type, attribute.attribute_name) == ("GEOMETRY", "jerk_color")
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    for socket in ("Base Color", "Emission Color"):
        assert bsdf.inputs[socket].links[0].from_node == attribute


def test_refresh_from_the_armature_matches_and_remove_clears(scene):
    motion = synthetic_motion(frames=40, seed=12)
    apply.apply_motion(scene, motion, seed=0, frame_start=1)
    before = {ob.name: _colors(ob) for ob in bpy.data.collections["FlowMDM Trajectories"].objects}
    trajectories.refresh_trajectories(scene.objects["FlowMDM SMPL"], scene)
    after = {ob.name: _colors(ob) for ob in bpy.data.collections["FlowMDM Trajectories"].objects}
    assert before.keys() == after.keys()
    for name in before:
        np.testing.assert_allclose(after[name], before[name], atol=1e-3)
    trajectories.remove_trajectories()
    assert len(bpy.data.collections["FlowMDM Trajectories"].objects) == 0
    assert not any(m.name.startswith("FlowMDM root trajectory") for m in bpy.data.meshes)


def test_transition_metrics_per_boundary_are_stored_for_the_panel(scene):
    motion = synthetic_motion(frames=90, lengths=[30, 30, 30], seed=13)
    info = apply.apply_motion(scene, motion, seed=0, frame_start=1)
    ob = scene.objects["FlowMDM SMPL"]
    stored = trajectories.read_transition_metrics(ob)
    assert stored == info.transitions and len(stored) == 2
    for entry, boundary in zip(stored, (30, 60)):
        curve = metrics.jerk_curve(motion.joints[None, boundary - 15:boundary + 15, :22].astype(np.float64))
        assert entry["frame"] == boundary and entry["scene_frame"] == 1 + boundary
        assert entry["peak_jerk"] == pytest.approx(metrics.peak_jerk(curve), rel=1e-5)
        assert entry["auj"] == pytest.approx(metrics.area_under_jerk(curve, "babel"), rel=1e-5)
    assert (stored[0]["from"], stored[0]["to"]) == ("segment 0", "segment 1")
    # Each take keeps its own numbers; switching takes brings them back.
    first = info.action_name
    apply.apply_motion(scene, synthetic_motion(frames=60, lengths=[20, 40], seed=14), seed=1, frame_start=1)
    assert len(trajectories.read_transition_metrics(ob)) == 1
    takes.set_active_take(ob, bpy.data.actions[first])
    assert json.loads(ob["flowmdm_transitions"]) == stored


def test_panel_and_evaluation_leave_out_the_same_boundary_windows():
    """One rule for both: the boundary 10 frames in has no full 30-frame window, so neither measures it
    (the panel used to clip it to frames 0-25, a shorter curve whose AUJ compares with nothing)."""
    from model_core.evaluation.transitions import smoothness, transition_windows

    motion = synthetic_motion(frames=90, lengths=[10, 50, 30], seed=21)
    panel = trajectories.transition_metrics(motion)
    windows = transition_windows(motion.joints[:, :22], motion.boundaries)
    assert [entry["frame"] for entry in panel] == [60] and len(windows) == 1
    peak, area = smoothness(windows, metrics.JERK_REFERENCE["babel"])
    assert panel[0]["peak_jerk"] == pytest.approx(peak, rel=1e-5) and panel[0]["auj"] == pytest.approx(area, rel=1e-5)


def test_refresh_follows_the_armature_where_the_user_moved_it(scene):
    motion = synthetic_motion(frames=30, seed=15)
    apply.apply_motion(scene, motion, seed=0, frame_start=1)
    ob = scene.objects["FlowMDM SMPL"]
    ob.location = (1.0, -2.0, 0.5)
    bpy.context.view_layer.update()
    trajectories.refresh_trajectories(ob, scene)
    root = bpy.data.collections["FlowMDM Trajectories"].objects["FlowMDM root trajectory"]
    centres = np.array([tuple(v.co) for v in root.data.vertices]).reshape(-1, trajectories.RING, 3).mean(1)
    np.testing.assert_allclose(centres, motion.joints[:, 0] + [1.0, -2.0, 0.5], atol=1e-4)


def test_the_fixed_scale_is_light_up_to_the_reference_and_darkest_from_five_times_it():
    jerk = np.array([0.0, 1.0, 3.0, 5.0, 50.0])
    value = jerk_colors.jerk_value_fixed(jerk, reference=1.0, darken=0.85)
    np.testing.assert_allclose(value, [1.0, 1.0, 1 - 0.85 * 0.5, 0.15, 0.15])
    with pytest.raises(ValueError, match="positive"):
        jerk_colors.jerk_value_fixed(jerk, reference=0.0)


def test_comparable_colours_tell_a_jerkier_take_apart_and_own_scale_colours_do_not(scene):
    joints = fk(synthetic_motion(frames=60, seed=21)).astype(np.float64)
    reference = trajectories.jerk_reference("babel", 30.0)
    assert reference == pytest.approx(metrics.JERK_REFERENCE["babel"] * 30.0 ** 3)

    def colours(points, reference):
        built = trajectories.build_trajectories(scene, points, reference)
        return {ob.name.split(".")[0]: _colors(ob)[:, 0] for ob in built}

    calm, rough = colours(joints, None), colours(3.0 * joints, None)  # 3× the jerk everywhere
    for name in calm:
        np.testing.assert_allclose(rough[name], calm[name], atol=1e-5)  # each take's own scale hides it
    calm, rough = colours(joints, reference), colours(3.0 * joints, reference)
    for name in calm:  # the same shade is the same jerk: 3× the jerk is never lighter, the hands darker
        assert (rough[name][:, :3] <= calm[name][:, :3] + 1e-6).all()
    for name in ("FlowMDM left_hand trajectory", "FlowMDM right_hand trajectory"):
        assert rough[name][:, :3].sum() < calm[name][:, :3].sum() - 1.0
    jerk = metrics.per_joint_jerk(joints[:, [0, 20, 21]], fps=30.0)
    expected = jerk_colors.jerk_colors(jerk[:, 0], jerk_colors.BASE_COLORS["root"], reference=reference)
    np.testing.assert_allclose(calm["FlowMDM root trajectory"], expected, atol=2e-6)
