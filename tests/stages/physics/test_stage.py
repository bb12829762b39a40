"""The physics stage end to end on the CPU: the physics trajectory and QC figures of a success,
failed and infeasible projections marked not simulation-ready (no physics trajectory, a reason,
no exception), the written dataset (sim_ready, replay record, USD flag, reader filter, inspect,
export), the PPO path on Warp's CPU device, the ``hahoi-batch physics`` command."""

from __future__ import annotations

import numpy as np
import pytest

from hahoi_batch.dataset import replay
from hahoi_batch.export.shard import DatasetWriter
from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.ppo import Budget
from hahoi_batch.geometry.resample import bracket as _bracket
from hahoi_batch.geometry.resample import resample_linear, resample_nearest, resample_quat
from hahoi_batch.stages.physics.stage import project, project_with_reports
from hahoi_batch.structures import TRACKER_MODES
from hahoi_batch.synth.motion import SynthSpec, generate
from hahoi_batch.validate import validate

MPC = PhysicsConfig.model_validate({"controller": "mpc"})  # the defaults (48 samples, 8 elites)
LENIENT = {"termination": {"max_body_error": 5.0, "max_object_error": 5.0, "min_root_height": 0.0}}
PPO = PhysicsConfig.model_validate(
    {"ppo": {"num_envs": 2, "actor_hidden": [32], "critic_hidden": [32], "minibatch_size": 8, "epochs": 1}, **LENIENT}
)


def _sequence(anny, motion="lift", frames=20, seed=1, fps=30.0):
    seq = generate(SynthSpec.from_dict({"seed": seed, "motion": motion, "object": "box", "frames": frames, "fps": fps}), anny)
    seq.source_uri = f"synth://{seq.sequence_id}"
    seq.source_sha256 = "0" * 64
    seq.config_hash = "test"
    seq.code_version = "test"
    return seq


@pytest.fixture(scope="module")
def projected(anny):
    """A 40-frame lift that the mpc controller tracks, one it cannot (object error bound 1 mm) and
    a 1-frame reference (infeasible)."""
    ok = _sequence(anny, "lift", 40, 1)
    strict = MPC.model_copy(update={"termination": MPC.termination.model_copy(update={"max_object_error": 0.001})})
    (good,), (good_rep,) = project_with_reports([ok], anny, MPC)
    (bad,), (bad_rep,) = project_with_reports([_sequence(anny, "carry", 20, 2)], anny, strict)
    short = _sequence(anny, "lift", 2, 5)
    for traj in short.trajectories.values():  # cut to one frame
        _first_frame(traj, 2)
    (none,), (none_rep,) = project_with_reports([short], anny, MPC)
    return {"success": (ok, good, good_rep), "failed": (None, bad, bad_rep), "infeasible": (short, none, none_rep)}


def _first_frame(obj, T: int) -> None:
    """Cut every (T, ...) array of a dataclass tree to its first row, in place."""
    import dataclasses

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            _first_frame(v, T)
        elif isinstance(v, np.ndarray) and v.ndim and v.shape[0] == T:
            setattr(obj, f.name, v[:1])


def _unit(q):
    return np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-4)


def test_physics_trajectory_of_a_success(projected, anny):
    seq, res, rep = projected["success"]
    parts = list(anny.contact_parts)
    hands = [parts.index("left_hand"), parts.index("right_hand")]
    assert "physics" not in seq.trajectories and "physics_success" not in seq.qc  # input untouched
    assert rep["physics_success"] and res.sim_ready and res.simulation.status == "success"
    kin, phys = res.trajectories["kinematic"], res.trajectories["physics"]
    T = kin.num_frames
    assert phys.kind == "physics" and phys.num_frames == T
    np.testing.assert_array_equal(phys.frame_index, kin.frame_index)
    np.testing.assert_array_equal(phys.source_time, kin.source_time)
    assert phys.camera is kin.camera
    b = phys.body
    assert b.joint_rot.shape == kin.body.joint_rot.shape and b.joint_pos.shape == kin.body.joint_pos.shape
    assert b.hand_pos.shape == (T, 2, 21, 3) and phys.object.pos.shape == (T, 3)
    assert _unit(b.root_quat) and _unit(b.joint_rot) and _unit(phys.object.quat)
    assert all(np.isfinite(a).all() for a in (b.root_pos, b.joint_pos, phys.object.pos))
    assert (phys.object.mode == TRACKER_MODES.index("simulated")).all() and (phys.object.health == 1.0).all()
    assert phys.contacts.shape == kin.contacts.shape and phys.contacts.dtype == bool
    others = np.ones(len(parts), dtype=bool)
    others[hands] = False
    assert not phys.contacts[:, others].any()  # only the hands are sensed
    assert phys.contacts[:, hands].any()  # the lift holds the box
    # frame 0 is the reset state: the reference, up to the humanoid's reduction of the skeleton
    np.testing.assert_allclose(b.root_pos[0], kin.body.root_pos[0], atol=1e-4)
    np.testing.assert_allclose(phys.object.pos[0], kin.object.pos[0], atol=1e-4)
    assert np.linalg.norm(b.joint_pos[0] - kin.body.joint_pos[0], axis=-1).mean() < 0.03
    qc = res.qc
    assert qc["physics_success"] is True and 0 <= qc["physics_body_error"] < 0.15 and qc["physics_object_error"] >= 0
    for key in ("contact_persistence", "foot_skating_m_per_frame", "penetration_max_m", "rollout_seconds", "feasibility_residual_median"):
        assert key in rep
    sim = res.simulation
    assert sim.controller == "mpc" and sim.engine == "mujoco" and sim.model_mjb.size > 1000
    assert sim.controls.shape == (T - 1, 72) and sim.initial_state.ndim == 1 and sim.substeps == MPC.sim.substeps


def test_failed_and_infeasible_are_not_sim_ready(projected):
    for status in ("failed", "infeasible"):
        _, res, rep = projected[status]
        assert not res.sim_ready and "physics" not in res.trajectories
        assert res.simulation.status == status and res.qc["physics_success"] is False
        assert rep["physics_success"] is False and rep["failure"] == res.simulation.reason
    assert "object error" in projected["failed"][1].simulation.reason
    assert "1 frame" in projected["infeasible"][1].simulation.reason


def test_written_dataset_marks_sim_ready_and_replays(projected, anny, tmp_path, capsys):
    import mujoco
    from pxr import Usd

    from hahoi_batch.cli import main
    from hahoi_batch.dataset import open_dataset, replay
    from hahoi_batch.inspect import inspect_dataset
    from hahoi_batch.stages.physics.mjcf import build_humanoid_mjcf

    out = [projected[k][1] for k in ("success", "failed", "infeasible")]
    root = tmp_path / "ds"
    writer = DatasetWriter.create(root, anny, shard_size=4)
    with writer.shard(0) as shard:
        for seq in sorted(out, key=lambda s: s.sequence_id):
            shard.add(seq)
    writer.finalize()
    report = validate(root)
    assert report.ok, report.lines()
    ds = open_dataset(root)
    good, bad, none = (s.sequence_id for s in out)
    assert ds.info(good)["kinds"] == ["kinematic", "physics"] and ds.info(good)["sim_ready"] is True
    assert ds.info(good)["scene_trajectory"] == "physics" and ds.info(good)["physics_failure"] is None
    for sid in (bad, none):
        info = ds.info(sid)
        assert info["kinds"] == ["kinematic"] and info["sim_ready"] is False and info["scene_trajectory"] == "kinematic"
        assert info["physics_failure"]
    assert ds.filter(sim_ready=True).sequence_ids == [good]
    # the USD scene says what it animates
    for sid, ready in ((good, True), (bad, False)):
        stage = Usd.Stage.Open(str(root / "shards" / "shard-00000" / ds.info(sid)["scene"]))
        world = stage.GetDefaultPrim()
        assert world.GetAttribute("hahoi:sim_ready").Get() is ready
        assert world.GetAttribute("hahoi:trajectory_kind").Get() == ("physics" if ready else "kinematic")
    # replaying the stored PD targets from the stored state gives tau_phys back (links within 1 mm)
    sim = ds.simulation(good)
    assert sim.mujoco_version == mujoco.__version__
    qpos = replay(sim)
    stored = ds.load_sequence(good).trajectories["physics"]
    assert qpos.shape[0] == stored.num_frames
    _, spec = build_humanoid_mjcf(anny, stored.body.shape)
    m = sim.mj_model()
    d = mujoco.MjData(m)
    worst = 0.0
    for t in range(len(qpos)):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        worst = max(worst, float(np.abs(d.xpos[1 : spec.num_links + 1] - stored.body.joint_pos[t, spec.link_bone]).max()))
    assert worst < 1e-3
    np.testing.assert_allclose(qpos[:, -7:-4], stored.object.pos, atol=1e-3)
    # inspect and export say it too
    text = inspect_dataset(root)
    assert "simulation-ready: 1/3" in text and "not ready x1" in text
    assert main(["export", str(root), "--format", "protomotions", "--out", str(tmp_path / "pm")]) == 0
    err = capsys.readouterr().err
    assert "skipped 2 sequences that are not simulation-ready" in err
    assert sorted(p.name.split(".")[0] for p in (tmp_path / "pm").iterdir()) == [good, good]


def test_bracket_of_one_sample():
    i0, i1, w = _bracket(np.array([0.0]), np.array([0.0, 0.5]))
    assert i0.tolist() == i1.tolist() == [0, 0] and w.tolist() == [0.0, 0.0]
    np.testing.assert_allclose(resample_linear(np.array([0.0]), np.ones((1, 3)), np.array([0.0, 1.0])), np.ones((2, 3)))


def test_ppo_path_trains_a_batch_of_sequences(anny):
    """The paper's controller (PPO on Newton worlds, Warp's cpu device) through the same stage, on
    two sequences of different lengths and body shapes in one Newton model."""
    seqs = [_sequence(anny, "lift", 12, 1), _sequence(anny, "carry", 16, 2)]
    assert not np.allclose(seqs[0].trajectories["kinematic"].body.shape, seqs[1].trajectories["kinematic"].body.shape)
    out, reps = project_with_reports(seqs, anny, PPO, budget=Budget(iterations=2))
    for res, rep, seq in zip(out, reps, seqs):
        assert rep["controller"] == "ppo" and rep["iterations"] == 2 and rep["worlds"] == 4  # 2 per sequence
        assert rep["env_steps"] == 4 * PPO.ppo.horizon * 2
        assert res.sequence_id == seq.sequence_id
        assert res.simulation.controller == "ppo" and res.simulation.engine == "newton"
        assert res.sim_ready == rep["physics_success"] and ("physics" in res.trajectories) == rep["physics_success"]
        # the replay record: the same world for MuJoCo's C engine, the first state, the policy's PD targets
        sim = res.simulation
        assert sim.model_mjb.size and sim.controls.shape == (rep["control_frames"] - 1, sim.mj_model().nu)
        assert sim.qpos.shape == (rep["control_frames"], sim.mj_model().nq)  # what MuJoCo Warp simulated
        qpos = replay(sim)
        kin = seq.trajectories["kinematic"]
        np.testing.assert_allclose(qpos[0, :3], kin.body.root_pos[0], atol=1e-4)
        np.testing.assert_allclose(sim.qpos[0], qpos[0], atol=1e-5)
        # the C engine replays the same controls from the same state close to MuJoCo Warp's
        # trajectory over the first steps (contact makes longer horizons chaotic)
        np.testing.assert_allclose(qpos[:4, :3], sim.qpos[:4, :3], atol=0.01)
    assert [r["control_frames"] for r in reps] == [12, 16]


def test_resampling_helpers():
    t = np.arange(5) / 10.0
    x = np.arange(10, dtype=np.float64).reshape(5, 2)
    np.testing.assert_allclose(resample_linear(t, x, t), x)
    np.testing.assert_allclose(resample_linear(t, x, [0.05]), [[1.0, 2.0]])
    angles = np.linspace(0.0, 1.0, 5)
    q = np.stack([np.zeros(5), np.zeros(5), np.sin(angles / 2), np.cos(angles / 2)], axis=1)
    mid = resample_quat(t, q, np.array([0.05]))
    np.testing.assert_allclose(mid[0], [0, 0, np.sin(0.125 / 2), np.cos(0.125 / 2)], atol=1e-9)
    assert resample_nearest(t, np.array([0, 1, 0, 1, 1], dtype=bool), np.array([0.12, 0.19])).tolist() == [True, False]


def test_project_resamples_other_frame_rates(anny):
    seq = _sequence(anny, "lift", 16, 3, fps=20.0)
    (res,) = project([seq], anny, PhysicsConfig.model_validate({**MPC.model_dump(), **LENIENT}))
    phys = res.trajectories["physics"]
    assert phys.num_frames == 16 and _unit(phys.body.joint_rot)
    np.testing.assert_allclose(phys.body.root_pos[0], seq.trajectories["kinematic"].body.root_pos[0], atol=1e-4)


def test_cli_physics_writes_both_kinds(anny, tmp_path, capsys):
    from hahoi_batch.cli import main
    from hahoi_batch.dataset import open_dataset

    root = tmp_path / "src"
    writer = DatasetWriter.create(root, anny, shard_size=2)
    with writer.shard(0) as shard:
        shard.add(_sequence(anny, "lift", 12, 4))
    assert main(["physics", str(tmp_path / "missing")]) == 2
    # one shard directory as input, the default output ROOT-physics, the CPU controller
    rc = main(["physics", str(root / "shards" / "shard-00000")])
    out = tmp_path / "src-physics"
    text = capsys.readouterr().out
    assert rc in (0, 1) and "synth-lift-box-000004" in text and ("success" in text or "FAILED" in text)
    assert validate(out).ok
    ds = open_dataset(out)
    assert ds.meta.shard_size == 2 and ds.shards == ["shard-00000"]
    info = ds.info("synth-lift-box-000004")
    assert info["kinds"] == (["kinematic", "physics"] if rc == 0 else ["kinematic"]) and info["sim_ready"] == (rc == 0)
    assert main(["physics", str(root), "--out", str(out)]) == 2  # refuses a non-empty output


def test_inspect_groups_alike_failures():
    from hahoi_batch.inspect import _reason_kind

    assert _reason_kind("the rollout failed at control frame 58 of 90: object error 0.64 m > 0.5 m") == "the rollout failed: object error"
    assert _reason_kind("the rollout failed at control frame 28 of 90: mean body error 0.52 m > 0.5 m") == "the rollout failed: mean body error"
    a = _reason_kind("the reference starts with the humanoid 14.1 cm inside the object (termination.max_initial_penetration 3.0 cm)")
    b = _reason_kind("the reference starts with the humanoid 9.2 cm inside the object (termination.max_initial_penetration 3.0 cm)")
    assert a == b == "the reference starts with the humanoid N cm inside the object"
