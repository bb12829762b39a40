"""The simulated humanoid as a UsdPhysics articulation, written from the MuJoCo model that was
simulated (``Simulation.model_mjb``), so a scene's humanoid is the one that produced its motion.

Prim layout (under ``/World/Humanoid``, which carries ``ArticulationRootAPI``; floating base)::

    Links/<link>                  Xform + RigidBodyAPI + MassAPI (mass, centre of mass, principal
                                  inertia and axes), animated translate + orient (world)
    Links/<link>/Collision/geom_N Cube / Capsule / Sphere + CollisionAPI (purpose guide)
    Joints/<link>                 parent link -> link:
                                  * three hinges (x, y, z of the link frame): a UsdPhysics.Joint
                                    (D6) with the translations locked and LimitAPI + angular DriveAPI
                                    on rotX / rotY / rotZ;
                                  * one hinge: a RevoluteJoint whose joint frame's x is the hinge
                                    axis, LimitAPI + DriveAPI "angular".

USD angles are degrees: limits are the model's ranges in degrees and drive stiffness / damping are
the PD gains per degree (kp [N m/rad] x pi / 180), as UsdPhysics defines them; importers (Newton's
``add_usd``) convert back. Armature and passive joint damping are MuJoCo-specific and stay in the
MJB that travels beside the scene (``simulation/<id>.npz``).
"""

from __future__ import annotations

import re

import numpy as np

from hahoi_batch.geometry import rotations as rot

HINGE = 3  # mujoco.mjtJoint.mjJNT_HINGE
FREE = 0
GEOM_SPHERE, GEOM_CAPSULE, GEOM_BOX = 2, 3, 6
_DEG = np.pi / 180.0


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def _gf_quatf(xyzw):
    from pxr import Gf

    x, y, z, w = (float(v) for v in xyzw)
    return Gf.Quatf(w, x, y, z)


def _quat_x_to(axis: np.ndarray) -> np.ndarray:
    """xyzw rotation taking +x onto the unit ``axis``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.clip(x @ axis, -1.0, 1.0))
    v = np.cross(x, axis)
    s = float(np.linalg.norm(v))
    if s < 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0]) if c > 0 else np.array([0.0, 0.0, 1.0, 0.0])
    half = 0.5 * np.arctan2(s, c)
    return np.concatenate([v / s * np.sin(half), [np.cos(half)]])


def humanoid_bodies(model) -> np.ndarray:
    """MuJoCo body ids of the humanoid's links: the subtree of the first free body (pelvis first)."""
    m = model
    roots = [b for b in range(1, m.nbody) if m.body_parentid[b] == 0 and m.body_jntnum[b] > 0 and m.jnt_type[m.body_jntadr[b]] == FREE]
    if not roots:
        raise ValueError("the MuJoCo model has no free-floating body")
    root = roots[0]
    return np.array([b for b in range(1, m.nbody) if m.body_rootid[b] == root])


def link_names(model, bodies: np.ndarray) -> list[str]:
    """Prim-safe short names of ``bodies``: each MuJoCo body name minus its parent's (Newton's
    conversion prefixes every body with its ancestors' names)."""
    m = model
    out, seen = [], set()
    for b in bodies:
        name, parent = m.body(int(b)).name, m.body(int(m.body_parentid[b])).name
        short = name[len(parent) + 1 :] if parent and name.startswith(parent + "_") else name.split("worldbody_")[-1]
        short = re.sub(r"[^A-Za-z0-9_]", "_", short) or f"link_{int(b)}"
        if short[0].isdigit():
            short = "_" + short
        while short in seen:
            short += "_"
        seen.add(short)
        out.append(short)
    return out


def body_poses(model, qpos: np.ndarray, bodies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of ``bodies`` for each MuJoCo ``qpos`` (T, nq): positions (T, B, 3) [m] and
    quaternions (T, B, 4) xyzw."""
    import mujoco

    d = mujoco.MjData(model)
    T = len(qpos)
    pos = np.empty((T, len(bodies), 3))
    quat = np.empty((T, len(bodies), 4))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        pos[t] = d.xpos[bodies]
        quat[t] = _wxyz_to_xyzw(d.xquat[bodies])
    return pos, quat


def write_humanoid(stage, root: str, model, pos: np.ndarray, quat: np.ndarray, animate) -> None:
    """Author the articulation of ``model``'s humanoid under ``root`` (an Xform path).

    pos (T, B, 3) [m], quat (T, B, 4) xyzw: world poses of the links (``body_poses``);
    ``animate(xformable, pos (T, 3), quat (T, 4))`` writes one sample per frame.
    """
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics

    m = model
    bodies = humanoid_bodies(m)
    names = link_names(m, bodies)
    links_path, joints_path = f"{root}/Links", f"{root}/Joints"
    humanoid = UsdGeom.Xform.Define(stage, root)
    UsdPhysics.ArticulationRootAPI.Apply(humanoid.GetPrim())
    humanoid.GetPrim().CreateAttribute("hahoi:humanoid", Sdf.ValueTypeNames.String, custom=True).Set("simulated")
    UsdGeom.Scope.Define(stage, links_path)
    UsdGeom.Scope.Define(stage, joints_path)
    path_of = {int(b): Sdf.Path(f"{links_path}/{n}") for b, n in zip(bodies, names)}

    # actuator of each hinge: (kp, kd) from MuJoCo's position actuator (gain kp, bias -kp q - kd qdot)
    gains = {}
    for a in range(m.nu):
        j = int(m.actuator_trnid[a, 0])
        gains[j] = (float(m.actuator_gainprm[a, 0]), float(-m.actuator_biasprm[a, 2]))

    for i, b in enumerate(bodies):
        b = int(b)
        link = UsdGeom.Xform.Define(stage, path_of[b])
        prim = link.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        mass = UsdPhysics.MassAPI.Apply(prim)
        mass.CreateMassAttr(float(m.body_mass[b]))
        mass.CreateCenterOfMassAttr(Gf.Vec3f(*m.body_ipos[b].tolist()))
        mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*m.body_inertia[b].tolist()))
        mass.CreatePrincipalAxesAttr(_gf_quatf(_wxyz_to_xyzw(m.body_iquat[b])))
        animate(link, pos[:, i], quat[:, i])
        collision = UsdGeom.Scope.Define(stage, path_of[b].AppendChild("Collision"))
        for k, g in enumerate(np.flatnonzero(np.asarray(m.geom_bodyid) == b)):
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue  # visual only
            _write_geom(stage, collision.GetPath().AppendChild(f"geom_{k}"), m, int(g))

        jnts = [j for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])] if m.body_jntnum[b] > 0 else []
        if not jnts or m.jnt_type[jnts[0]] == FREE:
            continue  # the floating base
        if any(m.jnt_type[j] != HINGE for j in jnts):
            raise ValueError(f"link {names[i]}: only hinge joints can be written (types {[int(m.jnt_type[j]) for j in jnts]})")
        parent = int(m.body_parentid[b])
        frame0 = _wxyz_to_xyzw(m.body_quat[b])  # child frame in the parent at q = 0
        jp = Sdf.Path(f"{joints_path}/{names[i]}")
        if len(jnts) == 3 and np.allclose([m.jnt_axis[j] for j in jnts], np.eye(3), atol=1e-6):
            joint = UsdPhysics.Joint.Define(stage, jp)
            axes = ("rotX", "rotY", "rotZ")
            local = np.array([0.0, 0.0, 0.0, 1.0])
            for t in ("transX", "transY", "transZ"):  # low > high locks the axis
                lim = UsdPhysics.LimitAPI.Apply(joint.GetPrim(), t)
                lim.CreateLowAttr(1.0)
                lim.CreateHighAttr(-1.0)
        elif len(jnts) == 1:
            joint = UsdPhysics.RevoluteJoint.Define(stage, jp)
            joint.CreateAxisAttr(UsdPhysics.Tokens.x)
            axes = ("angular",)
            local = _quat_x_to(np.asarray(m.jnt_axis[jnts[0]], np.float64))
        else:
            raise ValueError(f"link {names[i]}: {len(jnts)} hinges not along x, y, z cannot be written as one joint")
        joint.CreateBody0Rel().SetTargets([path_of[parent]])
        joint.CreateBody1Rel().SetTargets([path_of[b]])
        joint.CreateLocalPos0Attr(Gf.Vec3f(*m.body_pos[b].tolist()))
        joint.CreateLocalRot0Attr(_gf_quatf(rot.multiply(frame0, local)))
        joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        joint.CreateLocalRot1Attr(_gf_quatf(local))
        for axis, j in zip(axes, jnts):
            lo, hi = (float(v) / _DEG for v in m.jnt_range[j])
            if axis == "angular":
                if m.jnt_limited[j]:
                    joint.CreateLowerLimitAttr(lo)
                    joint.CreateUpperLimitAttr(hi)
            elif m.jnt_limited[j]:
                lim = UsdPhysics.LimitAPI.Apply(joint.GetPrim(), axis)
                lim.CreateLowAttr(lo)
                lim.CreateHighAttr(hi)
            if j in gains:
                kp, kd = gains[j]
                drive = UsdPhysics.DriveAPI.Apply(joint.GetPrim(), axis)
                drive.CreateTypeAttr(UsdPhysics.Tokens.force)
                drive.CreateStiffnessAttr(kp * _DEG)
                drive.CreateDampingAttr(kd * _DEG)
                drive.CreateTargetPositionAttr(0.0)
                if m.jnt_actfrclimited[j]:
                    drive.CreateMaxForceAttr(float(np.max(np.abs(m.jnt_actfrcrange[j]))))


def _write_geom(stage, path, m, g: int) -> None:
    """One collision geom of the MuJoCo model (box, capsule or sphere) at its pose in the link."""
    from pxr import Gf, UsdGeom, UsdPhysics

    size = np.asarray(m.geom_size[g], np.float64)
    kind = int(m.geom_type[g])
    if kind == GEOM_BOX:
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(2.0)
        geom.CreateExtentAttr([Gf.Vec3f(-1.0, -1.0, -1.0), Gf.Vec3f(1.0, 1.0, 1.0)])
    elif kind == GEOM_CAPSULE:
        geom = UsdGeom.Capsule.Define(stage, path)
        r, h = float(size[0]), 2.0 * float(size[1])
        geom.CreateAxisAttr(UsdGeom.Tokens.z)
        geom.CreateRadiusAttr(r)
        geom.CreateHeightAttr(h)
        geom.CreateExtentAttr([Gf.Vec3f(-r, -r, -0.5 * h - r), Gf.Vec3f(r, r, 0.5 * h + r)])
    elif kind == GEOM_SPHERE:
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(float(size[0]))
    else:
        raise ValueError(f"geom {g}: MuJoCo geom type {kind} is not written to USD (box, capsule, sphere)")
    geom.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Vec3f(*m.geom_pos[g].tolist()))
    geom.AddOrientOp(UsdGeom.XformOp.PrecisionFloat).Set(_gf_quatf(_wxyz_to_xyzw(m.geom_quat[g])))
    if kind == GEOM_BOX:
        geom.AddScaleOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Vec3f(*size.tolist()))
    geom.CreatePurposeAttr(UsdGeom.Tokens.guide)
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
