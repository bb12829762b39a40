"""One sequence's humanoid-object world in MuJoCo's C engine: the CPU backend of the physics stage.

The ``MjModel`` is the one Newton converts for MuJoCo Warp (``SolverMuJoCo(model,
use_mujoco_cpu=True).mj_model`` of a one-world ``env.build_model``), so the CPU and CUDA backends
simulate the same bodies, geoms, masses, PD actuators and solver options; only the engine differs.
On the CPU the C engine is 25-50x faster than MuJoCo Warp on Warp's ``cpu`` device, and
``mujoco.rollout`` runs many open-loop rollouts over threads (what the sampling controller needs).

Coordinates. Newton's (and ``Reference``'s) humanoid ``qpos``: root position (3), quaternion xyzw
(4), D hinge angles; velocities: root COM linear velocity (world), angular velocity (world), hinge
rates. MuJoCo's: root position, quaternion **wxyz**, hinges, then the object's position and wxyz
quaternion; free-joint velocities are the body *origin*'s linear velocity (world) and the angular
velocity in the *body* frame. ``MjcWorld`` converts both ways. Actuators are MuJoCo position
actuators, one per hinge in ``HumanoidSpec.dof_names`` order: ``ctrl`` = PD targets [rad].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.mjcf import HumanoidSpec
from hahoi_batch.structures import ObjectMesh


def _wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def _xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def convert_model(spec: HumanoidSpec, mesh: ObjectMesh, config: PhysicsConfig):
    """The ``mujoco.MjModel`` of one world (humanoid ``spec`` + object ``mesh`` + ground), through
    Newton's MuJoCo conversion, with the physics step set to ``config.sim.sim_dt``."""
    import newton

    from hahoi_batch.stages.physics.env import build_model

    sim = config.sim
    model = build_model([spec], [mesh], config, device="cpu")
    solver = newton.solvers.SolverMuJoCo(model, use_mujoco_cpu=True, **sim.solver_options())
    m = solver.mj_model
    m.opt.timestep = sim.sim_dt
    if sim.hand_contact_timeconst is not None:
        hands = np.isin(np.asarray(m.geom_bodyid), 1 + np.asarray(spec.hand_links).reshape(-1))
        m.geom_solref[hands, 0] = sim.hand_contact_timeconst
    D = spec.num_dofs
    if m.nu != D or m.nq != 7 + D + 7 or m.nbody != spec.num_links + 2:
        raise RuntimeError(f"unexpected MuJoCo model layout: nq {m.nq}, nu {m.nu}, nbody {m.nbody} for {D} hinges")
    return m


@dataclass
class MjcWorld:
    """A converted world and its index maps. B links, D hinges.

    model: the ``MjModel``; link_body: (B,) MuJoCo body id of each link; object_body: the object's
    body id; hand_geoms: (2, k) geom ids of the left / right hand links; object_com: (3,) object
    centre of mass in its frame [m].
    """

    model: object
    spec: HumanoidSpec
    link_body: np.ndarray
    object_body: int
    hand_geoms: tuple[np.ndarray, np.ndarray]
    object_com: np.ndarray

    @classmethod
    def build(cls, spec: HumanoidSpec, mesh: ObjectMesh, config: PhysicsConfig) -> "MjcWorld":
        m = convert_model(spec, mesh, config)
        # Bodies follow Newton's order: world, the humanoid's B links (MJCF order), the object.
        link_body = np.arange(1, spec.num_links + 1)
        object_body = spec.num_links + 1
        geom_body = np.asarray(m.geom_bodyid)
        hands = tuple(np.flatnonzero(np.isin(geom_body, link_body[spec.hand_links[s]])) for s in range(2))
        return cls(
            model=m,
            spec=spec,
            link_body=link_body,
            object_body=object_body,
            hand_geoms=hands,
            object_com=np.asarray(m.body_ipos[object_body], dtype=np.float64).copy(),
        )

    # --- state -----------------------------------------------------------------------------------

    def to_mj(self, qpos: np.ndarray, qvel: np.ndarray, object_pose: np.ndarray, object_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Newton-layout humanoid (7 + D) / (6 + D) and object pose (7) / COM velocity (6) ->
        MuJoCo (qpos (nq,), qvel (nv,))."""
        D = self.spec.num_dofs
        q_root = np.asarray(qpos[3:7], np.float64)
        w = np.asarray(qvel[3:6], np.float64)
        v_origin = qvel[:3] - np.cross(w, rot.rotate(q_root, self.spec.link_com[0]))
        q_obj = np.asarray(object_pose[3:], np.float64)
        wo = np.asarray(object_vel[3:], np.float64)
        vo_origin = object_vel[:3] - np.cross(wo, rot.rotate(q_obj, self.object_com))
        mq = np.concatenate([qpos[:3], _wxyz(q_root), qpos[7 : 7 + D], object_pose[:3], _wxyz(q_obj)])
        mv = np.concatenate(
            [v_origin, rot.rotate(rot.conjugate(q_root), w), qvel[6 : 6 + D], vo_origin, rot.rotate(rot.conjugate(q_obj), wo)]
        )
        return mq, mv

    def humanoid_qpos(self, mq: np.ndarray) -> np.ndarray:
        """(..., nq) MuJoCo qpos -> (..., 7 + D) Newton-layout humanoid coordinates."""
        D = self.spec.num_dofs
        return np.concatenate([mq[..., :3], _xyzw(mq[..., 3:7]), mq[..., 7 : 7 + D]], axis=-1)

    def object_pose(self, mq: np.ndarray) -> np.ndarray:
        """(..., nq) MuJoCo qpos -> (..., 7) object position + quaternion xyzw."""
        D = self.spec.num_dofs
        return np.concatenate([mq[..., 7 + D : 10 + D], _xyzw(mq[..., 10 + D : 14 + D])], axis=-1)


def reset_data(world: MjcWorld, reference, frame: int = 0):
    """A new ``MjData`` in the state of ``reference`` (an ``env.Reference``) at ``frame``
    (positions, velocities, forward pass)."""
    import mujoco

    d = mujoco.MjData(world.model)
    r = reference
    d.qpos[:], d.qvel[:] = world.to_mj(r.qpos[frame], r.qvel[frame], r.object_pose[frame], r.object_vel[frame])
    mujoco.mj_forward(world.model, d)
    return d


def full_state(world: MjcWorld, d) -> np.ndarray:
    """(nstate,) float64 ``mjSTATE_FULLPHYSICS`` state of ``d``: what a replay of stored controls
    starts from (``structures.Simulation.initial_state``)."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x = np.empty(mujoco.mj_stateSize(world.model, spec))
    mujoco.mj_getState(world.model, d, x, spec)
    return x


def first_frame_problem(world: MjcWorld, reference, config: PhysicsConfig) -> str | None:
    """Why ``reference`` (an ``env.Reference``) cannot start a simulation, or None: its first
    frame has the root below ``termination.min_root_height``, links the humanoid's pose puts more
    than ``termination.max_body_error`` from the reference's on average, or the humanoid deeper
    than ``termination.max_initial_penetration`` in the floor or the object."""
    t = config.termination
    m = world.model
    d = reset_data(world, reference, 0)
    root = float(d.xpos[world.link_body[0], 2])
    if root < t.min_root_height:
        return f"the reference starts with the root at {root:.3f} m, below termination.min_root_height {t.min_root_height} m"
    # the hinge coordinates cannot reach the reference's link positions (limits, a bad fit)
    err = float(np.linalg.norm(d.xpos[world.link_body] - reference.link_pos[0], axis=1).mean())
    if err > t.max_body_error:
        return (f"the humanoid cannot take the reference's first pose: its links are {err:.2f} m from the reference's on average "
                f"(termination.max_body_error {t.max_body_error} m)")
    geom_body = np.asarray(m.geom_bodyid)
    humanoid = np.isin(geom_body, world.link_body)
    floor = obj = 0.0
    for c in d.contact[: d.ncon]:
        g = (int(c.geom1), int(c.geom2))
        if humanoid[g[0]] == humanoid[g[1]]:
            continue
        other = g[1] if humanoid[g[0]] else g[0]
        depth = max(0.0, -float(c.dist))
        if geom_body[other] == 0:
            floor = max(floor, depth)
        elif geom_body[other] == world.object_body:
            obj = max(obj, depth)
    for what, depth in (("the floor", floor), ("the object", obj)):
        if depth > t.max_initial_penetration:
            return f"the reference starts with the humanoid {100 * depth:.1f} cm inside {what} (termination.max_initial_penetration {100 * t.max_initial_penetration:.1f} cm)"
    return None
