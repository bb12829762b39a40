"""Feed-forward PD targets from contact-aware inverse dynamics of the reference.

A PD drive only pushes when it is off its target, so a humanoid that tracks q_ref with PD alone
sags under its own weight and the load it carries (a stance knee at kp ~1000 N m/rad is ~0.1 rad
low under body weight) and lags every motion (the -kd qdot term). Both are known in advance from
the reference: per frame, the generalised force the motion needs (``mj_inverse`` with constraints
off: M qacc + bias) must be supplied by the hinge torques and the contact forces, since the root
and the object are unactuated. We find contact forces that supply the root's and the object's
share (non-negative combinations of friction-pyramid edges at the reference's contacts: feet on the
ground, hands on the object, the object on the ground; ``scipy.optimize.nnls`` with a small
regularisation) and give the rest to the hinges. A position actuator produces
kp (ctrl - q) - kd qdot, so the target that yields torque tau at the reference state is

    ctrl = q_ref + (tau + kd qdot_ref) / kp,

clipped to the effort limit. The residual of the root / object rows (what no contact could supply)
measures how far the reference is from physically feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hahoi_batch.stages.physics.config import FeedForwardConfig
from hahoi_batch.stages.physics.env import Reference
from hahoi_batch.stages.physics.mjc import MjcWorld


@dataclass
class FeedForward:
    """Per reference frame (T frames, D hinges).

    target: (T, D) PD targets [rad]; torque: (T, D) hinge torques [N m] they produce at the
    reference state; residual: (T,) norm of the root + object generalised force no contact could
    supply [N, N m] (0 for a dynamically consistent reference).
    """

    target: np.ndarray
    torque: np.ndarray
    residual: np.ndarray


def _accelerations(qvel: np.ndarray, fps: float) -> np.ndarray:
    return np.gradient(qvel, 1.0 / fps, axis=0) if len(qvel) > 1 else np.zeros_like(qvel)


def feed_forward(world: MjcWorld, reference: Reference, fps: float, config: FeedForwardConfig | None = None) -> FeedForward:
    """Feed-forward PD targets of ``reference`` (at control rate ``fps``) in ``world`` (see the
    module docstring; ``config``: margins, friction and regularisation of the contact forces)."""
    import copy

    import mujoco
    from scipy.optimize import nnls

    config = config or FeedForwardConfig()
    contact_margin, friction, regularization = config.contact_margin, config.friction, config.regularization

    m = copy.copy(world.model)  # contacts within the margin, for the reference's contact points
    m.geom_margin[:] = contact_margin
    d = mujoco.MjData(m)
    m_inv = copy.copy(world.model)  # constraints off: qfrc_inverse is the motion's own need
    m_inv.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d_inv = mujoco.MjData(m_inv)
    spec = world.spec
    D = spec.num_dofs
    T = reference.num_frames
    nv = m.nv
    rows = np.r_[0:6, 6 + D : 12 + D]  # unactuated: humanoid root, object
    # Newton-layout velocities -> MuJoCo, then finite-difference accelerations.
    mq = np.empty((T, m.nq))
    mv = np.empty((T, nv))
    for t in range(T):
        mq[t], mv[t] = world.to_mj(reference.qpos[t], reference.qvel[t], reference.object_pose[t], reference.object_vel[t])
    qacc = _accelerations(mv, fps)
    # pyramid edges: normal +- mu * each tangent (contact frame rows: normal, t1, t2)
    edges = np.array([[1, friction, 0], [1, -friction, 0], [1, 0, friction], [1, 0, -friction]], dtype=np.float64)
    jacp = np.zeros((3, nv))
    torque = np.zeros((T, D))
    residual = np.zeros(T)
    body_mass = float(spec.total_mass)
    scale = 1.0 / (body_mass * 9.81)  # balance rows in units of body weight
    hand_bodies = [set(int(b) for b in world.link_body[spec.hand_links[s]]) for s in (0, 1)]
    grip = config.grip * float(world.model.body_mass[world.object_body]) * 9.81 * scale  # per hand, body weights
    for t in range(T):
        d_inv.qpos[:] = d.qpos[:] = mq[t]
        d_inv.qvel[:] = mv[t]
        d_inv.qacc[:] = qacc[t]
        mujoco.mj_inverse(m_inv, d_inv)
        need = d_inv.qfrc_inverse.copy()  # (nv,) generalised force the motion needs
        mujoco.mj_fwdPosition(m, d)  # kinematics and contacts at the reference pose
        cols, hand_of = [], []
        on_ground = False  # the object rests on the floor: pushed or about to be lifted, not held
        for c in d.contact[: d.ncon]:
            if c.dist > contact_margin:
                continue
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            side = -1
            on_ground |= {b1, b2} == {0, world.object_body}
            if world.object_body in (b1, b2):
                other = b2 if b1 == world.object_body else b1
                side = 0 if other in hand_bodies[0] else 1 if other in hand_bodies[1] else -1
            frame = np.asarray(c.frame).reshape(3, 3)  # rows: normal (from geom1 to geom2), tangents
            # generalised force of a unit world force f on b2 at p (and -f on b1)
            G = np.zeros((nv, 3))
            for b, sign in ((b2, 1.0), (b1, -1.0)):
                if b == 0:
                    continue
                mujoco.mj_jac(m, d, jacp, None, c.pos, b)
                G += sign * jacp.T
            cols.append(G @ (edges @ frame).T)  # (nv, 4)
            hand_of.append(side)
        f_gen = np.zeros(nv)
        if cols:
            A = np.concatenate(cols, axis=1)  # (nv, 4C)
            # unknowns in units of body weight, so the regularisation is unit-less too; a grasping
            # hand presses with at least ``grip`` x the object's weight (spread over its contacts):
            # beta = beta_min + beta', beta' >= 0
            k = A.shape[1]
            hand = np.repeat(np.asarray(hand_of), 4)
            beta_min = np.zeros(k)
            if (hand >= 0).any() and reference.hand_contact[t].max() > 0.5 and not on_ground:
                for s in (0, 1):
                    on = hand == s
                    if on.any():
                        beta_min[on] = grip / on.sum()
            A_rows = A[rows]
            b_rows = need[rows] * scale - A_rows @ beta_min
            A_reg = np.concatenate([A_rows, np.sqrt(regularization) * np.eye(k)], axis=0)
            b_reg = np.concatenate([b_rows, -np.sqrt(regularization) * beta_min])
            beta, _ = nnls(A_reg, b_reg, maxiter=20 * k)
            f_gen = A @ (beta + beta_min) / scale
        residual[t] = float(np.linalg.norm((need - f_gen)[rows]))
        torque[t] = (need - f_gen)[6 : 6 + D]
    torque = np.clip(torque, -spec.effort_limit, spec.effort_limit)
    hinge_vel = reference.qvel[:, 6 : 6 + D]
    target = reference.qpos[:, 7 : 7 + D] + (torque + spec.kd * hinge_vel) / spec.kp
    return FeedForward(target=np.clip(target, spec.dof_lower, spec.dof_upper), torque=torque, residual=residual)
