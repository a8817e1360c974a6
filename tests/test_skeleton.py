import json
import math
import os
import pickle
import sys
import types

import numpy as np
import pytest
import torch

from model_core.motion import rotations as rot
from model_core.motion.skeleton import (
    SMPL_JOINT_NAMES, SMPL_PARENTS, Skeleton, default_skeleton, forward_kinematics, inverse_kinematics,
    load_smpl_skeleton,
)
from model_core.motion.smpl_file import read_smpl_model


def random_local_rotations(shape, seed, max_angle=math.pi, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(shape + (3,), generator=gen, dtype=dtype), dim=-1)
    angle = torch.rand(shape + (1,), generator=gen, dtype=dtype) * max_angle
    return rot.axis_angle_to_matrix(axis * angle)


def homogeneous_fk(skeleton, local_rotmats, translation):
    """Independent reference: smplx-style chain of 4x4 rigid transforms, one frame at a time."""
    rest = skeleton.rest_joints.to(local_rotmats.dtype)
    out = []
    for rots, transl in zip(local_rotmats, translation):
        transforms = []
        for j in range(rots.shape[0]):
            local = torch.eye(4, dtype=rots.dtype)
            local[:3, :3] = rots[j]
            parent = skeleton.parents[j]
            local[:3, 3] = rest[j] - (rest[parent] if parent >= 0 else 0)
            transforms.append(local if parent < 0 else transforms[parent] @ local)
        out.append(torch.stack([t[:3, 3] for t in transforms]) + transl)
    return torch.stack(out)


def max_step_angle(rotmats):
    """Largest rotation angle between consecutive frames, over all joints: [T, J, 3, 3] -> float."""
    rel = rotmats[:-1].transpose(-1, -2) @ rotmats[1:]
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.acos(cos).max().item()


def test_default_skeleton_matches_bundled_joints():
    skel = default_skeleton()
    assert skel.names == SMPL_JOINT_NAMES and skel.parents == SMPL_PARENTS
    assert skel.rest_joints.shape == (24, 3)
    data = json.load(open("model_core/data/smplx_male_rest_joints.json"))
    by_name = {j["name"]: torch.tensor(j["rest"]) for j in data["joints"]}
    for j, name in enumerate(SMPL_JOINT_NAMES[:22]):
        assert torch.allclose(skel.rest_joints[j], by_name[name])
    for side, j in (("left", 22), ("right", 23)):
        knuckles = torch.stack([by_name[f"{side}_{k}1"] for k in ("index", "middle", "ring", "pinky")])
        assert torch.allclose(skel.rest_joints[j], knuckles.mean(0))
        # The hand lies beyond the wrist, along the arm (T pose: arms along +-X).
        wrist = skel.rest_joints[20 if side == "left" else 21]
        reach = (skel.rest_joints[j][0] - wrist[0]) * (1 if side == "left" else -1)
        assert 0.05 < reach < 0.15
    # Y-up template: head above pelvis above ankles; left side at +X.
    assert skel.rest_joints[15, 1] > skel.rest_joints[0, 1] > skel.rest_joints[7, 1]
    assert skel.rest_joints[16, 0] > 0 > skel.rest_joints[17, 0]


def test_skeleton_rejects_inconsistent_input():
    with pytest.raises(ValueError, match="one parent"):
        Skeleton(("a", "b"), (-1,), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="topologically"):
        Skeleton(("a", "b"), (-1, 1), torch.zeros(2, 3))


def test_fk_identity_pose_is_rest_plus_translation():
    skel = default_skeleton()
    transl = torch.tensor([[0.5, -1.0, 2.0]])
    eye = torch.eye(3).expand(1, 24, 3, 3)
    joints = forward_kinematics(skel, eye, transl)
    assert torch.allclose(joints[0], skel.rest_joints + transl, atol=1e-6)


def test_fk_root_rotation_maps_template_to_z_up():
    skel = default_skeleton()
    rx = rot.axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0]))
    rotmats = torch.eye(3).repeat(1, 22, 1, 1)
    rotmats[0, 0] = rx
    joints = forward_kinematics(skel, rotmats, torch.zeros(1, 3))[0]
    rest = skel.rest_joints[:22]
    expected = rest[0] + (rest - rest[0]) @ rx.T
    assert torch.allclose(joints, expected, atol=1e-6)
    assert joints[15, 2] > joints[0, 2] + 0.5  # head above pelvis in Z


def test_fk_matches_homogeneous_reference_and_batches():
    skel = default_skeleton()
    rotmats = random_local_rotations((2, 5, 24), seed=0)
    transl = torch.randn(2, 5, 3, dtype=torch.float64)
    joints = forward_kinematics(skel, rotmats, transl)
    assert joints.shape == (2, 5, 24, 3) and joints.dtype == torch.float64
    for b in range(2):
        assert torch.allclose(joints[b], homogeneous_fk(skel, rotmats[b], transl[b]), atol=1e-12)


def test_fk_22_joints_and_identity_hands():
    skel = default_skeleton()
    rotmats = random_local_rotations((4, 22), seed=1)
    transl = torch.zeros(4, 3, dtype=torch.float64)
    body = forward_kinematics(skel, rotmats, transl)
    assert body.shape == (4, 22, 3)
    full = forward_kinematics(skel, rotmats, transl, include_hands=True)
    assert full.shape == (4, 24, 3)
    padded = torch.cat([rotmats, torch.eye(3, dtype=torch.float64).expand(4, 2, 3, 3)], dim=1)
    assert torch.allclose(full, homogeneous_fk(skel, padded, transl), atol=1e-12)
    assert torch.allclose(full[:, :22], body)


def test_fk_rejects_bad_shapes():
    skel = default_skeleton()
    with pytest.raises(ValueError, match="translation"):
        forward_kinematics(skel, torch.eye(3).expand(3, 22, 3, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="25 joint rotations"):
        forward_kinematics(skel, torch.eye(3).expand(3, 25, 3, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="joints must be"):
        inverse_kinematics(skel, torch.zeros(3, 22, 2))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_ik_round_trip_on_random_poses(dtype):
    skel = default_skeleton()
    rotmats = random_local_rotations((64, 22), seed=2, dtype=dtype)
    transl = torch.randn(64, 3, dtype=dtype)
    joints = forward_kinematics(skel, rotmats, transl)
    local, translation = inverse_kinematics(skel, joints)
    assert local.shape == (64, 22, 3, 3) and translation.shape == (64, 3) and local.dtype == dtype
    rebuilt = forward_kinematics(skel, local, translation)
    assert (rebuilt - joints).norm(dim=-1).max().item() < 1e-3  # 1 mm
    assert torch.allclose(translation, transl, atol=1e-5)
    # Leaves (feet, head, wrists) get identity; results are proper rotations.
    for leaf in (10, 11, 15, 20, 21):
        assert torch.allclose(local[:, leaf], torch.eye(3, dtype=dtype).expand(64, 3, 3))
    eye = torch.eye(3, dtype=dtype).expand(64, 22, 3, 3)
    assert torch.allclose(local @ local.transpose(-1, -2), eye, atol=1e-5)
    # The pelvis has three non-collinear children, so its rotation is fully determined.
    assert torch.allclose(local[:, 0], rotmats[:, 0], atol=1e-4)


def test_ik_round_trip_with_24_joints_and_leading_dims():
    skel = default_skeleton()
    rotmats = random_local_rotations((3, 7, 24), seed=3)
    joints = forward_kinematics(skel, rotmats, torch.zeros(3, 7, 3, dtype=torch.float64))
    local, translation = inverse_kinematics(skel, joints)
    assert local.shape == (3, 7, 24, 3, 3)
    assert torch.allclose(forward_kinematics(skel, local, translation), joints, atol=1e-9)


def test_ik_is_continuous_on_smooth_motion():
    skel = default_skeleton()
    frames = 240
    t = torch.linspace(0, 8, frames, dtype=torch.float64)[:, None, None]
    gen = torch.Generator().manual_seed(4)
    freq = torch.rand(1, 22, 3, generator=gen, dtype=torch.float64) * 1.5 + 0.3
    phase = torch.rand(1, 22, 3, generator=gen, dtype=torch.float64) * 2 * math.pi
    amp = torch.rand(1, 22, 3, generator=gen, dtype=torch.float64) * 0.8
    aa = amp * torch.sin(freq * t + phase)
    rotmats = rot.axis_angle_to_matrix(aa)
    # The root stands the Y-up template up in Z-up and turns about Z through more than two full turns.
    yaw = torch.cat([torch.zeros_like(t[:, 0]), torch.zeros_like(t[:, 0]), 2 * t[:, 0]], dim=-1)
    stand_up = rot.axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    rotmats[:, 0] = rot.axis_angle_to_matrix(yaw) @ stand_up @ rotmats[:, 0]
    transl = torch.cat([torch.sin(t[:, 0]), torch.cos(t[:, 0]), torch.zeros_like(t[:, 0])], dim=-1)
    joints = forward_kinematics(skel, rotmats, transl)
    local, translation = inverse_kinematics(skel, joints)
    assert (forward_kinematics(skel, local, translation) - joints).norm(dim=-1).max() < 1e-3
    source_step = max_step_angle(rotmats)
    assert source_step < 0.1
    # A flip would jump by close to pi; IK removes twist, so allow a few times the source speed.
    assert max_step_angle(local) < 3 * source_step
    quats = rot.continuous_quaternions(rot.matrix_to_quaternion(local))
    assert ((quats[1:] - quats[:-1]).norm(dim=-1) < 0.2).all()


# --- SMPL model files (chumpy-free reading) --------------------------------------------------------

def fake_pickling_modules():
    """Modules named chumpy.ch and scipy.sparse._csc whose classes pickle the way the real ones do."""
    chumpy, chumpy_ch, chumpy_ops = (types.ModuleType(n) for n in ("chumpy", "chumpy.ch", "chumpy.ch_ops"))
    scipy, sparse, sparse_csc = (types.ModuleType(n) for n in ("scipy", "scipy.sparse", "scipy.sparse._csc"))

    class Ch:
        def __init__(self, x):
            self.x, self._cache, self._parents = x, {"r": None}, {}
            self._dirty_vars, self._itr, self._make_dense = set(), None, False

        def __getstate__(self):  # chumpy drops its weak-reference caches when pickled
            return {k: v for k, v in self.__dict__.items() if k not in ("_cache", "_parents")}

    class add:  # a lazy chumpy expression: no stored value
        def __init__(self, a, b):
            self.a, self.b = a, b

    class csc_matrix:
        def __init__(self, dense):
            cols = [np.nonzero(dense[:, j])[0] for j in range(dense.shape[1])]
            self.indices = np.concatenate(cols).astype(np.int32)
            self.indptr = np.concatenate([[0], np.cumsum([len(c) for c in cols])]).astype(np.int32)
            self.data = np.concatenate([dense[c, j] for j, c in enumerate(cols)])
            self._shape, self.maxprint = dense.shape, 50

    for cls, module in ((Ch, chumpy_ch), (add, chumpy_ops), (csc_matrix, sparse_csc)):
        cls.__module__, cls.__qualname__ = module.__name__, cls.__name__
        setattr(module, cls.__name__, cls)
    modules = {m.__name__: m for m in (chumpy, chumpy_ch, chumpy_ops, scipy, sparse, sparse_csc)}
    return modules, Ch, add, csc_matrix


def synthetic_model(num_joints, seed=0):
    """v_template and a regressor in which each joint is the mean of its own 10 vertices."""
    rng = np.random.default_rng(seed)
    vertices = rng.normal(size=(num_joints * 10, 3))
    regressor = np.kron(np.eye(num_joints), np.full((1, 10), 0.1))
    return vertices, regressor


def write_chumpy_pickle(path, num_joints, protocol, monkeypatch, shapedirs_expression=False):
    vertices, regressor = synthetic_model(num_joints)
    modules, Ch, add, csc_matrix = fake_pickling_modules()
    with monkeypatch.context() as patch:
        for name, module in modules.items():
            patch.setitem(sys.modules, name, module)
        kintree = np.stack([np.array([2**32 - 1] + list(range(num_joints - 1)), dtype=np.uint32),
                            np.arange(num_joints, dtype=np.uint32)])
        shapedirs = np.ones((vertices.shape[0], 3, 10))
        data = {
            "v_template": Ch(vertices), "J_regressor": csc_matrix(regressor), "kintree_table": kintree,
            "weights": Ch(Ch(np.full((vertices.shape[0], num_joints), 1.0 / num_joints))),
            "f": np.arange(30, dtype=np.uint32).reshape(10, 3), "bs_type": "lrotmin",
            "shapedirs": add(Ch(shapedirs), Ch(shapedirs)) if shapedirs_expression else Ch(shapedirs),
        }
        path.write_bytes(pickle.dumps(data, protocol=protocol))
    assert "chumpy" not in sys.modules  # the reader must not need the classes
    return vertices, regressor


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_read_official_style_pickle_without_chumpy_or_scipy(tmp_path, monkeypatch, protocol):
    path = tmp_path / "basicModel_m.pkl"
    vertices, regressor = write_chumpy_pickle(path, 24, protocol, monkeypatch)
    model = read_smpl_model(path)
    assert np.array_equal(model["v_template"], vertices)
    assert np.array_equal(model["J_regressor"], regressor)
    assert model["kintree_table"][0, 0] == -1 and list(model["kintree_table"][0, 1:4]) == [0, 1, 2]
    assert model["weights"].shape == (240, 24) and model["shapedirs"].shape == (240, 3, 10)
    assert model["f"].dtype == np.int64 and model["f"].shape == (10, 3)
    skel = load_smpl_skeleton(path)
    assert skel.names == SMPL_JOINT_NAMES
    assert torch.allclose(skel.rest_joints, torch.from_numpy(regressor @ vertices).float(), atol=1e-6)


def test_smplh_file_hands_are_knuckle_means(tmp_path, monkeypatch):
    path = tmp_path / "SMPLH_male.pkl"
    vertices, regressor = write_chumpy_pickle(path, 52, 2, monkeypatch)
    joints = torch.from_numpy(regressor @ vertices).float()
    skel = load_smpl_skeleton(path)
    assert skel.rest_joints.shape == (24, 3)
    assert torch.allclose(skel.rest_joints[:22], joints[:22], atol=1e-6)
    # SMPL-H hand order: index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3 per hand, left first.
    assert torch.allclose(skel.rest_joints[22], joints[[22, 25, 28, 31]].mean(0), atol=1e-6)
    assert torch.allclose(skel.rest_joints[23], joints[[37, 40, 43, 46]].mean(0), atol=1e-6)


def test_npz_model(tmp_path):
    vertices, regressor = synthetic_model(52, seed=1)
    path = tmp_path / "model.npz"
    np.savez(path, v_template=vertices, J_regressor=regressor, f=np.zeros((4, 3), np.int32),
             gender=np.array("male"))
    model = read_smpl_model(path)
    assert np.array_equal(model["J_regressor"], regressor) and "gender" not in model
    assert torch.allclose(load_smpl_skeleton(path).rest_joints[:22], torch.from_numpy(regressor @ vertices)[:22].float())


def test_foreign_and_broken_files_give_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="not found"):
        read_smpl_model(tmp_path / "missing.pkl")
    expression = tmp_path / "expr.pkl"
    write_chumpy_pickle(expression, 24, 2, monkeypatch, shapedirs_expression=True)
    with pytest.raises(ValueError, match="chumpy chumpy.ch_ops.add expression"):
        read_smpl_model(expression)
    truncated = tmp_path / "truncated.pkl"
    truncated.write_bytes(expression.read_bytes()[:500])
    with pytest.raises(ValueError, match="not a readable SMPL model"):
        read_smpl_model(truncated)
    foreign = tmp_path / "foreign.pkl"
    foreign.write_bytes(pickle.dumps({"weights": np.zeros(3)}))
    with pytest.raises(ValueError, match=r"lacks \['v_template', 'J_regressor'\]"):
        read_smpl_model(foreign)
    listing = tmp_path / "list.pkl"
    listing.write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(ValueError, match="holds a list"):
        read_smpl_model(listing)
    vertices, regressor = synthetic_model(30)
    odd = tmp_path / "odd.npz"
    np.savez(odd, v_template=vertices, J_regressor=regressor)
    with pytest.raises(ValueError, match="30 joints"):
        load_smpl_skeleton(odd)
    pickled_inside = tmp_path / "objects.npz"
    np.savez(pickled_inside, v_template=vertices, J_regressor=np.array([{"sparse": True}], dtype=object))
    with pytest.raises(ValueError, match="not a readable SMPL model .npz"):
        read_smpl_model(pickled_inside)


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo unsafe > flowmdm-unsafe-marker",))


def test_pickle_that_would_run_code_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": _RunsCode()}))
    with pytest.raises(ValueError, match="system"):
        read_smpl_model(path)
    assert not (tmp_path / "flowmdm-unsafe-marker").exists()
