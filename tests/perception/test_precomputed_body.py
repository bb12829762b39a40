"""Precomputed world-grounded SMPL-X parameters (GVHMR / WHAM style): read from .npz and .pt, the
body and the camera re-expressed in our world, checked against smplx's own LBS and a known camera."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from smplx.lbs import lbs

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.perception.precomputed_body import load_smpl_world_params
from hahoi_batch.stages.human import human_from_params
from hahoi_batch.video import InputError

T, W, H = 30, 640, 480
K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def _camera():
    """World-to-camera (R, t) of an OpenCV camera at (0.5, 1.3, 3.5) in a y-up world, looking at
    (0, 0.9, 0)."""
    centre, target = np.array([0.5, 1.3, 3.5]), np.array([0.0, 0.9, 0.0])
    f = (target - centre) / np.linalg.norm(target - centre)
    d = np.array([0.0, -1.0, 0.0]) - f * -f[1]
    d /= np.linalg.norm(d)
    R = np.stack([np.cross(d, f), d, f])
    return R, -R @ centre


@pytest.fixture(scope="module")
def clip(smplx_body):
    """SMPL-X parameters of a squat in a y-up world, turning about gravity and walking along x, the
    in-camera parameters of the camera above, and the true joints in that world (smplx's LBS)."""
    body = smplx_body
    t = np.arange(T) / 30.0
    bend = 0.5 * (1 - np.cos(2 * np.pi * t / 1.0))
    pose = np.zeros((T, 21, 3))
    for k, sign in ((0, 1), (1, -1)):  # left_hip / right_hip = joints 1 / 2 (body_pose 0 / 1)
        pose[:, k, 0] = -1.0 * bend
        pose[:, 3 + k, 0] = 1.5 * bend  # knees
        pose[:, 15 + k, 2] = sign * -1.1  # shoulders: arms down
    betas = np.array([0.5, -0.3] + [0.0] * 8)
    go = np.stack([np.zeros(T), 0.4 + 0.3 * t, np.zeros(T)], 1)  # yaw about y (up)
    m = body._t
    v_shaped = body._v_template + body._shapedirs @ betas
    j0 = (body._J_regressor @ v_shaped)[0]
    low = (v_shaped[:, 1] - j0[1]).min()
    transl = np.stack([0.2 * t, -low - 0.2 * bend - j0[1], np.zeros(T)], 1)  # pelvis ~ leg length above y = 0
    full = np.concatenate([go[:, None], pose, np.zeros((T, 33, 3))], axis=1)  # 55 joints
    with torch.no_grad():
        verts, joints = lbs(torch.tensor(betas[None], dtype=m["shapedirs"].dtype).expand(T, -1),
                            torch.tensor(full.reshape(T, -1), dtype=m["shapedirs"].dtype), m["v_template"],
                            m["shapedirs"], m["posedirs"], m["J_regressor"], m["parents"], m["weights"])
    joints = joints.numpy().astype(np.float64) + transl[:, None]
    verts = verts.numpy().astype(np.float64) + transl[:, None]
    R, tc = _camera()
    Rw = rot.to_matrix(rot.from_axis_angle(go))
    cam_orient = rot.to_axis_angle(rot.from_matrix(R @ Rw))
    cam_transl = (j0 + transl) @ R.T + tc - j0
    arrays = dict(global_orient=go, body_pose=pose.reshape(T, 63), betas=np.tile(betas, (T, 1)), transl=transl,
                  incam_global_orient=cam_orient, incam_transl=cam_transl, K=K)
    return arrays, joints, verts, (R, tc)


def _project(x, K):
    return x[..., :2] / x[..., 2:] * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]


def test_body_and_camera_match_the_parameters(smplx_body, clip, tmp_path):
    arrays, joints, verts, (R, tc) = clip
    np.savez(tmp_path / "params.npz", **arrays)
    params = load_smpl_world_params(tmp_path / "params.npz", T)
    result = human_from_params(params, smplx_body, K[[0, 1, 0, 1], [0, 1, 2, 2]], np.arange(T) / 30.0, W, H)
    body, cam = result.body, result.camera
    # The camera sees our world's body where the true camera sees the true body.
    ours = np.einsum("tij,tkj->tki", cam.world_to_camera[:, :, :3], body.joint_pos) + cam.world_to_camera[:, None, :, 3]
    truth = joints[:, :55] @ R.T + tc
    assert np.abs(_project(ours, K) - _project(truth, K)).max() < 0.5  # px
    np.testing.assert_allclose(cam.intrinsics[0], [600, 600, 320, 240])
    # Our world is z-up with the floor (y = 0 there) at z = 0, origin under the first pelvis (the
    # scripted squat itself dips its feet a few cm below y = 0: that stays as it is). The floor is
    # the median of the stance soles, and which of the squat's frames count as stance (speed over
    # 0.2 s) moves it by about a centimetre.
    posed = smplx_body.forward(body.shape, body.root_pos, body.joint_rot, with_vertices=True)
    assert abs(posed.vertices[..., 2].min() - (verts[..., 1].min())) < 0.015
    assert np.abs(body.root_pos[0, :2]).max() < 1e-4
    assert np.all(posed.joints[:, smplx_body.joint_index("head"), 2] > posed.joints[:, 0, 2])
    # Rigidly the same motion: pelvis-relative joint distances agree.
    d_ours = np.linalg.norm(body.joint_pos - body.joint_pos[:, :1], axis=-1)
    d_true = np.linalg.norm(joints[:, :55] - joints[:, :1], axis=-1)
    assert np.abs(d_ours - d_true).max() < 1e-3
    assert result.qc["source"] == "precomputed_smpl"
    assert result.qc["below_ground_max_m"] == pytest.approx(max(0.0, -verts[..., 1].min()), abs=0.015)  # as the floor above


def test_gvhmr_results_file(smplx_body, clip, tmp_path):
    arrays = clip[0]
    t = lambda k: torch.tensor(arrays[k], dtype=torch.float32)  # noqa: E731
    torch.save({"smpl_params_global": {k: t(k) for k in ("global_orient", "body_pose", "betas", "transl")},
                "smpl_params_incam": {"global_orient": t("incam_global_orient"), "transl": t("incam_transl"),
                                      "body_pose": t("body_pose"), "betas": t("betas")},
                "K_fullimg": torch.tensor(np.tile(K, (T, 1, 1)), dtype=torch.float32)}, tmp_path / "hmr4d_results.pt")
    a = load_smpl_world_params(tmp_path / "hmr4d_results.pt", T)
    np.savez(tmp_path / "p.npz", **arrays)
    b = load_smpl_world_params(tmp_path / "p.npz", T)
    np.testing.assert_allclose(a.transl, b.transl, atol=1e-6)
    np.testing.assert_allclose(a.intrinsics, b.intrinsics, atol=1e-4)
    np.testing.assert_allclose(a.cam_orient, b.cam_orient, atol=1e-6)


@pytest.mark.parametrize("change,message", [
    (lambda a: a.pop("incam_transl"), "missing 'incam_transl' (the in-camera parameters place the camera)"),
    (lambda a: a.update(transl=a["transl"][:-1]), "'transl' has 29 frames, the video 30"),
    (lambda a: a.update(body_pose=a["body_pose"][:, :60]), "'body_pose' has 60 values per frame, expected 63 or 69 or 72"),
    (lambda a: a.update(global_orient=np.full((T, 3), np.nan)), "'global_orient' has NaN"),
    (lambda a: a.update(K=np.zeros((2, 2))), "'K' must be (3, 3)"),
])
def test_bad_parameter_files(clip, tmp_path, change, message):
    arrays = dict(clip[0])
    change(arrays)
    np.savez(tmp_path / "p.npz", **arrays)
    with pytest.raises(InputError) as e:
        load_smpl_world_params(tmp_path / "p.npz", T)
    assert message in str(e.value) and str(tmp_path / "p.npz") in str(e.value)


def test_unreadable_files_and_wrong_body(anny, clip, tmp_path):
    (tmp_path / "w.pkl").write_bytes(b"\x80\x04")
    with pytest.raises(InputError, match="pickle files are not read"):
        load_smpl_world_params(tmp_path / "w.pkl", T)
    (tmp_path / "bad.pt").write_bytes(b"not a tensor file")
    with pytest.raises(InputError, match="not a readable tensor file"):
        load_smpl_world_params(tmp_path / "bad.pt", T)
    with pytest.raises(InputError, match="not found"):
        load_smpl_world_params(tmp_path / "none.npz", T)
    np.savez(tmp_path / "p.npz", **clip[0])
    params = load_smpl_world_params(tmp_path / "p.npz", T)
    with pytest.raises(InputError, match="need body_model smplx or smplh, not 'anny'"):
        human_from_params(params, anny, np.array([600.0, 600, 320, 240]), np.arange(T) / 30.0, W, H)
