"""The CPU backend (MuJoCo's C engine on Newton's converted model), the inverse-dynamics
feed-forward, the predictive-sampling controller and its replay, on short synthetic references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.env import HOIEnv
from hahoi_batch.stages.physics.inverse import feed_forward
from hahoi_batch.stages.physics.mjc import MjcWorld, first_frame_problem, reset_data
from hahoi_batch.stages.physics.mpc import replay, track
from hahoi_batch.stages.physics.stage import prepare
from hahoi_batch.synth.motion import SynthSpec, generate

CFG = PhysicsConfig.model_validate({"controller": "mpc"})  # the defaults (48 samples, 8 elites)


@pytest.fixture(scope="module")
def lift(anny):
    """A 40-frame lift of a box (exact synthetic kinematics), prepared for simulation."""
    seq = generate(SynthSpec.from_dict({"seed": 1, "motion": "lift", "object": "box", "frames": 40}), anny)
    problem = prepare(seq, anny, CFG)
    return seq, problem, MjcWorld.build(problem.spec, problem.mesh, CFG)


def test_reference_state_round_trips(lift):
    """A MuJoCo state set from the reference gives back its coordinates and object pose exactly,
    and its links where the body model has its joints (up to the 33-link reduction, < 3 cm)."""
    _, problem, world = lift
    ref = problem.reference
    for frame in (0, 20, 39):
        d = reset_data(world, ref, frame)
        np.testing.assert_allclose(d.xpos[world.link_body], ref.link_pos[frame], atol=0.03)
        np.testing.assert_allclose(world.object_pose(np.asarray(d.qpos))[:3], ref.object_pose[frame, :3], atol=1e-6)
        np.testing.assert_allclose(world.humanoid_qpos(np.asarray(d.qpos)), ref.qpos[frame], atol=1e-6)


def test_same_controls_same_trajectory_on_both_engines(lift):
    """MuJoCo Warp (Newton, Warp's cpu device) and MuJoCo's C engine step the same model: the same
    PD targets from the same state give the same trajectory. Stated tolerance, on this squat with
    both feet and the box on the ground: every link within 2 mm for the first 5 control steps
    (1/6 s) and within 3 cm over 15 (0.5 s); the engines differ in float precision (float32 on
    Warp), solver iterations and convex contact generation, and contact-rich motion amplifies it."""
    import mujoco

    _, problem, world = lift
    ref = problem.reference
    env = HOIEnv([problem.spec], [problem.mesh], [ref], CFG, device="cpu")
    env.reset()
    d = reset_data(world, ref, 0)
    zero = torch.zeros(1, problem.spec.num_dofs)
    worst = []
    for t in range(1, 16):
        env.step(zero)  # targets q_ref[t]
        d.ctrl[:] = ref.qpos[t, 7:]
        for _ in range(CFG.sim.substeps):
            mujoco.mj_step(world.model, d)
        worst.append(np.abs(env.link_pose[0, :, :3].numpy() - np.asarray(d.xpos[world.link_body])).max())
        np.testing.assert_allclose(env.object_pose[0, :3].numpy(), world.object_pose(np.asarray(d.qpos))[:3], atol=0.01)
    assert max(worst[:5]) < 0.002
    assert max(worst) < 0.03
    # and both moved: these are not two idle worlds
    assert np.abs(np.asarray(d.xpos[world.link_body]) - ref.link_pos[0]).max() > 0.02


def test_feed_forward_needs_little_from_outside(lift):
    """Exact synthetic kinematics are nearly consistent with the contacts they have: the
    generalised force no contact can supply stays a small share of body weight."""
    _, problem, world = lift
    ff = feed_forward(world, problem.reference, CFG.sim.control_fps, CFG.feedforward)
    weight = problem.spec.total_mass * 9.81
    assert ff.target.shape == problem.reference.qpos[:, 7:].shape
    assert np.median(ff.residual) < 0.05 * weight
    assert np.all(np.abs(ff.torque) <= problem.spec.effort_limit + 1e-9)
    # standing knees need torque against gravity: the targets are not the reference
    assert np.abs(ff.target - problem.reference.qpos[:, 7:]).max() > 0.01


def test_first_frame_problems(lift):
    _, problem, world = lift
    ref = problem.reference
    assert first_frame_problem(world, ref, CFG) is None
    sunk = type(ref)(**{**ref.__dict__, "qpos": ref.qpos.copy(), "link_pos": ref.link_pos.copy()})
    sunk.qpos[:, 2] -= 0.2
    assert "inside the floor" in first_frame_problem(world, sunk, CFG)
    fallen = type(ref)(**{**ref.__dict__, "qpos": ref.qpos.copy()})
    fallen.qpos[:, 2] = 0.05
    assert "below termination.min_root_height" in first_frame_problem(world, fallen, CFG)
    far = type(ref)(**{**ref.__dict__, "link_pos": ref.link_pos + np.array([1.0, 0.0, 0.0])})
    assert "cannot take the reference's first pose" in first_frame_problem(world, far, CFG)


def test_track_then_replay_reproduces_the_rollout(lift):
    """The controller tracks the short lift, and replaying its stored PD targets from its stored
    initial state reproduces the rollout (links within 1 mm)."""
    _, problem, world = lift
    ref = problem.reference
    ff = feed_forward(world, ref, CFG.sim.control_fps, CFG.feedforward)
    calls = []
    tracked = track(world, ref, ff.target, CFG, progress=lambda t, T: calls.append((t, T)))
    assert tracked.terminated_at == -1 and tracked.length == ref.num_frames
    assert calls[-1] == (ref.num_frames - 1, ref.num_frames)
    assert np.median(tracked.body_error) < 0.1
    assert tracked.controls.shape == (ref.num_frames - 1, problem.spec.num_dofs)
    again = replay(world, ref, tracked.initial_state, tracked.controls, CFG)
    assert np.abs(again.link_pos - tracked.link_pos).max() < 1e-3
    assert np.abs(again.object_pose[:, :3] - tracked.object_pose[:, :3]).max() < 1e-3


def test_rewinds_keep_one_replayable_simulation(lift):
    """With a rewind threshold every frame exceeds, the controller spends its rewinds going back and
    planning again; the trajectory it keeps still replays exactly from its initial state."""
    _, problem, world = lift
    ref = problem.reference
    ff = feed_forward(world, ref, CFG.sim.control_fps, CFG.feedforward)
    config = CFG.model_copy(update={"mpc": CFG.mpc.model_copy(update={"rewinds": 3, "rewind_frames": 2, "rewind_body_error": 1e-6})})
    tracked = track(world, ref, ff.target, config)
    assert tracked.rewinds == 3 and tracked.terminated_at == -1 and tracked.length == ref.num_frames
    assert tracked.controls.shape == (ref.num_frames - 1, problem.spec.num_dofs)
    again = replay(world, ref, tracked.initial_state, tracked.controls, config)
    np.testing.assert_array_equal(again.link_pos, tracked.link_pos)  # bit-identical
    np.testing.assert_array_equal(again.object_pose, tracked.object_pose)


def test_a_drift_that_comes_back_is_accepted_after_its_tries(lift):
    """Drift rewinds are limited per stretch (``rewind_drift_tries``): with a threshold every frame
    exceeds and plenty of rewinds, the controller goes back at most that often per stretch, then
    goes on, and reaches the end."""
    _, problem, world = lift
    ref = problem.reference
    ff = feed_forward(world, ref, CFG.sim.control_fps, CFG.feedforward)
    mpc = CFG.mpc.model_copy(update={"rewinds": 100, "rewind_frames": 4, "rewind_body_error": 1e-6, "rewind_drift_tries": 1})
    tracked = track(world, ref, ff.target, CFG.model_copy(update={"mpc": mpc}))
    stretches = (ref.num_frames - 1) // 4 + 1
    assert 0 < tracked.rewinds <= stretches and tracked.terminated_at == -1 and tracked.length == ref.num_frames
