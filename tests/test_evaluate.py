"""Known-answer tests of the 4D HOI evaluation (hahoi_batch.evaluate)."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from hahoi_batch import evaluate as ev
from hahoi_batch.geometry import rotations as rot

FAST = {"samples": 2000}  # fewer surface samples keep the tests quick; the default is 10,000


@pytest.fixture(scope="module")
def gt(anny):
    from hahoi_batch.synth.motion import SynthSpec, generate

    return generate(
        SynthSpec.from_dict({"seed": 1, "motion": "lift", "object": "box", "frames": 12}), anny
    )


def _rigidly_moved(seq, angle=0.5, shift=(0.3, -0.2, 0.1)):
    """A copy of the sequence moved by a rotation about z and a translation (human and object)."""
    out = copy.deepcopy(seq)
    traj = out.trajectories["kinematic"]
    q = rot.from_axis_angle(np.array([0.0, 0.0, angle]))
    R, t = rot.to_matrix(q), np.asarray(shift)
    traj.body.root_pos = (traj.body.root_pos @ R.T + t).astype(np.float32)
    traj.body.joint_rot = traj.body.joint_rot.copy()
    traj.body.joint_rot[:, 0] = rot.multiply(q, traj.body.joint_rot[:, 0])
    traj.object.pos = (traj.object.pos @ R.T + t).astype(np.float32)
    traj.object.quat = rot.multiply(q, traj.object.quat).astype(np.float32)
    return out


def _similar_motion(motion: ev.PosedMotion, scale, R, t) -> ev.PosedMotion:
    """The motion under x -> scale R x + t (a uniformly scaled copy: not expressible as Anny params)."""
    q = rot.from_matrix(R)
    return ev.PosedMotion(
        num_frames=motion.num_frames,
        human_vertices=lambda frames: scale
        * np.asarray(motion.human_vertices(frames), np.float64)
        @ R.T
        + t,
        human_faces=motion.human_faces,
        object_vertices=scale * np.asarray(motion.object_vertices, np.float64),
        object_faces=motion.object_faces,
        object_pos=scale * motion.object_pos @ R.T + t,
        object_quat=rot.multiply(q, motion.object_quat),
    )


def test_sequence_against_itself_scores_zero(gt, anny):
    s = ev.evaluate_sequences(gt, gt, anny, **FAST)
    assert s.num_frames == 12 and s.scored_frames == 12
    for key in ("cd_h", "cd_o", "cd_c", "acc_h", "acc_o"):
        assert getattr(s, key) == pytest.approx(0.0, abs=1e-9), key
    assert s.pen == s.pen_gt and s.pen >= 0.0


@pytest.mark.parametrize("protocol", ["first-frame", "window"])
def test_rigidly_moved_copy_scores_zero_after_alignment(gt, anny, protocol):
    s = ev.evaluate_sequences(_rigidly_moved(gt), gt, anny, protocol=protocol, window=5, **FAST)
    for key in ("cd_h", "cd_o", "cd_c", "acc_h", "acc_o"):
        assert getattr(s, key) < 1e-3, key  # cm; float32 storage of the moved copy
    assert s.pen == pytest.approx(s.pen_gt, abs=1e-4)  # penetration is unchanged by a rigid motion


@pytest.mark.parametrize("protocol", ["first-frame", "window"])
def test_scaled_copy_scores_zero_after_alignment(gt, anny, protocol):
    motion = ev.motion_of_sequence(gt, anny)
    R = rot.to_matrix(rot.from_axis_angle(np.array([0.2, -0.4, 1.0])))
    pred = _similar_motion(motion, 1.3, R, np.array([1.0, 2.0, -0.5]))
    s = ev.evaluate_motion(pred, motion, protocol=protocol, window=4, **FAST)
    for key in ("cd_h", "cd_o", "cd_c", "acc_h", "acc_o"):
        assert getattr(s, key) == pytest.approx(0.0, abs=1e-6), key
    # Penetration is measured on the prediction as it is (metric frame): it scales with it.
    assert s.pen == pytest.approx(1.3 * s.pen_gt, rel=1e-6, abs=1e-9)


def test_object_errors_in_known_units(gt, anny):
    """Object jitter of +-1 cm per frame gives Acc-o = 4 cm/frame^2; a 5 cm offset shows in CD-o."""
    motion = ev.motion_of_sequence(gt, anny)
    T = motion.num_frames
    jitter = copy.copy(motion)
    jitter.object_pos = motion.object_pos + np.where(np.arange(T) % 2 == 0, 0.01, -0.01)[
        :, None
    ] * [1.0, 0.0, 0.0]
    s = ev.evaluate_motion(jitter, motion, **FAST)
    assert s.acc_o == pytest.approx(4.0, rel=1e-6)  # |(-1) - 2(+1) + (-1)| * 1 cm
    assert s.acc_h == pytest.approx(0.0, abs=1e-6) and s.cd_h == pytest.approx(0.0, abs=1e-6)
    offset = copy.copy(motion)
    offset.object_pos = motion.object_pos + [0.0, 0.0, 0.05]
    s = ev.evaluate_motion(offset, motion, **FAST)
    assert 3.0 < s.cd_o <= 10.0 + 1e-6  # <= 2 x 5 cm (each sample's moved twin is 5 cm away)
    assert s.acc_o == pytest.approx(0.0, abs=1e-6)
    assert 0.0 < s.cd_c < s.cd_o


def test_frame_stride_and_validation(gt, anny):
    s = ev.evaluate_sequences(gt, gt, anny, frame_stride=5, **FAST)
    assert s.scored_frames == 3  # frames 0, 5, 10
    with pytest.raises(ValueError, match="protocol"):
        ev.evaluate_sequences(gt, gt, anny, protocol="sliding")
    short = copy.deepcopy(gt)
    traj = short.trajectories["kinematic"]
    for track in (traj.body, traj.object):
        for name in ("root_pos", "joint_rot", "pos", "quat"):
            if hasattr(track, name):
                setattr(track, name, getattr(track, name)[:6])
    traj.frame_index = traj.frame_index[:6]
    with pytest.raises(ValueError, match="frames"):
        ev.evaluate_sequences(short, gt, anny)


def test_datasets_table_json_and_exit_codes(dataset_root, tmp_path, capsys):
    from hahoi_batch.dataset import open_dataset

    ds = open_dataset(dataset_root)
    result = ev.evaluate_datasets(ds, ds, frame_stride=8, samples=1000)
    assert [s.sequence_id for s in result.sequences] == ds.sequence_ids
    assert not result.missing and not result.errors
    for key in ("cd_h", "cd_o", "cd_c", "acc_h", "acc_o"):
        assert result.mean[key] == pytest.approx(0.0, abs=1e-9)
    table = ev.format_table(result)
    assert "| **mean** |" in table and "CD-h [cm]" in table and "Acc-o [cm/frame^2]" in table
    js = json.loads(json.dumps(ev.to_json(result)))
    assert js["units"]["acc_h"] == "cm/frame^2" and len(js["sequences"]) == len(ds)

    first = ds.sequence_ids[0]
    partial = ev.evaluate_datasets(
        ds.filter(lambda row: row["sequence_id"] == first), ds, frame_stride=50, samples=500
    )
    assert [s.sequence_id for s in partial.sequences] == [first]
    assert partial.missing == ds.sequence_ids[1:]

    assert ev.main_evaluate(tmp_path / "nothing", dataset_root) == 2
    assert "error:" in capsys.readouterr().err
    assert ev.main_evaluate(dataset_root, dataset_root, protocol="sliding") == 2


def test_main_evaluate_prints_json(dataset_root, capsys, monkeypatch):
    monkeypatch.setattr(ev, "MAX_SCORED_FRAMES", 2)  # score 2 frames per sequence: quick
    assert (
        ev.main_evaluate(dataset_root, dataset_root, protocol="window", window=10, as_json=True)
        == 0
    )
    js = json.loads(capsys.readouterr().out)
    assert js["protocol"] == "window" and js["window"] == 10
    assert all(s["scored_frames"] == 2 for s in js["sequences"])
    assert math.isclose(js["mean"]["cd_h"], 0.0, abs_tol=1e-9)


def test_compare_physics_scores_tau_phys_beside_tau0(anny, tmp_path):
    """Two sequences, one simulation-ready with a tau_phys whose object sits 3 cm off: only that
    one is compared, tau0 scores 0 and tau_phys' CD-o is a few cm, beyond the 2 cm tolerance."""
    from hahoi_batch.export.shard import DatasetWriter
    from hahoi_batch.structures import Simulation
    from hahoi_batch.synth.motion import SynthSpec, generate

    gt = []
    for seed in (1, 2):
        seq = generate(SynthSpec.from_dict({"seed": seed, "motion": "lift", "object": "box", "frames": 8}), anny)
        seq.source_uri, seq.source_sha256, seq.config_hash, seq.code_version = f"synth://{seed}", "0" * 64, "t", "t"
        gt.append(seq)
    pred = copy.deepcopy(gt)
    phys = copy.deepcopy(pred[0].trajectories["kinematic"])
    phys.kind = "physics"
    phys.object.pos = (phys.object.pos + np.float32([0.03, 0.0, 0.0])).astype(np.float32)
    pred[0].trajectories["physics"] = phys
    pred[0].simulation = Simulation(status="success", reason=None, controller="mpc", engine="mujoco")
    for name, seqs in (("gt", gt), ("pred", pred)):
        writer = DatasetWriter.create(tmp_path / name, anny, shard_size=4)
        with writer.shard(0) as shard:
            for seq in seqs:
                shard.add(seq)
        writer.finalize()
    cmp = ev.compare_physics(tmp_path / "pred", tmp_path / "gt", samples=2000)
    assert cmp["scored"] == 2 and cmp["sim_ready"] == 1
    (row,) = cmp["sequences"]
    assert row["sequence_id"] == pred[0].sequence_id
    assert row["cd_h_tau0"] == pytest.approx(0.0, abs=1e-6) and row["cd_o_tau0"] == pytest.approx(0.0, abs=1e-6)
    assert row["cd_h_phys"] == pytest.approx(0.0, abs=1e-6) and 2.0 < row["cd_o_phys"] < 6.0
    assert cmp["within_tolerance"] is False
    assert "simulation-ready 1/2" in ev.format_physics(cmp) and "NOT within" in ev.format_physics(cmp)


def test_compare_refinement_scores_coarse_beside_kinematic(anny, tmp_path, capsys, monkeypatch):
    """Two sequences, one with a coarse trajectory (tau0) whose object sits 3 cm off the ground
    truth: only that one is compared; with refinement (kinematic = ground truth) scores 0, without
    it CD-o is a few cm. The CLI prints one table with both rows; --kind coarse scores tau0 alone."""
    from hahoi_batch.cli import main
    from hahoi_batch.export.shard import DatasetWriter
    from hahoi_batch.synth.motion import SynthSpec, generate

    gt = []
    for seed in (1, 2):
        seq = generate(SynthSpec.from_dict({"seed": seed, "motion": "lift", "object": "box", "frames": 8}), anny)
        seq.source_uri, seq.source_sha256, seq.config_hash, seq.code_version = f"synth://{seed}", "0" * 64, "t", "t"
        gt.append(seq)
    pred = copy.deepcopy(gt)
    coarse = copy.deepcopy(pred[0].trajectories["kinematic"])
    coarse.kind = "coarse"
    coarse.object.pos = (coarse.object.pos + np.float32([0.03, 0.0, 0.0])).astype(np.float32)
    pred[0].trajectories["coarse"] = coarse
    for name, seqs in (("gt", gt), ("pred", pred)):
        writer = DatasetWriter.create(tmp_path / name, anny, shard_size=4)
        with writer.shard(0) as shard:
            for seq in seqs:
                shard.add(seq)
    cmp = ev.compare_refinement(tmp_path / "pred", tmp_path / "gt", samples=2000)
    assert cmp["with_coarse"] == 1 and cmp["compared"] == 1 and not cmp["errors"]
    (row,) = cmp["sequences"]
    assert row["sequence_id"] == pred[0].sequence_id
    assert 2.0 < row["coarse"]["cd_o"] < 6.0 and row["coarse"]["cd_h"] == pytest.approx(0.0, abs=1e-6)
    assert all(row["kinematic"][k] == pytest.approx(0.0, abs=1e-6) for k in ("cd_h", "cd_o", "cd_c", "acc_h", "acc_o"))
    assert cmp["mean"]["coarse"] == row["coarse"] and cmp["mean"]["kinematic"] == row["kinematic"]
    table = ev.format_refinement(cmp)
    assert "| without contact refinement (coarse) |" in table and "| with (kinematic) |" in table
    assert "CD-h [cm]" in table and "Acc-o [cm/frame^2]" in table and "Pen [cm]" in table

    monkeypatch.setattr(ev, "MAX_SCORED_FRAMES", 2)  # the CLI uses 10,000 samples: score 2 frames
    assert main(["evaluate", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--refinement"]) == 0
    out = capsys.readouterr().out
    assert "contact refinement: 1/1" in out and out.count("| with (kinematic) |") == 1 and "| without contact refinement (coarse) |" in out
    assert main(["evaluate", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--refinement", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["compared"] == 1
    # no sequence of the ground truth has a coarse trajectory: nothing to compare
    assert main(["evaluate", str(tmp_path / "gt"), "--gt", str(tmp_path / "gt"), "--refinement"]) == 1
    assert "contact refinement: 0/0" in capsys.readouterr().out
    # --kind coarse scores tau0; the sequence without one is listed as not scored
    assert main(["evaluate", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--kind", "coarse", "--json"]) == 1
    js = json.loads(capsys.readouterr().out)
    assert js["kind"] == "coarse" and [s["sequence_id"] for s in js["sequences"]] == [pred[0].sequence_id]
    assert js["sequences"][0]["cd_o"] > 2.0 and "no 'coarse' trajectory" in js["errors"][pred[1].sequence_id]
