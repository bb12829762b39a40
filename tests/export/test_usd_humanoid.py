"""The simulated humanoid in the USD scene: links, joints, limits and drives from the MuJoCo model
that was simulated, posed by replaying the stored PD targets; Newton's USD importer loads the
scene with the same links, hinges and gains, and steps it."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hahoi_batch.export import usd, usd_humanoid
from hahoi_batch.structures import Simulation
from hahoi_batch.synth.motion import SynthSpec, generate

FRAMES = 12


@pytest.fixture(scope="module")
def simulated(anny):
    """A 12-frame synthetic lift with a Simulation record: PD targets = the reference's hinges,
    from the reference's first state (no controller: the replay is what the scene must show)."""
    import mujoco

    from hahoi_batch.stages.physics.config import PhysicsConfig
    from hahoi_batch.stages.physics.mjc import MjcWorld, reset_data
    from hahoi_batch.stages.physics.stage import prepare

    seq = generate(SynthSpec.from_dict({"seed": 3, "motion": "lift", "object": "box", "frames": FRAMES}), anny)
    config = PhysicsConfig()
    problem = prepare(seq, anny, config)
    world = MjcWorld.build(problem.spec, problem.mesh, config)
    d = reset_data(world, problem.reference, 0)
    state = np.empty(mujoco.mj_stateSize(world.model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(world.model, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    seq.simulation = Simulation(
        status="success", reason=None, controller="mpc", engine="mujoco", mujoco_version=mujoco.__version__,
        model_mjb=Simulation.mjb_of(world.model), mjcf=problem.spec.mjcf, control_fps=config.sim.control_fps,
        substeps=config.sim.substeps, initial_state=state, controls=problem.reference.qpos[1:, 7:].copy(),
    )
    seq.trajectories["physics"] = copy.deepcopy(seq.trajectories["kinematic"])
    return seq, problem.spec, world


@pytest.fixture(scope="module")
def scene(simulated, anny, tmp_path_factory):
    seq, _, _ = simulated
    path = tmp_path_factory.mktemp("usd") / "scene.usdc"
    usd.write_scene(path, seq, anny, kind="physics")
    return path


def test_scene_holds_the_simulated_articulation(simulated, scene):
    from pxr import Usd, UsdPhysics

    seq, spec, world = simulated
    assert usd.check_scene(scene, seq.fps, FRAMES) == []
    stage = Usd.Stage.Open(str(scene))
    assert stage.GetPrimAtPath(usd.HUMANOID).GetAttribute("hahoi:humanoid").Get() == "simulated"
    links = stage.GetPrimAtPath(usd.LINKS).GetChildren()
    joints = stage.GetPrimAtPath(usd.JOINTS).GetChildren()
    assert [p.GetName() for p in links] == list(spec.link_names)
    assert len(joints) == spec.num_links - 1
    # a three-hinge link is a D6 joint with locked translations; gains per degree, limits in degrees
    knee = stage.GetPrimAtPath(f"{usd.JOINTS}/L_shin")
    assert knee.GetTypeName() == "PhysicsJoint"
    assert UsdPhysics.LimitAPI(knee, "transX").GetLowAttr().Get() > UsdPhysics.LimitAPI(knee, "transX").GetHighAttr().Get()
    d = spec.dof_names.index(next(n for n in spec.dof_names if n.startswith("L_shin")))
    drive = UsdPhysics.DriveAPI(knee, "rotX")
    assert drive.GetStiffnessAttr().Get() == pytest.approx(spec.kp[d] * np.pi / 180, rel=1e-5)
    assert drive.GetDampingAttr().Get() == pytest.approx(spec.kd[d] * np.pi / 180, rel=1e-5)
    assert UsdPhysics.LimitAPI(knee, "rotX").GetLowAttr().Get() == pytest.approx(np.degrees(spec.dof_lower[d]), rel=1e-5)
    toe = stage.GetPrimAtPath(f"{usd.JOINTS}/L_toes")
    assert toe.IsA(UsdPhysics.RevoluteJoint)
    # link masses are the simulated ones
    masses = [UsdPhysics.MassAPI(p).GetMassAttr().Get() for p in links]
    np.testing.assert_allclose(masses, world.model.body_mass[world.link_body], rtol=1e-6)


def test_links_follow_the_replay(simulated, scene):
    from pxr import Usd, UsdGeom

    from hahoi_batch.dataset import replay

    seq, spec, world = simulated
    qpos = replay(seq.simulation)  # (FRAMES, nq): control rate = the sequence's 30 fps
    pos, _ = usd_humanoid.body_poses(world.model, qpos, world.link_body)
    stage = Usd.Stage.Open(str(scene))
    for t in (0, FRAMES - 1):
        for b, name in enumerate(spec.link_names):
            m = UsdGeom.Xformable(stage.GetPrimAtPath(f"{usd.LINKS}/{name}")).ComputeLocalToWorldTransform(t)
            np.testing.assert_allclose(np.asarray(m.ExtractTranslation()), pos[t, b], atol=1e-5)


def test_newton_imports_and_steps_the_scene(simulated, scene):
    import newton
    import warp as wp

    seq, spec, world = simulated
    builder = newton.ModelBuilder()
    builder.add_usd(str(scene))
    model = builder.finalize(device="cpu")
    assert model.body_count == spec.num_links + 1  # + the object
    assert model.joint_dof_count == 6 + spec.num_dofs + 6
    # the imported pose is the first frame's, and its joint coordinates reproduce it
    labels = [str(k).split("/")[-1] for k in model.body_label]
    at = [labels.index(n) for n in spec.link_names]
    body_q = model.body_q.numpy()
    pos0, _ = usd_humanoid.body_poses(world.model, replay_first(seq), world.link_body)
    np.testing.assert_allclose(body_q[at, :3], pos0[0], atol=1e-5)
    # joint coordinates from the imported pose are the simulated hinge angles (same axis order)
    state, nxt, control = model.state(), model.state(), model.control()
    joint_q, joint_qd = wp.clone(model.joint_q), wp.clone(model.joint_qd)
    newton.eval_ik(model, state, joint_q, joint_qd)
    q_newton = joint_q.numpy()
    q_start, child = model.joint_q_start.numpy(), model.joint_child.numpy()
    hinges = replay_first(seq)[0, 7 : 7 + spec.num_dofs]
    for j in range(model.joint_count):
        name = labels[child[j]]
        if name not in spec.link_names or name == spec.link_names[0]:
            continue
        b = spec.link_names.index(name)
        n, k = int(spec.link_dof_count[b]), int(spec.link_dof_start[b])
        np.testing.assert_allclose(q_newton[q_start[j] : q_start[j] + n], hinges[k : k + n], atol=1e-4, err_msg=name)
    newton.eval_fk(model, joint_q, model.joint_qd, state)
    np.testing.assert_allclose(state.body_q.numpy()[at, :3], pos0[0], atol=1e-4)
    # PD gains came through (rad units)
    ke = model.joint_target_ke.numpy()
    np.testing.assert_allclose(np.sort(ke[ke > 0]), np.sort(spec.kp), rtol=1e-4)
    # hold the first pose for 0.25 s
    state.joint_q.assign(joint_q)
    control.joint_target_q.assign(joint_q)
    solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True)
    for _ in range(30):
        state.clear_forces()
        solver.step(state, nxt, control, None, 1.0 / 120.0)
        state, nxt = nxt, state
    q = state.body_q.numpy()
    assert np.isfinite(q).all()
    assert np.linalg.norm(q[at[0], :3] - pos0[0, 0]) < 0.05


def replay_first(seq):
    from hahoi_batch.dataset import replay

    return replay(seq.simulation)[:1]
