"""The CPU controller: sampling-based receding-horizon control over residual PD targets on MuJoCo's
C engine.

Per control step t -> t + 1 (one reference frame), from the simulated state:

1. the plan (residuals for the next ``horizon`` control steps) is shifted by one step;
2. ``samples - 1`` perturbations of it are drawn (Gaussian at ``knots`` spline knots, linear in
   between; trunk / legs and arms with their own scale, fingers, thumbs and toes unperturbed);
3. every candidate is rolled out open-loop with ``mujoco.rollout`` (threads), PD targets
   nominal + residual, where the nominal is the inverse-dynamics feed-forward target
   (``inverse.feed_forward``) or the reference itself;
4. the new plan is the mean of the ``elite`` cheapest candidates (link, root and object tracking
   cost over the horizon plus the residuals' size): a cross-entropy step, which with one elite is
   MuJoCo MPC's predictive sampling; its first step is applied to the simulation;
5. when the simulated state fails, or drifts past the rewind errors, the controller goes back
   ``rewind_frames`` to the exact saved state and plans that stretch again (``rewinds`` times).

The residual PD action q_target = q_nominal + u is the same action space as the PPO policy's. The
kept trajectory is one continuous simulation: its PD targets and initial state are returned, and
``replay`` reproduces it bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.env import Reference
from hahoi_batch.stages.physics.mjc import MjcWorld, full_state, reset_data

_UNPERTURBED = ("finger", "thumb", "toes")
_ARM = ("clavicle", "upper_arm", "forearm", "hand", "neck", "head")


def noise_scale(dof_names: tuple[str, ...], config: PhysicsConfig) -> np.ndarray:
    """(D,) perturbation standard deviation [rad] per hinge."""
    c = config.mpc
    out = np.full(len(dof_names), c.noise_body)
    for i, name in enumerate(dof_names):
        if any(k in name for k in _UNPERTURBED):
            out[i] = 0.0
        elif any(k in name for k in _ARM):
            out[i] = c.noise_arms
    return out


@dataclass
class Tracked:
    """One simulated rollout at the control rate (T frames simulated, D hinges, B links).

    qpos (T, 7 + D) humanoid coordinates (Newton layout, xyzw); object_pose (T, 7); link_pos
    (T, B, 3) [m]; hand_contact (T, 2) {0, 1}; body_error / object_error / root_height /
    penetration / reward (T,); controls (T - 1, D): the PD targets [rad] applied from frame t to
    t + 1; initial_state: MuJoCo ``mjSTATE_FULLPHYSICS`` state at frame 0; terminated_at: first
    frame that met a failure criterion (-1: none; the rollout stops there); rewinds: how often
    the controller went back to plan a stretch again (``MPCConfig.rewinds``).
    """

    qpos: np.ndarray
    object_pose: np.ndarray
    link_pos: np.ndarray
    hand_contact: np.ndarray
    body_error: np.ndarray
    object_error: np.ndarray
    root_height: np.ndarray
    penetration: np.ndarray
    reward: np.ndarray
    controls: np.ndarray
    initial_state: np.ndarray
    terminated_at: int
    rewinds: int = 0

    @property
    def length(self) -> int:
        return int(self.qpos.shape[0])


class Observer:
    """Reads what the stage records from a simulated ``MjData``: poses, errors, hand contact."""

    def __init__(self, world: MjcWorld, reference: Reference, config: PhysicsConfig):
        self.world, self.ref, self.config = world, reference, config
        m = world.model
        geom_body = np.asarray(m.geom_bodyid)
        self._hand_of_geom = np.full(m.ngeom, -1)
        for s in (0, 1):
            self._hand_of_geom[world.hand_geoms[s]] = s
        self._is_object = geom_body == world.object_body
        self._is_humanoid = np.isin(geom_body, world.link_body)

    def read(self, d, frame: int) -> dict:
        import mujoco

        w, ref = self.world, self.ref
        m = w.model
        link_pos = np.array(d.xpos[w.link_body])
        obj = w.object_pose(np.asarray(d.qpos))
        hand = np.zeros(2)
        pen = 0.0
        f = np.zeros(6)
        threshold = self.config.contact.force_threshold
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._is_object[g1] == self._is_object[g2]:
                continue
            other = g2 if self._is_object[g1] else g1
            if not self._is_humanoid[other]:
                continue
            pen = max(pen, -float(c.dist))
            s = self._hand_of_geom[other]
            if s >= 0 and hand[s] == 0.0:
                mujoco.mj_contactForce(m, d, i, f)
                hand[s] = float(f[0] > threshold)
        body_error = float(np.linalg.norm(link_pos - ref.link_pos[frame], axis=1).mean())
        object_error = float(np.linalg.norm(obj[:3] - ref.object_pose[frame, :3]))
        return {
            "qpos": w.humanoid_qpos(np.asarray(d.qpos)),
            "object_pose": obj,
            "link_pos": link_pos,
            "hand_contact": hand,
            "body_error": body_error,
            "object_error": object_error,
            "root_height": float(link_pos[0, 2]),
            "penetration": pen,
            "reward": self.reward(d, link_pos, obj, hand, frame),
        }

    def reward(self, d, link_pos, obj, hand, frame: int) -> float:
        """The imitation reward of ``env.HOIEnv.reward`` for this state (the contact term counts
        after the warm-up, counted from frame 0)."""
        r, ref = self.config.reward, self.ref
        D = self.world.spec.num_dofs
        e_pose = float(((link_pos - ref.link_pos[frame]) ** 2).sum(-1).mean())
        e_vel = float(((np.asarray(d.qvel[6 : 6 + D]) - ref.qvel[frame, 6:]) ** 2).mean())
        e_contact = float(((hand - ref.hand_contact[frame]) ** 2).mean())
        dot = abs(float(np.dot(obj[3:], ref.object_pose[frame, 3:])))
        angle = 2.0 * np.arccos(min(dot, 1.0))
        e_obj = float(((obj[:3] - ref.object_pose[frame, :3]) ** 2).sum()) + 0.1 * angle**2
        contact_on = float(frame >= r.contact_warmup_steps)
        return float(
            r.w_pose * np.exp(-r.scale_pose * e_pose)
            + r.w_vel * np.exp(-r.scale_vel * e_vel)
            + r.w_contact * contact_on * np.exp(-r.scale_contact * e_contact)
            + r.w_obj * np.exp(-r.scale_obj * e_obj)
        )

    def failed(self, obs: dict) -> bool:
        t = self.config.termination
        if not (np.isfinite(obs["body_error"]) and np.isfinite(obs["object_error"])):
            return True  # the simulation diverged
        return obs["body_error"] > t.max_body_error or obs["object_error"] > t.max_object_error or obs["root_height"] < t.min_root_height


def _collect(obs: list[dict], controls: list[np.ndarray], initial_state: np.ndarray, terminated_at: int, D: int) -> Tracked:
    keys = ("qpos", "object_pose", "link_pos", "hand_contact", "body_error", "object_error", "root_height", "penetration", "reward")
    arr = {k: np.asarray([o[k] for o in obs], dtype=np.float64) for k in keys}
    return Tracked(**arr, controls=np.asarray(controls, dtype=np.float64).reshape(-1, D), initial_state=initial_state, terminated_at=terminated_at)


def track(world: MjcWorld, reference: Reference, nominal: np.ndarray, config: PhysicsConfig, progress=None) -> Tracked:
    """Simulate ``reference`` (T frames at the control rate) under predictive sampling around the
    ``nominal`` PD targets (T, D) [rad]; stops at the first failed frame. ``progress(t, T)`` is
    called after every control step when given."""
    import mujoco
    import mujoco.rollout

    c, sim = config.mpc, config.sim
    m = world.model
    spec = world.spec
    D, T, S = spec.num_dofs, reference.num_frames, sim.substeps
    N, H, K = c.samples, c.horizon, max(1, min(c.knots, c.horizon))
    sigma = noise_scale(spec.dof_names, config)
    lo, hi = spec.dof_lower, spec.dof_upper
    # (H, K) linear interpolation weights of the knots
    knot_t = np.linspace(0.0, H - 1, K) if K > 1 else np.zeros(1)
    interp = np.stack([np.interp(np.arange(H), knot_t, np.eye(K)[k]) for k in range(K)], axis=1) if K > 1 else np.ones((H, 1))
    rng = np.random.default_rng(c.seed)
    state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    qpos_at = 1  # FULLPHYSICS = time, qpos, qvel, ...

    d = reset_data(world, reference, 0)
    scratch = mujoco.MjData(m)
    datas = [mujoco.MjData(m) for _ in range(c.threads)]
    observer = Observer(world, reference, config)
    initial_state = full_state(world, d)
    x0 = initial_state.copy()  # the planning start, refreshed every control step
    obs = [observer.read(d, 0)]
    controls: list[np.ndarray] = []
    terminated_at = 0 if observer.failed(obs[0]) else -1
    plan = np.zeros((H, D))
    w_body, w_root, w_obj = c.w_body, c.w_root, c.w_object
    # rewinds: the exact simulation state (warm start included, so a replay of the kept controls
    # from the initial state is bit-identical) and the plan at every frame simulated so far
    exact = mujoco.mjtState.mjSTATE_INTEGRATION
    saved = [(np.empty(mujoco.mj_stateSize(m, exact)), plan.copy())]
    mujoco.mj_getState(m, d, saved[0][0], exact)
    rewinds = 0
    drift_tries: dict[int, int] = {}  # rewind_frames-long stretch -> drift rewinds there
    with mujoco.rollout.Rollout(nthread=c.threads) as roller:
        t = 0
        while t < T - 1 and terminated_at < 0:
            mujoco.mj_getState(m, d, x0, state_spec)
            plan = np.concatenate([plan[1:], plan[-1:]])
            noise = rng.standard_normal((N, K, D)) * sigma
            noise[0] = 0.0
            cand = np.clip(plan[None] + np.einsum("hk,nkd->nhd", interp, noise), -c.max_residual, c.max_residual)
            frames = np.minimum(np.arange(t + 1, t + 1 + H), T - 1)
            ctrl = np.clip(nominal[frames][None] + cand, lo, hi)  # (N, H, D)
            states, _ = roller.rollout(m, datas, np.tile(x0, (N, 1)), np.repeat(ctrl, S, axis=1))
            # residual effort: without it the plan random-walks in the hinges the cost cannot see
            cost = c.w_residual * (cand**2).mean(axis=2).sum(axis=1)
            for h, f in enumerate(frames):
                q_ref = reference.qpos[f, 3:7]
                q_ref_wxyz = np.array([q_ref[3], q_ref[0], q_ref[1], q_ref[2]])
                for n in range(N):
                    scratch.qpos[:] = states[n, h * S + S - 1, qpos_at : qpos_at + m.nq]
                    mujoco.mj_kinematics(m, scratch)
                    lp = scratch.xpos[world.link_body]
                    e_body = ((lp - reference.link_pos[f]) ** 2).sum(-1).mean()
                    e_root = ((lp[0] - reference.link_pos[f, 0]) ** 2).sum() + 1.0 - float(np.dot(scratch.xquat[world.link_body[0]], q_ref_wxyz)) ** 2
                    e_obj = ((scratch.xpos[world.object_body] - reference.object_pose[f, :3]) ** 2).sum()
                    cost[n] += w_body * e_body + w_root * e_root + w_obj * e_obj
            if c.elite > 1:
                # cross-entropy step: the mean of the cheapest candidates; averaging cancels the
                # noise in the many hinges the cost does not see, which argmin would keep
                plan = cand[np.argsort(cost)[: c.elite]].mean(axis=0)
            else:
                plan = cand[int(np.argmin(cost))]
            # float32 values: the replay record stores float32 targets, and a chaotic contact
            # rollout would not survive their rounding (cm-level drift in 30 frames)
            u = np.clip(nominal[frames[0]] + plan[0], lo, hi).astype(np.float32).astype(np.float64)
            d.ctrl[:] = u
            controls.append(u.copy())
            for _ in range(S):
                mujoco.mj_step(m, d)
            t += 1
            o = observer.read(d, t)
            obs.append(o)
            x = np.empty_like(saved[0][0])
            mujoco.mj_getState(m, d, x, exact)
            saved.append((x, plan.copy()))
            failed = observer.failed(o)
            stretch = t // c.rewind_frames
            # a drift that comes back however the stretch is planned is the reference's (one the
            # simulation cannot follow closer): after rewind_drift_tries it is accepted, so the
            # rewinds left serve failures
            drifting = (o["body_error"] > c.rewind_body_error or o["object_error"] > c.rewind_object_error) \
                and drift_tries.get(stretch, 0) < c.rewind_drift_tries
            if (failed or drifting) and rewinds < c.rewinds:
                # go back and plan that stretch again with new samples (the rng has moved on)
                rewinds += 1
                if not failed:
                    drift_tries[stretch] = drift_tries.get(stretch, 0) + 1
                t = max(0, t - c.rewind_frames)
                del obs[t + 1 :], controls[t:], saved[t + 1 :]
                mujoco.mj_setState(m, d, saved[t][0], exact)  # mj_step needs nothing else
                plan = saved[t][1].copy()
            elif failed:
                terminated_at = t
            if progress is not None:
                progress(t, T)
    tracked = _collect(obs, controls, initial_state, terminated_at, D)
    tracked.rewinds = rewinds
    return tracked


def replay(world: MjcWorld, reference: Reference, initial_state: np.ndarray, controls: np.ndarray, config: PhysicsConfig) -> Tracked:
    """Re-simulate stored PD targets (T - 1, D) from a stored ``initial_state``: the same
    trajectory as the ``track`` that produced them (MuJoCo is deterministic on one machine)."""
    import mujoco

    m = world.model
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, np.asarray(initial_state, np.float64), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(m, d)
    observer = Observer(world, reference, config)
    obs = [observer.read(d, 0)]
    for t, u in enumerate(controls):
        d.ctrl[:] = u
        for _ in range(config.sim.substeps):
            mujoco.mj_step(m, d)
        obs.append(observer.read(d, min(t + 1, reference.num_frames - 1)))
    return _collect(obs, list(controls), np.asarray(initial_state), -1, world.spec.num_dofs)
