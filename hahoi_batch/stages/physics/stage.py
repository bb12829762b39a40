"""Physics stage: project kinematic sequences (tau*) through simulation (tau_phys).

``config.controller`` picks the method. ``mpc`` (the CPU method, ``project_one_mpc``): per
sequence, the humanoid and hulls as below, the world in MuJoCo's C engine (``mjc``), feed-forward
targets from inverse dynamics (``inverse``) and predictive sampling (``mpc``); it records what is
needed to replay the rollout (``structures.Simulation``). ``ppo`` (the paper's, on Newton):

``project(sequences, body, config)`` builds, per sequence, the simulated humanoid of its body shape
(``mjcf.build_humanoid_mjcf``: one topology for all) and the object's convex hulls
(``collision.decompose`` within ``CollisionConfig``'s limits, unless the mesh has hulls), packs
``ppo.num_envs`` worlds per sequence into one ``HOIEnv``, trains one residual PD policy with PPO
(``ppo.PPOTrainer``) and makes ONE deterministic rollout (policy mean) from each sequence's first
frame. The rollout is converted back to body-model parameters (``mjcf.qpos_to_body_track``) and
object poses: a ``Trajectory`` of kind ``physics`` is added to each sequence, with

* the kinematic trajectory's frame indices, source times and camera; tracker health 1.0 and mode
  ``simulated``;
* contacts: the hand parts (``left_hand`` / ``right_hand``) from the simulated hand-object contact
  forces (``ContactSensingConfig.force_threshold``), every other part False (not sensed);
* the same frame count as the kinematic trajectory.

Only a rollout that tracks the whole reference becomes a ``physics`` trajectory. A failed one
(``physics_success`` False) or a reference that cannot be simulated (``InfeasibleReference``: one
frame; ``mjc.first_frame_problem``: starting fallen, inside the floor or the object) leaves the
sequence without one, with ``Sequence.simulation.status`` ``failed`` / ``infeasible`` and its
``reason``: not simulation-ready, and not an exception (a retry would not change it).

References are simulated at ``sim.control_fps``: a sequence at another frame rate is resampled to
the control rate (positions linearly, rotations by slerp, contact flags nearest) and the rollout is
resampled back to the sequence's frame times.

QC figures written to ``Sequence.qc`` (columns of sequences.parquet): ``physics_success`` (reached
the end of the reference without termination: mean body error <= ``termination.max_body_error``,
object error <= ``max_object_error``, root >= ``min_root_height``), ``physics_body_error`` (mean
over frames of the mean distance of the humanoid's link origins, i.e. the body-model joints its
links follow, from the reference's [m]) and ``physics_object_error`` (mean over frames of the object
position error [m]). Figures that are not schema columns go to the per-sequence ``report`` of
``project_with_reports``; all are over the whole rollout at the control rate.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.resample import resample_linear, resample_nearest, resample_quat
from hahoi_batch.stages.base import SEQUENCE, Stage, StageInput
from hahoi_batch.stages.physics.collision import decompose, mass_properties
from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.env import HOIEnv, Reference
from hahoi_batch.stages.physics.mjcf import HumanoidSpec, build_humanoid_mjcf, qpos_to_body_track
from hahoi_batch.stages.physics.ppo import Budget, PPOTrainer, Rollout
from hahoi_batch.structures import (
    TRACKER_MODES,
    BodyTrack,
    ObjectMesh,
    ObjectTrack,
    Sequence,
    Simulation,
    Trajectory,
    replace,
)

HAND_PARTS = ("left_hand", "right_hand")
"""Contact parts of the body model sensed in simulation, in ``HOIEnv.hand_contact`` order."""

STANCE_MARGIN = 0.03
"""A foot is in stance while its ankle (foot link origin) is within this height [m] of its height
when standing in the rest pose."""


@dataclass
class Problem:
    """One sequence prepared for simulation (at the control rate, Tc frames).

    spec: the simulated humanoid of the sequence's body shape; mesh: the object mesh with hulls;
    reference: the reference at the control rate; control_times (Tc,) / frame_times (T,): times [s]
    of the control steps and of the sequence's frames (from its first frame).
    """

    sequence_id: str
    spec: HumanoidSpec
    mesh: ObjectMesh
    reference: Reference
    control_times: np.ndarray
    frame_times: np.ndarray


# --- preparation ------------------------------------------------------------------------------------


class InfeasibleReference(ValueError):
    """The kinematic reference cannot be simulated at all (too short, starts fallen, inside the
    floor or the object): the sequence is not simulation-ready, and retrying will not change it."""


def prepare(seq: Sequence, body: BodyModel, config: PhysicsConfig) -> Problem:
    """Humanoid, object hulls and control-rate reference of one sequence's kinematic trajectory
    (humanoid build ~2-4 s, decomposition ~1-10 s on the CPU)."""
    if "kinematic" not in seq.trajectories:
        raise ValueError(f"{seq.sequence_id}: no kinematic trajectory to project through physics")
    kin = seq.trajectories["kinematic"]
    T = kin.num_frames
    if T < 2:
        raise InfeasibleReference(f"the kinematic reference has {T} frame(s); simulation needs at least 2")
    frame_times = np.arange(T, dtype=np.float64) / float(seq.fps)
    fps_c = config.sim.control_fps
    if abs(float(seq.fps) - fps_c) < 1e-6:
        control_times = frame_times
        body_track, obj_track, contacts = kin.body, kin.object, kin.contacts
    else:
        steps = int(np.floor(frame_times[-1] * fps_c + 1e-6)) + 1
        control_times = np.arange(steps, dtype=np.float64) / fps_c
        joint_rot = resample_quat(frame_times, np.asarray(kin.body.joint_rot, np.float64), control_times)
        root_pos = resample_linear(frame_times, np.asarray(kin.body.root_pos, np.float64), control_times)
        posed = body.forward(kin.body.shape, root_pos, joint_rot)
        body_track = BodyTrack(kin.body.shape, root_pos, joint_rot[:, 0], joint_rot, posed.joints, posed.hand_pos)
        obj_track = ObjectTrack(
            pos=resample_linear(frame_times, np.asarray(kin.object.pos, np.float64), control_times),
            quat=resample_quat(frame_times, np.asarray(kin.object.quat, np.float64), control_times),
            health=resample_nearest(frame_times, kin.object.health, control_times),
            mode=resample_nearest(frame_times, kin.object.mode, control_times),
        )
        contacts = resample_nearest(frame_times, kin.contacts, control_times)
    parts = list(body.contact_parts)
    hand_contact = np.asarray(contacts, dtype=np.float64)[:, [parts.index(p) for p in HAND_PARTS]]

    _, spec = build_humanoid_mjcf(body, kin.body.shape, config.humanoid)
    mesh = seq.mesh
    if not mesh.hulls:
        c = config.collision
        mesh = replace(mesh, hulls=decompose(mesh, c.max_hulls, c.max_hull_vertices, c))
    _, com, _ = mass_properties(mesh, config.object.density)
    reference = Reference.from_tracks(spec, body_track, obj_track, fps_c, hand_contact=hand_contact, object_com=com)
    return Problem(seq.sequence_id, spec, mesh, reference, control_times, frame_times)


def build_env(problems: list[Problem], config: PhysicsConfig, device: str | None = None) -> HOIEnv:
    """One ``HOIEnv`` with ``ppo.num_envs`` consecutive worlds per problem."""
    W = config.ppo.num_envs
    specs, meshes, refs = [], [], []
    for p in problems:
        specs += [p.spec] * W
        meshes += [p.mesh] * W
        refs += [p.reference] * W
    return HOIEnv(specs, meshes, refs, config, device=device)


# --- metrics ------------------------------------------------------------------------------------------


def foot_skating(spec: HumanoidSpec, link_pos: np.ndarray) -> float | None:
    """Mean horizontal displacement [m per control step] of the feet while in stance (ankle within
    ``STANCE_MARGIN`` of its standing height in both frames). link_pos: (T, B, 3). None when no
    stance pair exists."""
    moves = []
    for name in ("L_foot", "R_foot"):
        b = spec.link_names.index(name)
        stand = spec.root_height + spec.link_rest_pos[b, 2]
        p = link_pos[:, b]
        stance = p[:, 2] <= stand + STANCE_MARGIN
        both = stance[:-1] & stance[1:]
        if both.any():
            moves.append(np.linalg.norm(p[1:, :2] - p[:-1, :2], axis=1)[both])
    if not moves:
        return None
    return float(np.concatenate(moves).mean())


def _report(problem: Problem, roll: Rollout, s: int, config: PhysicsConfig) -> dict:
    """Per-sequence figures of rollout column ``s`` (see ``project_with_reports``)."""
    L = int(roll.length[s])
    ref = problem.reference.hand_contact[:L] > 0.5  # (L, 2)
    sim = roll.hand_contact[:L, s] > 0.5
    on = ref.sum()
    off = (~ref).sum()
    return {
        "physics_success": bool(roll.success[s]),
        "physics_body_error": float(roll.body_error[:L, s].mean()),
        "physics_object_error": float(roll.object_error[:L, s].mean()),
        "terminated_at": int(roll.terminated_at[s]),
        "control_frames": L,
        "max_body_error": float(roll.body_error[:L, s].max()),
        "max_object_error": float(roll.object_error[:L, s].max()),
        "min_root_height": float(roll.root_height[:L, s].min()),
        "mean_reward": float(roll.reward[1:L, s].mean()) if L > 1 else None,
        "contact_persistence": float((sim & ref).sum() / on) if on else None,
        "contact_spurious": float((sim & ~ref).sum() / off) if off else None,
        "foot_skating_m_per_frame": foot_skating(problem.spec, roll.link_pos[:L, s]),
        "penetration_max_m": float(roll.penetration[:L, s].max()),
        "penetration_mean_m": float(roll.penetration[:L, s].mean()),
    }


# --- conversion -----------------------------------------------------------------------------------------


def _physics_trajectory(seq: Sequence, problem: Problem, roll: Rollout, s: int, body: BodyModel) -> Trajectory:
    """The rollout's column ``s`` as a ``physics`` trajectory at the sequence's frame times."""
    kin = seq.trajectories["kinematic"]
    L = int(roll.length[s])
    qpos = roll.qpos[:L, s].astype(np.float64)
    pose = roll.object_pose[:L, s].astype(np.float64)
    contact = roll.hand_contact[:L, s] > 0.5
    tc, tf = problem.control_times, problem.frame_times
    if len(tc) != len(tf) or not np.allclose(tc, tf):
        root_q = resample_quat(tc, qpos[:, 3:7], tf)
        qpos = np.concatenate([resample_linear(tc, qpos[:, :3], tf), root_q, resample_linear(tc, qpos[:, 7:], tf)], axis=1)
        pose = np.concatenate([resample_linear(tc, pose[:, :3], tf), resample_quat(tc, pose[:, 3:], tf)], axis=1)
        contact = resample_nearest(tc, contact, tf)
    qpos[:, 3:7] = rot.normalize(qpos[:, 3:7])
    T = kin.num_frames
    parts = list(body.contact_parts)
    contacts = np.zeros((T, len(parts)), dtype=bool)
    for k, name in enumerate(HAND_PARTS):
        contacts[:, parts.index(name)] = contact[:, k]
    return Trajectory(
        kind="physics",
        frame_index=kin.frame_index.copy(),
        source_frame_index=kin.source_frame_index.copy(),
        source_time=kin.source_time.copy(),
        body=qpos_to_body_track(problem.spec, qpos, body),
        object=ObjectTrack(
            pos=pose[:, :3].astype(np.float32),
            quat=rot.normalize(pose[:, 3:]).astype(np.float32),
            health=np.ones(T, dtype=np.float32),
            mode=np.full(T, TRACKER_MODES.index("simulated"), dtype=np.int8),
        ),
        camera=kin.camera,
        contacts=contacts,
    )


# --- stage -------------------------------------------------------------------------------------------------


def _not_ready(seq: Sequence, status: str, reason: str, controller: str, engine: str, report: dict | None = None) -> tuple[Sequence, dict]:
    """``seq`` without a physics trajectory, marked not simulation-ready with ``reason``."""
    def finite(key):
        v = (report or {}).get(key)
        return v if v is not None and np.isfinite(v) else None

    qc = dict(seq.qc)
    qc.update(physics_success=False, physics_body_error=finite("physics_body_error"), physics_object_error=finite("physics_object_error"))
    sim = Simulation(status=status, reason=reason, controller=controller, engine=engine)
    trajectories = {k: v for k, v in seq.trajectories.items() if k != "physics"}
    return replace(seq, trajectories=trajectories, qc=qc, simulation=sim), {**(report or {}), "physics_success": False, "failure": reason}


def _failure_reason(report: dict, config: PhysicsConfig) -> str:
    t = config.termination
    at = report["terminated_at"]
    if not (np.isfinite(report["max_body_error"]) and np.isfinite(report["max_object_error"])):
        what = "the simulation diverged (non-finite state)"
    elif report["max_body_error"] > t.max_body_error:
        what = f"mean body error {report['max_body_error']:.2f} m > {t.max_body_error} m"
    elif report["max_object_error"] > t.max_object_error:
        what = f"object error {report['max_object_error']:.2f} m > {t.max_object_error} m"
    else:
        what = f"root at {report['min_root_height']:.2f} m < {t.min_root_height} m"
    return f"the rollout failed at control frame {at} of {report['control_frames_reference']}: {what}"


def _finish(seq: Sequence, problem: Problem, roll: Rollout, s: int, body: BodyModel, config: PhysicsConfig, sim: Simulation, report: dict) -> tuple[Sequence, dict]:
    """The projected sequence of rollout column ``s``: with its physics trajectory on success,
    marked not simulation-ready (and without one) on failure."""
    report["control_frames_reference"] = problem.reference.num_frames
    if not report["physics_success"]:
        return _not_ready(seq, "failed", _failure_reason(report, config), sim.controller, sim.engine, report)
    traj = _physics_trajectory(seq, problem, roll, s, body)
    qc = dict(seq.qc)
    qc.update({k: report[k] for k in ("physics_success", "physics_body_error", "physics_object_error")})
    return replace(seq, trajectories={**seq.trajectories, "physics": traj}, qc=qc, simulation=sim), report


def _rollout_of(tracked) -> Rollout:
    """A one-column ``Rollout`` of an ``mpc.Tracked`` (frames after a termination are not simulated)."""
    col = lambda a: np.asarray(a)[:, None]  # noqa: E731
    return Rollout(
        qpos=col(tracked.qpos), object_pose=col(tracked.object_pose), hand_contact=col(tracked.hand_contact),
        link_pos=col(tracked.link_pos), body_error=col(tracked.body_error), object_error=col(tracked.object_error),
        root_height=col(tracked.root_height), reward=col(tracked.reward), penetration=col(tracked.penetration),
        length=np.array([tracked.length]), terminated_at=np.array([tracked.terminated_at]),
        success=np.array([tracked.terminated_at < 0]),
    )


def _settings(config: PhysicsConfig) -> dict:
    sim = config.sim
    return {"sim_dt": sim.sim_dt, "control_fps": sim.control_fps, "substeps": sim.substeps, **sim.solver_options(),
            "ground_friction": sim.ground_friction, "humanoid_friction": config.humanoid.friction,
            "object_friction": config.object.friction, "hand_contact_timeconst": sim.hand_contact_timeconst,
            "gravity": [0.0, 0.0, -9.81]}


def project_one_mpc(seq: Sequence, body: BodyModel, config: PhysicsConfig, progress=None) -> tuple[Sequence, dict]:
    """The ``mpc`` controller on one sequence (MuJoCo's C engine; see ``mpc``): feed-forward
    targets, predictive sampling, the rollout, and what is needed to replay it."""
    import mujoco

    from hahoi_batch.stages.physics.inverse import feed_forward
    from hahoi_batch.stages.physics.mjc import MjcWorld, first_frame_problem
    from hahoi_batch.stages.physics.mpc import track

    t0 = time.perf_counter()
    try:
        problem = prepare(seq, body, config)
    except InfeasibleReference as e:
        return _not_ready(seq, "infeasible", str(e), "mpc", "mujoco")
    world = MjcWorld.build(problem.spec, problem.mesh, config)
    reason = first_frame_problem(world, problem.reference, config)
    if reason is not None:
        return _not_ready(seq, "infeasible", reason, "mpc", "mujoco")
    ref = problem.reference
    fps_c = config.sim.control_fps
    if config.feedforward.enabled:
        ff = feed_forward(world, ref, fps_c, config.feedforward)
        nominal, feasibility = ff.target, ff.residual
    else:
        nominal, feasibility = ref.qpos[:, 7:].copy(), None
    prep_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    tracked = track(world, ref, nominal, config, progress=progress)
    roll = _rollout_of(tracked)
    report = _report(problem, roll, 0, config)
    report.update(
        controller="mpc", engine="mujoco", prepare_seconds=prep_s, rollout_seconds=time.perf_counter() - t1, rewinds=tracked.rewinds,
        feasibility_residual_median=None if feasibility is None else float(np.median(feasibility)),
        feasibility_residual_max=None if feasibility is None else float(np.max(feasibility)),
    )
    sim = Simulation(
        status="success" if report["physics_success"] else "failed", reason=None, controller="mpc", engine="mujoco",
        mujoco_version=mujoco.__version__, model_mjb=Simulation.mjb_of(world.model), mjcf=problem.spec.mjcf, control_fps=fps_c,
        substeps=config.sim.substeps, initial_state=tracked.initial_state, controls=tracked.controls.astype(np.float32),
        settings=_settings(config),
    )
    return _finish(seq, problem, roll, 0, body, config, sim, report)


def project_with_reports(
    sequences: list[Sequence],
    body: BodyModel,
    config: PhysicsConfig | None = None,
    device: str | None = "cpu",
    checkpoint_dir: str | os.PathLike | None = None,
    budget: Budget | None = None,
    progress=None,
) -> tuple[list[Sequence], list[dict]]:
    """``project`` plus one report per sequence: the three QC figures and

    terminated_at (first failed control frame, -1 none), control_frames, max_body_error /
    max_object_error [m], min_root_height [m], mean_reward (per control step of the rollout),
    contact_persistence (share of the reference's hand-contact (frame, hand) pairs in which the
    simulated hand touches the object; None without reference contact), contact_spurious (share of
    no-contact pairs in which it does), foot_skating_m_per_frame (``foot_skating``),
    penetration_max_m / penetration_mean_m (deepest humanoid-object penetration per frame, max and
    mean), failure (why not simulation-ready, when so), prepare_seconds, rollout_seconds; for
    ``ppo`` also the training's iterations, env_steps (control steps x worlds), train_seconds,
    trained_solved (training stopped on a confirmed success), stop_reason, worlds.
    ``progress(sequence_index, frame, frames)``: called as the ``mpc`` controller advances.
    """
    config = config or PhysicsConfig()
    if not sequences:
        return [], []
    if config.controller == "mpc":
        results = []
        for i, seq in enumerate(sequences):
            cb = None if progress is None else (lambda t, T, i=i: progress(i, t, T))
            results.append(project_one_mpc(seq, body, config, progress=cb))
        return [r[0] for r in results], [r[1] for r in results]
    return _project_ppo(sequences, body, config, device, checkpoint_dir, budget)


def _project_ppo(sequences, body, config, device, checkpoint_dir, budget) -> tuple[list[Sequence], list[dict]]:
    """The ``ppo`` controller: one policy for the batch, trained over ``ppo.num_envs`` Newton
    worlds per sequence, then one deterministic rollout per sequence."""
    out: list = [None] * len(sequences)
    reports: list = [None] * len(sequences)
    t0 = time.perf_counter()
    problems, todo = [], []
    for i, seq in enumerate(sequences):
        try:
            problems.append(prepare(seq, body, config))
            todo.append(i)
        except InfeasibleReference as e:
            out[i], reports[i] = _not_ready(seq, "infeasible", str(e), "ppo", "newton")
    if not todo:
        return out, reports
    env = build_env(problems, config, device)
    prep_s = time.perf_counter() - t0
    trainer = PPOTrainer(
        env,
        config,
        worlds_per_sequence=config.ppo.num_envs,
        checkpoint_dir=checkpoint_dir,
        tag=",".join(sequences[i].sequence_id for i in todo),
    )
    result = trainer.train(budget)
    t1 = time.perf_counter()
    roll = trainer.rollout(with_penetration=True)
    roll_s = time.perf_counter() - t1
    for s, (i, problem) in enumerate(zip(todo, problems)):
        report = _report(problem, roll, s, config)
        report.update(
            controller="ppo",
            engine="newton",
            iterations=result.iterations,
            env_steps=result.env_steps,
            train_seconds=result.wall_seconds,
            trained_solved=result.solved,
            stop_reason=result.stop_reason,
            prepare_seconds=prep_s,
            rollout_seconds=roll_s,
            worlds=env.num_envs,
        )
        sim = _ppo_simulation(problem, config, roll, s, report)
        out[i], reports[i] = _finish(sequences[i], problem, roll, s, body, config, sim, report)
    return out, reports


def _ppo_simulation(problem: Problem, config: PhysicsConfig, roll: Rollout, s: int, report: dict) -> Simulation:
    """The replay record of rollout column ``s``: the same one-world model compiled for MuJoCo's C
    engine, the reference's first state and the PD targets the policy applied. The C engine
    replays what MuJoCo Warp simulated up to the engines' numerical differences."""
    import mujoco

    from hahoi_batch.stages.physics.mjc import MjcWorld, full_state, reset_data

    world = MjcWorld.build(problem.spec, problem.mesh, config)
    L = int(roll.length[s])
    D = problem.spec.num_dofs
    qpos = np.stack([world.to_mj(q, np.zeros(6 + D), pose, np.zeros(6))[0]
                     for q, pose in zip(roll.qpos[:L, s].astype(np.float64), roll.object_pose[:L, s].astype(np.float64))])
    return Simulation(
        status="success" if report["physics_success"] else "failed", reason=None, controller="ppo", engine="newton",
        mujoco_version=mujoco.__version__, model_mjb=Simulation.mjb_of(world.model), mjcf=problem.spec.mjcf,
        control_fps=config.sim.control_fps, substeps=config.sim.substeps, initial_state=full_state(world, reset_data(world, problem.reference)),
        controls=np.asarray(roll.controls[: L - 1, s], np.float32), qpos=qpos, settings=_settings(config),
    )


def project(
    sequences: list[Sequence],
    body: BodyModel,
    config: PhysicsConfig | None = None,
    device: str | None = "cpu",
    checkpoint_dir: str | os.PathLike | None = None,
    budget: Budget | None = None,
) -> list[Sequence]:
    """Project kinematic sequences through physics: one PPO-trained residual PD controller for the
    batch (``config.ppo.num_envs`` worlds per sequence, on Warp ``device``), then one deterministic
    rollout per sequence, added as its ``physics`` trajectory with QC figures ``physics_success``,
    ``physics_body_error`` and ``physics_object_error`` (see the module docstring). The inputs are
    not modified. ``checkpoint_dir``: resume / write PPO checkpoints there (one directory per batch
    of sequences). ``budget``: training limits (default: the config's)."""
    return project_with_reports(sequences, body, config, device, checkpoint_dir, budget)[0]


def _run(inputs: list[StageInput]) -> list[Sequence]:
    """The stage's run (``stages.base.Stage``, batching): the sequences so far, projected together."""
    import hashlib

    cfg = inputs[0].config
    # an interrupted training resumes here: one directory per batch of sequences
    batch = hashlib.sha256("\0".join(i.key for i in inputs).encode()).hexdigest()
    return project([i.load(SEQUENCE) for i in inputs], inputs[0].body, cfg, device=cfg.sim.device,
                   checkpoint_dir=inputs[0].work_dir / "physics-checkpoints" / batch)


STAGE = Stage("physics", Sequence, _run, needs=(SEQUENCE,), config=PhysicsConfig, gives_sequence=True, batch=True)
"""tau_phys: the sequence projected through physics, ``physics.batch_size`` sequences per task."""
