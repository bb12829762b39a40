"""The BEHAVE 30 fps loader on a small generated fixture in BEHAVE's layout (no SMPL-H files)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from hahoi_batch import behave
from hahoi_batch.geometry import rotations as rot

T = 7
BOX_EXTENTS = (0.6, 0.3, 0.2)
BOX_OFFSET = np.array([0.05, -0.02, 0.1])  # template file not centred: the loader must centre it


def _write_sequence(seq_dir, rng, frame_times=None, info=None):
    seq_dir.mkdir(parents=True)
    times = np.array(
        frame_times if frame_times is not None else [f"t{i:04d}.000" for i in range(T)]
    )
    n = len(times)
    np.savez(
        seq_dir / "smpl_fit_all.npz",
        poses=rng.normal(0.0, 0.2, (n, 156)).astype(np.float32),
        betas=rng.normal(0.0, 1.0, (n, 10)).astype(np.float32),
        trans=rng.normal(0.0, 0.5, (n, 3)).astype(np.float32),
        frame_times=times,
    )
    np.savez(
        seq_dir / "object_fit_all.npz",
        angles=rng.normal(0.0, 1.0, (n, 3)).astype(np.float32),
        trans=rng.normal(0.0, 0.5, (n, 3)).astype(np.float32),
        frame_times=times,
    )
    if info is not None:
        (seq_dir / "info.json").write_text(json.dumps(info), encoding="utf-8")


@pytest.fixture
def behave_root(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "behave"
    _write_sequence(
        root / "sequences" / "Date03_Sub03_boxlong", rng, info={"gender": "male", "cat": "boxlong"}
    )
    _write_sequence(root / "sequences" / "Date01_Sub01_boxlong_hand", rng)
    box = trimesh.creation.box(BOX_EXTENTS)
    box.apply_translation(BOX_OFFSET)
    (root / "objects" / "boxlong").mkdir(parents=True)
    box.export(root / "objects" / "boxlong" / "boxlong_f1000.ply")
    return root


def test_sequences_splits_and_names(behave_root):
    ds = behave.open_behave(behave_root)
    assert ds.sequence_names == ["Date01_Sub01_boxlong_hand", "Date03_Sub03_boxlong"]
    assert ds.split("test") == ["Date03_Sub03_boxlong"]
    assert ds.split("train") == ["Date01_Sub01_boxlong_hand"]
    assert behave.object_name_of("Date01_Sub01_boxlong_hand") == "boxlong"
    # The unpacked behave-30fps-params-v1 folder (sequences directly under the root) works too.
    flat = behave.open_behave(behave_root / "sequences", objects_dir=behave_root / "objects")
    assert flat.sequence_names == ds.sequence_names


def test_load_reads_parameters_and_centred_template(behave_root):
    ds = behave.open_behave(behave_root)
    seq = ds.load("Date03_Sub03_boxlong")
    assert seq.num_frames == T and seq.split == "test" and seq.fps == 30.0
    assert seq.gender == "male" and seq.object_name == "boxlong"
    assert seq.poses.shape == (T, 156) and seq.betas.shape == (T, 10) and seq.trans.shape == (T, 3)
    assert seq.object_angles.shape == (T, 3) and seq.object_trans.shape == (T, 3)
    assert seq.frame_times[0] == "t0000.000"
    np.testing.assert_allclose(seq.template_vertices.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.ptp(seq.template_vertices, axis=0), BOX_EXTENTS, atol=1e-6)
    mesh = seq.object_mesh()
    assert mesh.category == "boxlong" and mesh.faces.shape == (12, 3)
    assert ds.load("Date01_Sub01_boxlong_hand").gender is None


def test_object_pose_in_behave_and_zup_frames(behave_root):
    seq = behave.open_behave(behave_root).load("Date03_Sub03_boxlong")
    # BEHAVE (tools/parse_obj_pose.py): v_world = v_centred @ R(angle)^T + trans, camera frame.
    R = rot.to_matrix(rot.from_axis_angle(seq.object_angles.astype(np.float64)))
    expected = (
        np.einsum("tij,vj->tvi", R, seq.template_vertices.astype(np.float64))
        + seq.object_trans[:, None]
    )
    np.testing.assert_allclose(seq.object_vertices(zup=False), expected, atol=1e-5)
    zup = seq.object_vertices()
    np.testing.assert_allclose(zup, expected @ behave.BEHAVE_TO_ZUP.T, atol=1e-5)
    pos, quat = seq.object_pose()
    np.testing.assert_allclose(pos, seq.object_trans @ behave.BEHAVE_TO_ZUP.T, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(seq.object_vertices(frames=[2, 4]), zup[[2, 4]])


def test_zup_rotation():
    M = behave.BEHAVE_TO_ZUP
    np.testing.assert_allclose(M @ M.T, np.eye(3))
    assert np.linalg.det(M) == pytest.approx(1.0)
    np.testing.assert_allclose(M @ [0.0, -1.0, 0.0], [0.0, 0.0, 1.0])  # camera up (-y) -> +z
    np.testing.assert_allclose(M @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])  # viewing direction -> +y


def test_frame_times_are_matched_between_files(tmp_path):
    rng = np.random.default_rng(1)
    root = tmp_path / "b"
    seq_dir = root / "sequences" / "Date02_Sub02_boxlong"
    _write_sequence(seq_dir, rng)
    with np.load(seq_dir / "object_fit_all.npz") as obj:
        keep = [0, 2, 3, 6]
        np.savez(
            seq_dir / "object_fit_all.npz",
            angles=obj["angles"][keep],
            trans=obj["trans"][keep],
            frame_times=obj["frame_times"][keep],
        )
    box = trimesh.creation.box(BOX_EXTENTS)
    (root / "objects" / "boxlong").mkdir(parents=True)
    box.export(root / "objects" / "boxlong" / "boxlong_f1000.ply")
    seq = behave.open_behave(root).load("Date02_Sub02_boxlong")
    assert list(seq.frame_times) == ["t0000.000", "t0002.000", "t0003.000", "t0006.000"]
    assert seq.poses.shape == (4, 156) and seq.object_trans.shape == (4, 3)


def test_clear_errors(behave_root, tmp_path):
    ds = behave.open_behave(behave_root)
    seq = ds.load("Date03_Sub03_boxlong")
    models = tmp_path / "models"
    models.mkdir()
    with pytest.raises(FileNotFoundError, match="SMPLH_MALE.npz"):
        seq.smplh_vertices(models)
    with pytest.raises(FileNotFoundError, match="mano.is.tue.mpg.de"):
        behave.find_smplh_model(models, "female")
    with pytest.raises(behave.BehaveError, match="gender"):
        ds.load("Date01_Sub01_boxlong_hand").smplh_vertices(models)
    (behave_root / "objects" / "boxlong" / "boxlong_f1000.ply").unlink()
    with pytest.raises(behave.BehaveError, match="boxlong_f1000.ply"):
        ds.load("Date03_Sub03_boxlong")
    with pytest.raises(behave.BehaveError, match="no such sequence"):
        ds.load("Date09_Sub01_stool")
    (behave_root / "sequences" / "Date03_Sub03_boxlong" / "object_fit_all.npz").unlink()
    with pytest.raises(behave.BehaveError, match="object_fit_all.npz: missing"):
        ds.load("Date03_Sub03_boxlong")


def test_smplh_model_files_are_found_in_known_layouts(tmp_path):
    (tmp_path / "smplh" / "female").mkdir(parents=True)
    (tmp_path / "smplh" / "female" / "model.npz").write_bytes(b"")
    assert (
        behave.find_smplh_model(tmp_path, "female") == tmp_path / "smplh" / "female" / "model.npz"
    )
    (tmp_path / "SMPLH_male.pkl").write_bytes(b"")
    assert behave.find_smplh_model(tmp_path, "male") == tmp_path / "SMPLH_male.pkl"


def test_posing_smplh_matches_smplx_and_refuses_pickles(tmp_path):
    """BEHAVE's SMPL-H posing (our SmplxBody, no pickle) gives smplx.SMPLH's vertices, on a
    synthetic model file in SMPL-H's layout; a .pkl model is refused."""
    import smplx
    import torch

    from hahoi_batch.synth.smplx_model import write_smplx_model

    path = write_smplx_model(tmp_path / "SMPLH_MALE.npz", kind="smplh", gender="male")
    rng = np.random.default_rng(0)
    T = 5
    poses, trans = rng.normal(0, 0.3, (T, 156)), rng.normal(0, 0.5, (T, 3))
    betas = np.tile(rng.normal(0, 1.0, 10), (T, 1))
    betas[3:] += 0.5  # two shapes in one call
    ours = behave.load_smplh(tmp_path, "male").vertices(poses, betas, trans)
    ref = smplx.SMPLH(model_path=str(path), ext="npz", use_pca=False, flat_hand_mean=True, num_betas=10)
    t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        v = ref(global_orient=t(poses[:, :3]), body_pose=t(poses[:, 3:66]), left_hand_pose=t(poses[:, 66:111]),
                right_hand_pose=t(poses[:, 111:]), betas=t(betas), transl=t(trans)).vertices.numpy()
    assert np.abs(ours - v).max() < 1e-4
    (tmp_path / "pkl").mkdir()
    (tmp_path / "pkl" / "SMPLH_male.pkl").write_bytes(b"\x80\x04")
    with pytest.raises(ValueError, match="pkl model files are not read"):
        behave.load_smplh(tmp_path / "pkl", "male")
