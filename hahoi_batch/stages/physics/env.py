"""Batched humanoid-object environments on Newton (MuJoCo-Warp), one world per environment.

Every world holds one humanoid (``mjcf.build_humanoid_mjcf``; shapes may differ per world, the
topology is the same), one rigid object (its convex hulls; objects may differ per world) and
shares the global ground plane z = 0. ``HOIEnv`` resets worlds to reference states, steps them
with residual PD targets q_target = q_ref + alpha * a, and exposes state, observations, rewards
and terminations as torch tensors. State tensors share memory with Warp (``wp.to_torch``), so they
are views, not copies: read them right after ``step``/``reset``.

Coordinates per world in Newton's ``joint_q``: humanoid root position (3) + quaternion xyzw (4),
its D hinge angles, then the object's position (3) + quaternion (4). ``joint_qd``: humanoid root
linear velocity of its centre of mass (world) (3) + angular velocity (world) (3), D hinge rates,
then the object's COM linear (3) and angular (3) velocity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.stages.physics.collision import decompose, mass_properties
from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.mjcf import HumanoidSpec, reference_to_qpos
from hahoi_batch.structures import BodyTrack, ObjectMesh, ObjectTrack

HUMANOID_LABEL = "humanoid"
OBJECT_LABEL = "object"


# --- references ---------------------------------------------------------------------------------


@dataclass
class Reference:
    """A reference motion at the control rate, in simulator coordinates (T frames, D hinges, B links).

    qpos: (T, 7 + D) humanoid coordinates (``mjcf.reference_to_qpos``).
    qvel: (T, 6 + D) humanoid velocities: root COM linear velocity (world), root angular velocity
        (world), hinge rates [m/s, rad/s].
    link_pos: (T, B, 3) world positions of the link origins [m] (body-model joints followed).
    object_pose: (T, 7) object position [m] + quaternion xyzw.
    object_vel: (T, 6) object COM linear (world) and angular (world) velocity.
    hand_contact: (T, 2) float in {0, 1}: left / right hand in contact with the object.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    link_pos: np.ndarray
    object_pose: np.ndarray
    object_vel: np.ndarray
    hand_contact: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @classmethod
    def from_tracks(
        cls,
        spec: HumanoidSpec,
        body_track: BodyTrack,
        object_track: ObjectTrack,
        fps: float,
        hand_contact: np.ndarray | None = None,
        object_com: np.ndarray | None = None,
    ) -> "Reference":
        """Reference from kinematic tracks sampled at ``fps`` (which must be the control rate:
        resample tracks beforehand). hand_contact: (T, 2) flags (default none); object_com: (3,)
        centre of mass in the object frame (default origin) for the object's COM velocity."""
        qpos = reference_to_qpos(spec, body_track)
        T = qpos.shape[0]
        dofs = np.unwrap(qpos[:, 7:], axis=0)  # continuous hinge angles for differencing
        qpos[:, 7:] = dofs
        root_w = rot.angular_velocity(qpos[:, 3:7], fps) if T > 1 else np.zeros((T, 3))
        root_v = np.gradient(qpos[:, :3], 1.0 / fps, axis=0) if T > 1 else np.zeros((T, 3))
        com = rot.rotate(qpos[:, 3:7], spec.link_com[0])
        qvel = np.concatenate(
            [root_v + np.cross(root_w, com), root_w, np.gradient(dofs, 1.0 / fps, axis=0) if T > 1 else np.zeros_like(dofs)],
            axis=1,
        )
        obj_pose = np.concatenate([object_track.pos, rot.normalize(object_track.quat)], axis=1).astype(np.float64)
        obj_w = rot.angular_velocity(obj_pose[:, 3:], fps) if T > 1 else np.zeros((T, 3))
        obj_v = np.gradient(obj_pose[:, :3], 1.0 / fps, axis=0) if T > 1 else np.zeros((T, 3))
        if object_com is not None:
            obj_v = obj_v + np.cross(obj_w, rot.rotate(obj_pose[:, 3:], object_com))
        contact = np.zeros((T, 2)) if hand_contact is None else np.asarray(hand_contact, dtype=np.float64)
        return cls(
            qpos=qpos,
            qvel=qvel,
            link_pos=np.asarray(body_track.joint_pos, dtype=np.float64)[:, spec.link_bone],
            object_pose=obj_pose,
            object_vel=np.concatenate([obj_v, obj_w], axis=1),
            hand_contact=contact,
        )


# --- model -----------------------------------------------------------------------------------------


def _set_pd(builder, spec: HumanoidSpec, dof_start: int) -> None:
    """PD drives (position targets) on the humanoid's hinges; ``dof_start`` = its free joint's first dof."""
    import newton

    for k in range(spec.num_dofs):
        d = dof_start + 6 + k
        builder.joint_target_ke[d] = float(spec.kp[k])
        builder.joint_target_kd[d] = float(spec.kd[k])
        builder.joint_target_mode[d] = int(newton.JointTargetMode.POSITION)
        builder.joint_effort_limit[d] = float(spec.effort_limit[k])


def _world_builder(spec: HumanoidSpec, mesh: ObjectMesh, config: PhysicsConfig):
    """A builder holding one world's humanoid (PD-driven hinges) and object (convex hulls)."""
    import newton

    builder = newton.ModelBuilder(up_axis=newton.Axis.Z)
    builder.rigid_gap = 0.0
    builder.default_shape_cfg = newton.ModelBuilder.ShapeConfig(mu=config.humanoid.friction, gap=0.0, density=0.0)
    builder.add_mjcf(
        spec.mjcf,
        floating=True,
        enable_self_collisions=config.humanoid.self_collisions,
        parse_mujoco_options=False,
        parse_sites=False,
    )
    _set_pd(builder, spec, 0)
    hulls = mesh.hulls or decompose(mesh, config.collision.max_hulls, config.collision.max_hull_vertices, config.collision)
    obj_mass, obj_com, obj_inertia = mass_properties(mesh, config.object.density)
    body = builder.add_body(
        xform=wp.transform(wp.vec3(2.0, 0.0, 1.0), wp.quat_identity()),
        mass=obj_mass,
        com=wp.vec3(*obj_com),
        inertia=wp.mat33(*obj_inertia.reshape(-1)),
        lock_inertia=True,
        label=OBJECT_LABEL,
    )
    object_cfg = newton.ModelBuilder.ShapeConfig(mu=config.object.friction, gap=0.0, density=0.0)
    for k, (v, f) in enumerate(hulls):
        hull = newton.Mesh(np.asarray(v, np.float32), np.asarray(f, np.int32).reshape(-1))
        builder.add_shape_convex_hull(body, mesh=hull, cfg=object_cfg, label=f"{OBJECT_LABEL}_hull{k}")
    return builder


def build_model(
    humanoids: Sequence[HumanoidSpec],
    object_meshes: Sequence[ObjectMesh],
    config: PhysicsConfig,
    device: str | None = None,
):
    """One Newton ``Model`` with N = len(humanoids) worlds (humanoid i + object i each) and a shared
    ground plane z = 0. Objects without ``hulls`` are decomposed here (``collision.decompose``);
    object mass and inertia come from the mesh volume (``collision.mass_properties``). Worlds that
    repeat the same (spec, mesh) objects are built once and copied. ``device`` overrides
    ``config.sim.device``."""
    import newton

    if len(humanoids) != len(object_meshes) or not humanoids:
        raise ValueError(f"need one object per humanoid, got {len(humanoids)} humanoids and {len(object_meshes)} objects")
    names = humanoids[0].link_names, humanoids[0].dof_names
    for h in humanoids[1:]:
        if (h.link_names, h.dof_names) != names:
            raise ValueError("all humanoids must share one topology (same skeleton)")
    builder = newton.ModelBuilder(up_axis=newton.Axis.Z)
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.rigid_gap = 0.0
    builder.default_shape_cfg = newton.ModelBuilder.ShapeConfig(mu=config.sim.ground_friction, gap=0.0)
    builder.add_ground_plane()
    templates: dict[tuple[int, int], object] = {}
    for spec, mesh in zip(humanoids, object_meshes):
        key = (id(spec), id(mesh))
        if key not in templates:
            templates[key] = _world_builder(spec, mesh, config)
        builder.add_world(templates[key])
    return builder.finalize(device=device or config.sim.device)


# --- environment -------------------------------------------------------------------------------


@wp.kernel
def _hand_contact_kernel(
    force: wp.array2d(dtype=wp.vec3),  # (N * 2 * H, 1) force on each hand link from the object
    links_per_hand: int,
    threshold: float,
    flags: wp.array2d(dtype=wp.float32),  # (N, 2)
):
    world, side = wp.tid()
    on = float(0.0)
    for k in range(links_per_hand):
        if wp.length(force[(world * 2 + side) * links_per_hand + k, 0]) > threshold:
            on = 1.0
    flags[world, side] = on


class HOIEnv:
    """N humanoid-object worlds driven by residual PD targets around references.

    humanoids / objects / references: one per world (the same spec and reference may be repeated).
    Tensors (torch, on the model's device, float32):
        humanoid_q (N, 7 + D), humanoid_qd (N, 6 + D), object_q (N, 7), object_qd (N, 6): views
            of the Newton state (writes go to the simulation);
        link_pose (N, B, 7), object_pose (N, 7): world poses of the links / object (views);
        hand_contact (N, 2): 1.0 where a hand touches the object (last substep);
        frame (N,) int64: current reference frame; episode_step (N,) int64.
    """

    def __init__(
        self,
        humanoids: Sequence[HumanoidSpec],
        objects: Sequence[ObjectMesh],
        references: Sequence[Reference],
        config: PhysicsConfig | None = None,
        device: str | None = None,
    ):
        import newton
        from newton.sensors import SensorContact

        self.config = config = config or PhysicsConfig()
        if not (len(humanoids) == len(objects) == len(references)):
            raise ValueError("need one humanoid, object and reference per world")
        self.specs = list(humanoids)
        self.model = build_model(humanoids, objects, config, device)
        self.device = self.model.device
        self.num_envs = N = self.model.world_count
        spec = self.specs[0]
        D, B = spec.num_dofs, spec.num_links
        self.num_dofs, self.num_links = D, B
        self.q_per_world, self.qd_per_world = 7 + D + 7, 6 + D + 6
        self.bodies_per_world = B + 1
        if self.model.joint_coord_count != N * self.q_per_world or self.model.body_count != N * self.bodies_per_world:
            raise RuntimeError("unexpected Newton model layout (coordinates or bodies per world)")

        sim = config.sim
        for h in humanoids:  # explicit PD stiffness: sqrt(kp / armature) dt must stay below 2
            worst = float(np.max(np.sqrt(h.kp / h.armature))) * sim.sim_dt
            if worst > 2.0:
                raise ValueError(
                    f"sim dt {sim.sim_dt:.4g} s is unstable for the humanoid's PD gains (sqrt(kp/armature) dt = {worst:.2f} > 2): "
                    "raise sim.substeps or rebuild the humanoid with a larger humanoid.armature_dt"
                )
        self.solver = newton.solvers.SolverMuJoCo(self.model, use_mujoco_cpu=False, **sim.solver_options())
        self.state = self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state)

        # Hand-object contact sensing (contact forces from the MuJoCo solver, last substep).
        hand_bodies = [w * self.bodies_per_world + int(b) for w in range(N) for b in spec.hand_links.reshape(-1)]
        object_bodies = [w * self.bodies_per_world + B for w in range(N)]
        self.contact_sensor = SensorContact(
            self.model,
            sensing_bodies=hand_bodies,
            counterpart_bodies=object_bodies,
            measure_total=False,
            request_contact_attributes=False,
        )
        self.collision_pipeline = newton.CollisionPipeline(
            self.model, rigid_contact_max=self.solver.get_max_contact_count(), soft_contact_max=0
        )
        self.contacts = self.collision_pipeline.contacts()
        self.observables = self.solver.observables(contacts=self.contacts, kinds=self.contact_sensor.solver_observable_kinds)
        self._hand_contact_wp = wp.zeros((N, 2), dtype=wp.float32, device=self.device)

        # Torch views of the simulation state and control.
        q = wp.to_torch(self.state.joint_q).view(N, self.q_per_world)
        qd = wp.to_torch(self.state.joint_qd).view(N, self.qd_per_world)
        self.humanoid_q, self.object_q = q[:, : 7 + D], q[:, 7 + D :]
        self.humanoid_qd, self.object_qd = qd[:, : 6 + D], qd[:, 6 + D :]
        body_q = wp.to_torch(self.state.body_q).view(N, self.bodies_per_world, 7)
        self.link_pose, self.object_pose = body_q[:, :B], body_q[:, B]
        self.target_q = wp.to_torch(self.control.joint_target_q).view(N, self.q_per_world)[:, 7 : 7 + D]
        self.hand_contact = wp.to_torch(self._hand_contact_wp)
        self.torch_device = self.humanoid_q.device

        # References, padded to the longest (T_max) and stacked: (N, T_max, ...).
        self.ref_len = torch.tensor([r.num_frames for r in references], device=self.torch_device)
        T = int(self.ref_len.max())

        def stack(name: str) -> torch.Tensor:
            rows = []
            for r in references:
                a = np.asarray(getattr(r, name), dtype=np.float32)
                rows.append(np.concatenate([a, np.repeat(a[-1:], T - len(a), axis=0)], axis=0))
            return torch.as_tensor(np.stack(rows), device=self.torch_device)

        self.ref_qpos, self.ref_qvel, self.ref_link_pos = stack("qpos"), stack("qvel"), stack("link_pos")
        self.ref_object_pose, self.ref_object_vel = stack("object_pose"), stack("object_vel")
        self.ref_hand_contact = stack("hand_contact")
        self.frame = torch.zeros(N, dtype=torch.long, device=self.torch_device)
        self.episode_step = torch.zeros(N, dtype=torch.long, device=self.torch_device)
        self._rows = torch.arange(N, device=self.torch_device)
        self.dof_lower = torch.as_tensor(np.stack([s.dof_lower for s in self.specs]), dtype=torch.float32, device=self.torch_device)
        self.dof_upper = torch.as_tensor(np.stack([s.dof_upper for s in self.specs]), dtype=torch.float32, device=self.torch_device)

        self.graph = None
        if sim.use_cuda_graph and self.device.is_cuda:
            with wp.ScopedCapture(device=self.device) as capture:
                self._simulate()
            self.graph = capture.graph

    # --- simulation ----------------------------------------------------------------------------

    @property
    def num_actions(self) -> int:
        return self.num_dofs

    def _simulate(self) -> None:
        """One control step: ``substeps`` solver steps in place, contact flags from the last."""
        sim = self.config.sim
        for k in range(sim.substeps):
            last = k == sim.substeps - 1
            self.solver.step(
                self.state, self.state, self.control, self.contacts, sim.sim_dt, observables=self.observables if last else None
            )
        self.contact_sensor.update(self.state, self.contacts, observables=self.observables)
        wp.launch(
            _hand_contact_kernel,
            dim=(self.num_envs, 2),
            inputs=[self.contact_sensor.force_matrix, self.specs[0].hand_links.shape[1], self.config.contact.force_threshold],
            outputs=[self._hand_contact_wp],
            device=self.device,
        )

    def reset(self, env_ids: torch.Tensor | None = None, frames: torch.Tensor | None = None) -> torch.Tensor:
        """Put worlds ``env_ids`` (default all) in their reference state at ``frames`` (default 0;
        clipped to each reference) with zero residual, and return the observations (N, obs_dim)."""
        import newton

        ids = self._rows if env_ids is None else torch.as_tensor(env_ids, device=self.torch_device).long()
        f = torch.zeros_like(ids) if frames is None else torch.as_tensor(frames, device=self.torch_device).long()
        f = torch.minimum(f, self.ref_len[ids] - 1)
        self.humanoid_q[ids] = self.ref_qpos[ids, f]
        self.humanoid_qd[ids] = self.ref_qvel[ids, f]
        self.object_q[ids] = self.ref_object_pose[ids, f]
        self.object_qd[ids] = self.ref_object_vel[ids, f]
        self.target_q[ids] = self.ref_qpos[ids, f, 7:]
        self.hand_contact[ids] = 0.0
        self.frame[ids] = f
        self.episode_step[ids] = 0
        # The solver's per-world warm start (and applied forces) belong to the episode that ended: a
        # reset world starts cold, so that an episode does not depend on the one before it.
        mask = torch.zeros(self.num_envs + 1, dtype=torch.bool, device=self.torch_device)
        mask[ids] = True
        self.solver.reset(self.state, wp.from_torch(mask, dtype=wp.bool), flags=0)
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)
        return self.observations()

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance every world one control step.

        actions: (N, D) in [-1, 1] (clipped): q_target = q_ref[frame + 1] + alpha * a, clipped to
        the joint limits. Returns (observations (N, obs_dim), reward (N,), terminated (N,) bool,
        truncated (N,) bool). Worlds are not reset automatically: call ``reset`` on finished ones.
        """
        nxt = torch.minimum(self.frame + 1, self.ref_len - 1)
        a = torch.clamp(actions.to(self.torch_device, torch.float32), -1.0, 1.0)
        target = self.ref_qpos[self._rows, nxt, 7:] + self.config.ppo.action_alpha * a
        self.target_q.copy_(torch.maximum(torch.minimum(target, self.dof_upper), self.dof_lower))
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self._simulate()
        self.frame = nxt
        self.episode_step += 1
        terminated = self.terminated()
        truncated = (~terminated) & (
            (self.frame >= self.ref_len - 1) | (self.episode_step >= self.config.ppo.episode_length)
        )
        return self.observations(), self.reward(), terminated, truncated

    # --- errors, termination, reward, observations ------------------------------------------------

    def body_error(self) -> torch.Tensor:
        """(N,) mean distance of the link origins from the reference's at the current frame [m]."""
        ref = self.ref_link_pos[self._rows, self.frame]
        return torch.linalg.norm(self.link_pose[..., :3] - ref, dim=-1).mean(dim=-1)

    def object_error(self) -> torch.Tensor:
        """(N,) distance of the object from its reference position at the current frame [m]."""
        return torch.linalg.norm(self.object_pose[:, :3] - self.ref_object_pose[self._rows, self.frame, :3], dim=-1)

    def terminated(self) -> torch.Tensor:
        """(N,) bool: failed per the physics-success criteria (body / object error, fallen root)."""
        t = self.config.termination
        return (
            (self.body_error() > t.max_body_error)
            | (self.object_error() > t.max_object_error)
            | (self.link_pose[:, 0, 2] < t.min_root_height)
        )

    def reward(self) -> torch.Tensor:
        """(N,) imitation reward per ``RewardConfig`` at the current frame (contact term after the
        warm-up): r = sum_x w_x exp(-scale_x e_x), e_x mean squared errors."""
        r = self.config.reward
        rows, f = self._rows, self.frame
        e_pose = ((self.link_pose[..., :3] - self.ref_link_pos[rows, f]) ** 2).sum(-1).mean(-1)
        e_vel = ((self.humanoid_qd[:, 6:] - self.ref_qvel[rows, f, 6:]) ** 2).mean(-1)
        e_contact = ((self.hand_contact - self.ref_hand_contact[rows, f]) ** 2).mean(-1)
        q_obj, q_ref = self.object_pose[:, 3:], self.ref_object_pose[rows, f, 3:]
        angle = 2.0 * torch.acos(torch.clamp(torch.abs((q_obj * q_ref).sum(-1)), max=1.0))
        e_obj = ((self.object_pose[:, :3] - self.ref_object_pose[rows, f, :3]) ** 2).sum(-1) + 0.1 * angle**2
        contact_on = (self.episode_step >= r.contact_warmup_steps).float()
        return (
            r.w_pose * torch.exp(-r.scale_pose * e_pose)
            + r.w_vel * torch.exp(-r.scale_vel * e_vel)
            + r.w_contact * contact_on * torch.exp(-r.scale_contact * e_contact)
            + r.w_obj * torch.exp(-r.scale_obj * e_obj)
        )

    def human_object_penetration(self) -> np.ndarray:
        """(N,) deepest penetration [m] (>= 0) between any humanoid geom and the object in each
        world among the solver's current contacts (0 where none). Host-side diagnostic (syncs)."""
        data, mjm = self.solver.mjw_data, self.solver.mjw_model
        n = min(int(data.nacon.numpy()[0]), data.contact.dist.shape[0])
        depth = np.zeros(self.num_envs)
        if n == 0:
            return depth
        dist = data.contact.dist.numpy()[:n]
        geom = data.contact.geom.numpy()[:n]
        world = data.contact.worldid.numpy()[:n]
        geom_body = mjm.geom_bodyid.numpy()
        to_newton = self.solver.mjc_body_to_newton.numpy()  # (nworld, nbody) global Newton body, -1 world
        local = to_newton[world[:, None], geom_body[geom]] % self.bodies_per_world  # (n, 2)
        valid = (to_newton[world[:, None], geom_body[geom]] >= 0).all(axis=1)
        is_obj = local == self.num_links
        pair = valid & (is_obj[:, 0] ^ is_obj[:, 1])
        np.maximum.at(depth, world[pair], np.maximum(-dist[pair], 0.0))
        return depth

    @property
    def obs_dim(self) -> int:
        return 39 + 3 * self.num_dofs

    def observations(self) -> torch.Tensor:
        """(N, obs_dim) float32, in world axes: root height (1), root quaternion (4), hinge angles (D)
        and rates (D), root linear / angular velocity (6), next reference hinge angles minus current
        (D), next reference root position minus current (3) and quaternion (4), object position
        relative to the root (3), quaternion (4), velocity (6), next reference object position minus
        current (3), hand contact flags (2) and their next reference (2), reference progress (1)."""
        rows = self._rows
        nxt = torch.minimum(self.frame + 1, self.ref_len - 1)
        q, qd = self.humanoid_q, self.humanoid_qd
        root = q[:, :3]
        return torch.cat(
            [
                root[:, 2:3],
                q[:, 3:7],
                q[:, 7:],
                qd[:, 6:],
                qd[:, :6],
                self.ref_qpos[rows, nxt, 7:] - q[:, 7:],
                self.ref_qpos[rows, nxt, :3] - root,
                self.ref_qpos[rows, nxt, 3:7],
                self.object_q[:, :3] - root,
                self.object_q[:, 3:],
                self.object_qd,
                self.ref_object_pose[rows, nxt, :3] - self.object_q[:, :3],
                self.hand_contact,
                self.ref_hand_contact[rows, nxt],
                (self.frame.float() / (self.ref_len - 1).clamp(min=1).float())[:, None],
            ],
            dim=1,
        )
