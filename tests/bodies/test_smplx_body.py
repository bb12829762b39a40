"""SmplxBody on a synthetic SMPL-X / SMPL-H file: loading errors, conventions (z-up, pelvis at the
origin, facing -y), agreement with ``smplx``'s LBS after the change of axes, hands and fit rig."""

from __future__ import annotations

import numpy as np
import pytest
import smplx
import torch
from smplx.lbs import lbs
from smplx.vertex_ids import vertex_ids as VERTEX_IDS

from hahoi_batch.bodies.anny import CONTACT_PARTS
from hahoi_batch.bodies.base import FIT_LANDMARKS, BodyModel
from hahoi_batch.bodies.smplx_body import C, SmplxBody
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.synth.smplx_model import write_smplx_model


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("smpl_models")
    write_smplx_model(root / "smplx", kind="smplx", seed=0)  # smplx's layout: <root>/smplx/...
    write_smplx_model(root / "smplh", kind="smplh", seed=0)
    return root


@pytest.fixture(scope="module")
def body(model_dir) -> SmplxBody:
    return SmplxBody.load(model_dir)


@pytest.fixture(scope="module")
def raw(model_dir) -> dict:
    with np.load(model_dir / "smplx" / "SMPLX_NEUTRAL.npz") as data:
        return {k: data[k] for k in data.files}


def _random_pose(body, rng, frames, scale=0.4):
    joint_rot = rot.from_axis_angle(rng.normal(0.0, scale, (frames, len(body.joint_names), 3)))
    return rng.normal(0.0, 1.0, (frames, 3)), joint_rot


def _shape(body, seed=5):
    return np.random.default_rng(seed).normal(0.0, 1.0, len(body.shape_labels)).astype(np.float32)


# --- loading ---------------------------------------------------------------------------------


def test_missing_model_lists_paths(tmp_path):
    with pytest.raises(FileNotFoundError) as err:
        SmplxBody.load(tmp_path / "nowhere")
    msg = str(err.value)
    assert "SMPLX_NEUTRAL.npz" in msg and str(tmp_path / "nowhere" / "smplx") in msg


def test_pkl_refused(tmp_path):
    (tmp_path / "SMPLX_NEUTRAL.pkl").write_bytes(b"not unpickled")
    with pytest.raises(ValueError, match=r"\.pkl.*convert"):
        SmplxBody.load(tmp_path)
    with pytest.raises(ValueError, match=r"\.pkl"):
        SmplxBody.load(tmp_path / "SMPLX_NEUTRAL.pkl")


def test_missing_key_and_bad_shapes_named(tmp_path, raw):
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", **{k: v for k, v in raw.items() if k != "weights"})
    with pytest.raises(ValueError, match=r"SMPLX_NEUTRAL\.npz.*'weights'"):
        SmplxBody.load(tmp_path)
    bad = dict(raw, J_regressor=raw["J_regressor"][:, :-1])
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", **bad)
    with pytest.raises(ValueError, match="J_regressor has shape"):
        SmplxBody.load(tmp_path)


def test_joint_count_checked(model_dir):
    with pytest.raises(ValueError, match="55 joints, but a smplh model has 52"):
        SmplxBody.load(model_dir / "smplx" / "SMPLX_NEUTRAL.npz", kind="smplh")


def test_synthetic_file_is_deterministic_and_closed(tmp_path, raw):
    path = write_smplx_model(tmp_path / "again.npz", kind="smplx", seed=0)
    with np.load(path) as again:
        assert all(np.array_equal(again[k], raw[k]) for k in raw)
    f = raw["f"].astype(np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # closed surfaces
    assert raw["v_template"].shape == (10475, 3)
    assert np.allclose(raw["weights"].sum(1), 1.0) and np.allclose(raw["J_regressor"].sum(1), 1)


def test_smplx_package_loads_the_synthetic_files(model_dir, body):
    m = smplx.SMPLX(model_path=str(model_dir / "smplx"), ext="npz", use_pca=False)
    assert m(return_verts=True).vertices.shape == (1, 10475, 3)
    h = smplx.SMPLH(model_path=str(model_dir / "smplh"), ext="npz", use_pca=False)
    assert h(return_verts=True).vertices.shape == (1, 6890, 3)


# --- protocol and conventions ----------------------------------------------------------------


def test_protocol_and_names(body):
    assert isinstance(body, BodyModel)
    assert body.name == "smplx"
    assert len(body.joint_names) == len(body.parents) == 55
    assert body.joint_names[0] == "pelvis" and body.parents[0] == -1
    assert body.joint_names[22] == "jaw" and body.joint_names[25] == "left_index1"
    assert all(0 <= p < j for j, p in enumerate(body.parents[1:], start=1))
    assert body.shape_labels == tuple(f"beta{i}" for i in range(10))
    assert body.contact_parts == CONTACT_PARTS
    assert body.faces.dtype == np.int32 and body.faces.max() < 10475
    assert np.array_equal(body.default_shape(), np.zeros(10, np.float32))


def test_rest_frame_is_z_up_facing_minus_y(body):
    rest = body.rest(body.default_shape())
    j = {n: rest.joints[i] for i, n in enumerate(body.joint_names)}
    assert np.allclose(j["pelvis"], 0.0)
    assert j["head"][2] > 0.5 and j["left_ankle"][2] < -0.7 and j["right_foot"][2] < -0.7
    assert j["left_wrist"][0] > 0.5 and j["right_wrist"][0] < -0.5
    nose = rest.vertices[VERTEX_IDS["smplx"]["nose"]]
    assert nose[1] < j["pelvis"][1] - 0.05 and nose[2] > j["head"][2]
    assert 1.6 < np.ptp(rest.vertices[:, 2]) < 1.9
    assert rest.skin_indices.shape == rest.skin_weights.shape == (10475, 4)
    assert np.allclose(rest.skin_weights.sum(1), 1.0, atol=1e-6)


def test_identity_pose_is_rest_plus_root(body):
    shape, T, J = _shape(body), 3, len(body.joint_names)
    root_pos = np.random.default_rng(0).normal(0, 1, (T, 3))
    posed = body.forward(shape, root_pos, rot.identity(T, J), with_vertices=True)
    rest = body.rest(shape)
    assert np.abs(posed.joints - (rest.joints[None] + root_pos[:, None])).max() < 1e-5
    assert np.abs(posed.vertices - (rest.vertices[None] + root_pos[:, None])).max() < 1e-5
    assert np.allclose(posed.joint_world_quat, rot.identity(T, J), atol=1e-6)


def test_matches_smplx_lbs_after_axis_change(body, raw):
    rng = np.random.default_rng(1)
    shape, T = _shape(body), 4
    root_pos, joint_rot = _random_pose(body, rng, T)
    ours = body.forward(shape, root_pos, joint_rot, with_vertices=True)
    smpl_rot = C.T @ rot.to_matrix(joint_rot) @ C
    d = torch.float64
    P, J = len(shape), len(body.joint_names)
    parents = torch.as_tensor(raw["kintree_table"][0].astype(np.int64))
    parents[0] = -1
    v, j = lbs(torch.as_tensor(shape, dtype=d)[None].expand(T, -1),
               torch.as_tensor(smpl_rot, dtype=d), torch.as_tensor(raw["v_template"], dtype=d),
               torch.as_tensor(raw["shapedirs"][:, :, :P], dtype=d),
               torch.as_tensor(raw["posedirs"].reshape(-1, (J - 1) * 9).T, dtype=d),
               torch.as_tensor(raw["J_regressor"], dtype=d), parents,
               torch.as_tensor(raw["weights"], dtype=d), pose2rot=False)
    j0 = j[:, :1].numpy()  # the root pivots about its rest position, so J_0 stays put
    expect_v = (v.numpy() - j0) @ C.T + root_pos[:, None]
    expect_j = (j.numpy() - j0) @ C.T + root_pos[:, None]
    assert np.abs(ours.vertices - expect_v).max() < 1e-4
    assert np.abs(ours.joints - expect_j).max() < 1e-4
    assert np.abs(expect_v - (v.numpy() - j0)).max() > 0.1  # the change of axes matters


def test_matches_smplx_module(model_dir, body):
    """The same pose through ``smplx.SMPLX`` (axis-angle, its own full-pose order)."""
    rng = np.random.default_rng(2)
    shape, T = _shape(body), 2
    root_pos, joint_rot = _random_pose(body, rng, T)
    ours = body.forward(shape, root_pos, joint_rot, with_vertices=True)
    aa = rot.to_axis_angle(rot.from_matrix(C.T @ rot.to_matrix(joint_rot) @ C))
    m = smplx.SMPLX(model_path=str(model_dir / "smplx"), ext="npz", use_pca=False,
                    flat_hand_mean=True, num_betas=10, batch_size=T)
    t = lambda x: torch.as_tensor(x, dtype=torch.float32).reshape(T, -1)  # noqa: E731
    with torch.no_grad():
        out = m(betas=t(np.tile(shape, (T, 1))), global_orient=t(aa[:, 0]),
                body_pose=t(aa[:, 1:22]), jaw_pose=t(aa[:, 22]), leye_pose=t(aa[:, 23]),
                reye_pose=t(aa[:, 24]), left_hand_pose=t(aa[:, 25:40]),
                right_hand_pose=t(aa[:, 40:55]))
    j0 = out.joints[:, :1].numpy()
    expect = (out.vertices.numpy() - j0) @ C.T + root_pos[:, None]
    assert np.abs(ours.vertices - expect).max() < 1e-4


def test_world_quat_is_chain_of_local_rotations(body):
    rng = np.random.default_rng(3)
    shape = _shape(body)
    root_pos, joint_rot = _random_pose(body, rng, 3)
    posed = body.forward(shape, root_pos, joint_rot)
    G = posed.joint_world_quat.astype(np.float64)
    parents = np.array(body.parents[1:])
    assert rot.angle_between(G[:, 1:], rot.multiply(G[:, parents], joint_rot[:, 1:])).max() < 1e-4
    assert rot.angle_between(G[:, 0], joint_rot[:, 0]).max() < 1e-5
    rest = body.rest(shape).joints
    x = posed.joints.astype(np.float64)
    expect = x[:, parents] + rot.rotate(G[:, parents], rest[1:] - rest[parents])
    assert np.abs(x[:, 1:] - expect).max() < 1e-5
    assert np.allclose(x[:, 0], root_pos, atol=1e-5)


def test_hand_keypoints(body):
    rng = np.random.default_rng(4)
    shape = _shape(body)
    root_pos, joint_rot = _random_pose(body, rng, 5, scale=0.3)
    fast = body.forward(shape, root_pos, joint_rot)
    full = body.forward(shape, root_pos, joint_rot, with_vertices=True)
    assert fast.hand_pos.shape == (5, 2, 21, 3) and fast.vertices is None
    assert np.abs(fast.hand_pos - full.hand_pos).max() < 1e-5
    tips = np.array([[VERTEX_IDS["smplx"][f"{s}{f}"] for f in
                      ("thumb", "index", "middle", "ring", "pinky")] for s in "lr"])
    assert np.abs(fast.hand_pos[:, :, 4::4] - full.vertices[:, tips]).max() < 1e-5
    name = body.joint_index
    for s, side in enumerate(("left", "right")):
        assert np.allclose(fast.hand_pos[:, s, 0], fast.joints[:, name(f"{side}_wrist")])
        for f, finger in enumerate(("thumb", "index", "middle", "ring", "pinky")):
            for k in (1, 2, 3):
                got = fast.hand_pos[:, s, 4 * f + k]
                assert np.allclose(got, fast.joints[:, name(f"{side}_{finger}{k}")])
    rest = body.forward(shape, np.zeros((1, 3)), rot.identity(1, len(body.joint_names)))
    wrist = rest.hand_pos[0, :, :1]
    reach = np.linalg.norm(rest.hand_pos[0] - wrist, axis=-1)
    assert np.all(reach[:, 4::4] > reach[:, [3, 7, 11, 15, 19]])  # tips beyond the last joints
    assert rest.hand_pos[0, 0, :, 0].min() > 0.5 and rest.hand_pos[0, 1, :, 0].max() < -0.5


def test_parts(body):
    pv, pj = body.part_of_vertex(), body.part_of_joint()
    assert pv.shape == (10475,) and pj.shape == (55,)
    assert pv.min() >= 0 and pj.min() >= 0 and set(pv) == set(range(len(CONTACT_PARTS)))
    part = {n: CONTACT_PARTS[pj[i]] for i, n in enumerate(body.joint_names)}
    assert part["left_knee"] == "left_shin" and part["left_hip"] == "left_thigh"
    assert part["right_index3"] == "right_hand" and part["jaw"] == "head"
    assert part["left_collar"] == "torso" and part["pelvis"] == "pelvis"
    rest = body.rest(body.default_shape())
    shin = rest.vertices[pv == CONTACT_PARTS.index("left_shin")]
    assert shin[:, 0].min() > 0 and -0.85 < shin[:, 2].mean() < -0.5


def test_fit_rig(body):
    rig = body.fit_rig()
    V, P = 10475, len(body.shape_labels)
    assert rig.landmark_weights.shape == (len(FIT_LANDMARKS), V)
    assert np.allclose(rig.landmark_weights.sum(1), 1.0)
    assert rig.landmark_bones.shape == (21,) and rig.hand_joints.shape == (2, 21)
    assert rig.tip_vertices.shape == (2, 5) and rig.fingers.shape == (30,)
    assert [body.joint_names[j] for j in rig.frozen] == ["jaw", "left_eye_smplhf",
                                                         "right_eye_smplhf"]
    assert [body.joint_names[j] for j in rig.shins] == ["left_knee", "right_knee"]
    assert rig.shape_low.shape == rig.shape_high.shape == (P,)
    shape = _shape(body, 7)
    joints, verts = rig.rest_points(shape)
    rest = body.rest(shape)
    assert joints.dtype == np.float64 and np.abs(joints - rest.joints).max() < 1e-5
    assert np.abs(verts - rest.vertices).max() < 1e-5
    points = rig.landmark_weights @ verts
    for i, name in enumerate(FIT_LANDMARKS):
        if name in body.joint_names:
            assert np.allclose(points[i], joints[body.joint_index(name)], atol=1e-9)
            assert rig.landmark_bones[i] == body.joint_index(name)
    heel = points[FIT_LANDMARKS.index("left_heel")]
    assert heel[2] < joints[body.joint_index("left_ankle"), 2]
    assert body.joint_names[rig.landmark_bones[FIT_LANDMARKS.index("left_heel")]] == "left_ankle"


def test_beta0_changes_height(body):
    P = len(body.shape_labels)
    heights = []
    for b in (-2.0, 0.0, 2.0):
        shape = np.zeros(P, np.float32)
        shape[0] = b
        heights.append(np.ptp(body.rest(shape).vertices[:, 2]))
    assert heights[0] < heights[1] - 0.05 and heights[2] > heights[1] + 0.05


def test_smplh_variant(model_dir):
    h = SmplxBody.load(model_dir, kind="smplh", num_betas=16)
    assert h.name == "smplh" and len(h.joint_names) == 52 and isinstance(h, BodyModel)
    assert h.joint_names[22] == "left_index1" and "jaw" not in h.joint_names
    assert len(h.shape_labels) == 16 and h.rest(h.default_shape()).vertices.shape == (6890, 3)
    rig = h.fit_rig()
    assert rig.frozen.shape == (0,) and rig.fingers.shape == (30,)
    rng = np.random.default_rng(6)
    root_pos, joint_rot = _random_pose(h, rng, 2)
    posed = h.forward(_shape(h), root_pos, joint_rot, with_vertices=True)
    assert posed.vertices.shape == (2, 6890, 3) and posed.hand_pos.shape == (2, 2, 21, 3)
    assert np.allclose(posed.joints[:, 0], root_pos, atol=1e-5)
