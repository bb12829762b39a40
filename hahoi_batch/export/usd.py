"""USD scene of one sequence (``scenes/<sequence_id>.usdc``) and its checker.

Prim layout written by :func:`write_scene` (z-up, metres, kilograms, one time code per frame)::

    /World                              Xform, defaultPrim; hahoi:sequence_id,
                                        hahoi:trajectory_kind, hahoi:schema_version, hahoi:body_model
    /World/PhysicsScene                 UsdPhysics.Scene, gravity (0, 0, -1) * 9.81 m/s^2
    /World/Ground                       UsdGeom.Plane (z = 0) + CollisionAPI
    /World/Humanoid                     Xform + ArticulationRootAPI
    /World/Humanoid/Links/<joint>       Xform + RigidBodyAPI + MassAPI, animated translate + orient
    /World/Humanoid/Links/<joint>/Collider    UsdGeom.Capsule + CollisionAPI (purpose guide)
    /World/Humanoid/Joints/<joint>      UsdPhysics.SphericalJoint, body0 = parent link, body1 = link
    /World/Object                       Xform + RigidBodyAPI + MassAPI, animated translate + orient
    /World/Object/Visual                Mesh (object frame)
    /World/Object/Collision/hull_NNN    Mesh + CollisionAPI + MeshCollisionAPI "convexHull" (guide)
    /World/Body                         SkelRoot (skinned body, for viewing)
    /World/Body/Skeleton                Skeleton (+ SkelBindingAPI animationSource -> Animation)
    /World/Body/Animation               SkelAnimation, parent-relative joint transforms per frame
    /World/Body/Skin                    Mesh + SkelBindingAPI (jointIndices / jointWeights)

Quaternions: our arrays are xyzw. ``Gf.Quatf`` is constructed real-first (``Gf.Quatf(w, x, y, z)``)
but stores its imaginary part first, so a ``Vt.QuatfArray`` viewed as numpy is (N, 4) xyzw:
``Vt.QuatfArray.FromNumpy(xyzw)`` is the correct conversion (checked in the tests through
``GetReal()`` / ``GetImaginary()``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from hahoi_batch.atomic import atomic_path
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.resample import resample_linear, resample_quat
from hahoi_batch.structures import DEFAULT_OBJECT_DENSITY, ObjectMesh, Sequence

WORLD = "/World"
PHYSICS_SCENE = "/World/PhysicsScene"
GROUND = "/World/Ground"
HUMANOID = "/World/Humanoid"
LINKS = "/World/Humanoid/Links"
JOINTS = "/World/Humanoid/Joints"
OBJECT = "/World/Object"
BODY = "/World/Body"
SKELETON = "/World/Body/Skeleton"
ANIMATION = "/World/Body/Animation"
SKIN = "/World/Body/Skin"

GRAVITY = 9.81
"""Gravity magnitude [m/s^2], along -z."""
BODY_DENSITY = 1000.0
"""Density [kg/m^3] of the humanoid's capsule links."""
GROUND_SIZE = 100.0
"""Side length [m] of the ground plane."""
MIN_BONE_LENGTH = 0.02
"""Shortest capsule [m]; joints that coincide with their children (fingers, twist bones) get this."""


# --- small geometry helpers -------------------------------------------------------------------


def object_mass(mesh: ObjectMesh, density: float = DEFAULT_OBJECT_DENSITY) -> float:
    """Mass [kg] of the object: ``mesh.mass`` when set, else volume [m^3] x ``density`` [kg/m^3].

    The volume is the mesh's own when it is a closed, outward-oriented surface, else that of its
    convex hull (an upper bound, never zero for a non-degenerate mesh).
    """
    import trimesh

    if mesh.mass is not None:
        return float(mesh.mass)
    tm = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), process=True)
    volume = float(tm.volume) if tm.is_watertight else 0.0
    if not volume > 0.0:
        volume = float(trimesh.Trimesh(*convex_hull(mesh.vertices, mesh.faces)).volume)
    return volume * float(density)


def convex_hull(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One convex hull of a triangle mesh: (hull vertices (H, 3) float32 [m], faces (G, 3) int32).

    Computed with CoACD limited to a single piece (a project dependency; trimesh's own hull
    needs scipy, which is not one).
    """
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    (hv, hf), *_ = coacd.run_coacd(mesh, threshold=1.0, max_convex_hull=1, preprocess_mode="off")
    return np.asarray(hv, np.float32), np.asarray(hf, np.int32)


def _quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw shortest-arc rotation taking unit vectors a (..., 3) onto b (..., 3)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    w = 1.0 + np.sum(a * b, axis=-1, keepdims=True)
    xyz = np.cross(a, b)
    # Opposite vectors: rotate by pi about any axis perpendicular to a.
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        perp = np.cross(a, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(perp, axis=-1) < 1e-6
        perp = np.where(small[..., None], np.cross(a, np.array([0.0, 1.0, 0.0])), perp)
        xyz = np.where(opposite[..., None], perp, xyz)
        w = np.where(opposite[..., None], 0.0, w)
    return rot.normalize(np.concatenate([xyz, w], axis=-1))


def _matrices(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(..., 4, 4) float64 Gf-style (row-vector) matrices from positions (..., 3) and xyzw (..., 4).

    Gf matrices act on row vectors: the upper 3x3 block is R transposed, the translation is the
    last row.
    """
    m = np.zeros((*pos.shape[:-1], 4, 4))
    m[..., :3, :3] = np.swapaxes(rot.to_matrix(quat), -1, -2)
    m[..., 3, :3] = pos
    m[..., 3, 3] = 1.0
    return m


def _relative(parent_pos, parent_quat, child_pos, child_quat):
    """Child frame in its parent's frame: (pos (..., 3), quat (..., 4) xyzw)."""
    inv = rot.conjugate(parent_quat)
    return rot.rotate(inv, child_pos - parent_pos), rot.normalize(rot.multiply(inv, child_quat))


def _prim_names(joint_names) -> list[str]:
    """Valid, unique USD prim names for joint names ("upperarm01.L" -> "upperarm01_L")."""
    from pxr import Tf

    out, seen = [], set()
    for name in joint_names:
        base = Tf.MakeValidIdentifier(str(name)) or "joint"
        cand, k = base, 1
        while cand in seen:
            cand, k = f"{base}_{k}", k + 1
        seen.add(cand)
        out.append(cand)
    return out


def _children(parents) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _bones(parents, joints0: np.ndarray, quats0: np.ndarray):
    """Capsule of every link, in the link's frame, from the posed first frame.

    joints0: (J, 3) world joint positions [m]; quats0: (J, 4) world joint orientations, xyzw.
    Returns (centre (J, 3) [m], axis orientation (J, 4) xyzw taking +z onto the bone, length (J,)
    [m]). A link's bone runs from its joint to the mean of its children's joints; a leaf's bone
    continues the direction from its parent's joint to it, for half that distance.
    """
    J = len(parents)
    kids = _children(parents)
    inv = rot.conjugate(quats0)
    offset = np.zeros((J, 3))
    for j in range(J):
        if kids[j]:
            offset[j] = rot.rotate(inv[j], joints0[kids[j]].mean(axis=0) - joints0[j])
    for j in range(J):
        if not kids[j]:
            p = parents[j]
            if p >= 0:
                up = joints0[j] - joints0[p]
                n = np.linalg.norm(up)
                if n > 1e-9:
                    offset[j] = rot.rotate(inv[j], 0.5 * up)
    length = np.linalg.norm(offset, axis=-1)
    direction = np.where(length[:, None] > 1e-9, offset / np.maximum(length, 1e-9)[:, None], [0.0, 0.0, 1.0])
    length = np.maximum(length, MIN_BONE_LENGTH)
    centre = 0.5 * direction * length[:, None]
    axis = _quat_between(np.broadcast_to([0.0, 0.0, 1.0], direction.shape), direction)
    return centre, axis, length


def _capsule_size(length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(radius, cylinder height) [m] of capsules spanning ``length`` [m] end to end (caps
    included)."""
    radius = np.clip(0.2 * length, 0.005, 0.08)
    height = np.maximum(length - 2.0 * radius, 0.0)
    return radius, height


# --- writer -----------------------------------------------------------------------------------


def write_scene(path: str | os.PathLike, seq: Sequence, body: BodyModel, kind: str = "kinematic") -> None:
    """Write the simulation-ready USD scene of one trajectory of ``seq`` to ``path`` (``.usdc``).

    The stage is built in a temporary file next to ``path`` and renamed onto it, so ``path`` is
    either the old file or the complete new one. ``kind`` picks ``seq.trajectories[kind]``; the
    humanoid links are posed by ``body.forward`` of that trajectory's body track, the object by its
    object track. Time code t is frame t (0..T-1), at ``seq.fps`` time codes per second.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt

    from hahoi_batch.schema import SCHEMA_VERSION

    path = Path(path)
    if path.suffix != ".usdc":
        raise ValueError(f"{path}: a scene file must end in .usdc")
    if kind not in seq.trajectories:
        raise KeyError(f"sequence {seq.sequence_id} has no {kind!r} trajectory (has {sorted(seq.trajectories)})")
    traj = seq.trajectories[kind]
    T = traj.num_frames
    track = traj.body
    posed = body.forward(track.shape, track.root_pos, track.joint_rot, with_vertices=False)
    joints = np.asarray(posed.joints, np.float64)  # (T, J, 3)
    quats = rot.normalize(posed.joint_world_quat)  # (T, J, 4)
    parents = [int(p) for p in body.parents]
    names = _prim_names(body.joint_names)

    with atomic_path(path) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(seq.fps))
        stage.SetFramesPerSecond(float(seq.fps))
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(max(T - 1, 0))

        world = UsdGeom.Xform.Define(stage, WORLD).GetPrim()
        stage.SetDefaultPrim(world)
        for attr, value in (
            ("hahoi:sequence_id", seq.sequence_id),
            ("hahoi:trajectory_kind", kind),
            ("hahoi:schema_version", SCHEMA_VERSION),
            ("hahoi:body_model", getattr(body, "name", seq.body_model)),
        ):
            world.CreateAttribute(attr, Sdf.ValueTypeNames.String, custom=True).Set(str(value))
        # simulation-ready: the animation is the physics rollout that tracked the whole reference
        world.CreateAttribute("hahoi:sim_ready", Sdf.ValueTypeNames.Bool, custom=True).Set(bool(kind == "physics" and seq.sim_ready))

        scene = UsdPhysics.Scene.Define(stage, PHYSICS_SCENE)
        scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
        scene.CreateGravityMagnitudeAttr(GRAVITY)

        ground = UsdGeom.Plane.Define(stage, GROUND)
        ground.CreateAxisAttr(UsdGeom.Tokens.z)
        ground.CreateWidthAttr(GROUND_SIZE)
        ground.CreateLengthAttr(GROUND_SIZE)
        half = 0.5 * GROUND_SIZE
        ground.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-half, -half, 0.0), Gf.Vec3f(half, half, 0.0)]))
        UsdPhysics.CollisionAPI.Apply(ground.GetPrim())

        sim = seq.simulation
        if kind == "physics" and sim is not None and sim.model_mjb.size and sim.initial_state.size:
            _write_simulated_humanoid(stage, sim, T, float(seq.fps))
        else:
            _write_humanoid(stage, names, parents, joints, quats)
        _write_object(stage, seq, traj.object.pos, traj.object.quat)
        _write_skeleton(stage, body, track.shape, names, parents, joints, quats)
        stage.GetRootLayer().Save()
        del stage


def _animate(xformable, pos: np.ndarray, quat: np.ndarray) -> None:
    """Add translate + orient ops to ``xformable`` with one time sample per frame.

    pos: (T, 3) [m]; quat: (T, 4) xyzw.
    """
    from pxr import UsdGeom, Vt

    translate = xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = xformable.AddOrientOp(UsdGeom.XformOp.PrecisionFloat)
    p = Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(pos, np.float64))
    q = Vt.QuatfArray.FromNumpy(np.ascontiguousarray(quat, np.float32))  # xyzw memory layout
    t_attr, o_attr = translate.GetAttr(), orient.GetAttr()
    if len(p):  # the first frame is also the default (un-timed) value: the pose importers load
        t_attr.Set(p[0])
        o_attr.Set(q[0])
    for t in range(len(p)):
        t_attr.Set(p[t], t)
        o_attr.Set(q[t], t)


def _write_humanoid(stage, names, parents, joints, quats) -> None:
    """Rigid links + spherical joints. joints (T, J, 3) [m], quats (T, J, 4) xyzw world."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics

    humanoid = UsdGeom.Xform.Define(stage, HUMANOID)
    UsdPhysics.ArticulationRootAPI.Apply(humanoid.GetPrim())
    UsdGeom.Scope.Define(stage, LINKS)
    UsdGeom.Scope.Define(stage, JOINTS)

    centre, axis, length = _bones(parents, joints[0], quats[0])
    radius, height = _capsule_size(length)
    mass = BODY_DENSITY * (np.pi * radius**2 * height + 4.0 / 3.0 * np.pi * radius**3)

    link_paths = [Sdf.Path(f"{LINKS}/{n}") for n in names]
    for j, lp in enumerate(link_paths):
        link = UsdGeom.Xform.Define(stage, lp)
        UsdPhysics.RigidBodyAPI.Apply(link.GetPrim())
        UsdPhysics.MassAPI.Apply(link.GetPrim()).CreateMassAttr(float(mass[j]))
        _animate(link, joints[:, j], quats[:, j])

        cap = UsdGeom.Capsule.Define(stage, lp.AppendChild("Collider"))
        cap.CreateAxisAttr(UsdGeom.Tokens.z)
        cap.CreateRadiusAttr(float(radius[j]))
        cap.CreateHeightAttr(float(height[j]))
        r, h = float(radius[j]), float(height[j])
        cap.CreateExtentAttr([Gf.Vec3f(-r, -r, -0.5 * h - r), Gf.Vec3f(r, r, 0.5 * h + r)])
        cap.CreatePurposeAttr(UsdGeom.Tokens.guide)
        cap.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Vec3f(*centre[j].tolist()))
        cap.AddOrientOp(UsdGeom.XformOp.PrecisionFloat).Set(_gf_quatf(axis[j]))
        UsdPhysics.CollisionAPI.Apply(cap.GetPrim())

    for j, p in enumerate(parents):
        if p < 0:
            continue
        local_pos, local_quat = _relative(joints[0, p], quats[0, p], joints[0, j], quats[0, j])
        joint = UsdPhysics.SphericalJoint.Define(stage, f"{JOINTS}/{names[j]}")
        joint.CreateBody0Rel().SetTargets([link_paths[p]])
        joint.CreateBody1Rel().SetTargets([link_paths[j]])
        joint.CreateLocalPos0Attr(Gf.Vec3f(*local_pos.tolist()))
        joint.CreateLocalRot0Attr(_gf_quatf(local_quat))
        joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        joint.CreateLocalRot1Attr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))


def _write_simulated_humanoid(stage, sim, T: int, fps: float) -> None:
    """The humanoid that was simulated (``usd_humanoid``), its links posed by the stored engine
    trajectory or else by re-simulating the stored PD targets (``dataset.replay``), resampled from
    the control rate to T frames at ``fps``."""
    from hahoi_batch.dataset import replay
    from hahoi_batch.export import usd_humanoid

    model = sim.mj_model()
    bodies = usd_humanoid.humanoid_bodies(model)
    qpos = sim.qpos if sim.qpos.size else replay(sim)
    pos, quat = usd_humanoid.body_poses(model, qpos, bodies)  # (Tc, B, 3), (Tc, B, 4)
    t_src = np.arange(len(pos)) / float(sim.control_fps)
    t_dst = np.arange(T) / fps
    pos, quat = resample_linear(t_src, pos, t_dst), resample_quat(t_src, quat, t_dst)
    usd_humanoid.write_humanoid(stage, HUMANOID, model, pos, quat, _animate)


def _gf_quatf(xyzw) -> "Gf.Quatf":
    """One xyzw quaternion -> Gf.Quatf (constructor is real-first)."""
    from pxr import Gf

    x, y, z, w = (float(v) for v in xyzw)
    return Gf.Quatf(w, x, y, z)


def _mesh(stage, path, vertices: np.ndarray, faces: np.ndarray):
    """A triangle Mesh prim. vertices (V, 3) [m], faces (F, 3) int."""
    from pxr import UsdGeom, Vt

    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.int32)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if len(v):
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([v.min(axis=0), v.max(axis=0)])))
    return mesh


def _write_object(stage, seq: Sequence, pos: np.ndarray, quat: np.ndarray) -> None:
    """Rigid object with visual mesh and convex collision hulls. pos (T, 3) [m], quat (T, 4) xyzw."""
    from pxr import Gf, UsdGeom, UsdPhysics

    mesh = seq.mesh
    obj = UsdGeom.Xform.Define(stage, OBJECT)
    UsdPhysics.RigidBodyAPI.Apply(obj.GetPrim())
    mass_api = UsdPhysics.MassAPI.Apply(obj.GetPrim())
    mass_api.CreateMassAttr(object_mass(mesh))
    mass_api.CreateCenterOfMassAttr(Gf.Vec3f(0.0, 0.0, 0.0))  # ObjectMesh is centred at its COM
    _animate(obj, np.asarray(pos, np.float64), rot.normalize(quat))

    _mesh(stage, f"{OBJECT}/Visual", mesh.vertices, mesh.faces)

    hulls = list(mesh.hulls) or [convex_hull(mesh.vertices, mesh.faces)]
    collision = UsdGeom.Xform.Define(stage, f"{OBJECT}/Collision")
    collision.CreatePurposeAttr(UsdGeom.Tokens.guide)
    for i, (hv, hf) in enumerate(hulls):
        hull = _mesh(stage, f"{OBJECT}/Collision/hull_{i:03d}", hv, hf)
        UsdPhysics.CollisionAPI.Apply(hull.GetPrim())
        UsdPhysics.MeshCollisionAPI.Apply(hull.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)


def _write_skeleton(stage, body: BodyModel, shape, names, parents, joints, quats) -> None:
    """UsdSkel skinned body. joints (T, J, 3) [m], quats (T, J, 4) xyzw world = skeleton space."""
    from pxr import Gf, Sdf, UsdSkel, Vt

    J = len(parents)
    rest = body.rest(shape)
    # Bind orientation: the joint frames of the rest pose (identity rotations), which need not
    # be identity in world; bind translation: rest joints, the frame rest.vertices live in.
    rest_pose = body.forward(shape, np.asarray(rest.joints[:1], np.float32), rot.identity(1, J).astype(np.float32))
    bind_pos = np.asarray(rest.joints, np.float64)
    bind_quat = rot.normalize(rest_pose.joint_world_quat[0])

    paths: list[str] = []
    for j, p in enumerate(parents):
        paths.append(names[j] if p < 0 else f"{paths[p]}/{names[j]}")
    tokens = Vt.TokenArray(paths)

    UsdSkel.Root.Define(stage, BODY)
    skel = UsdSkel.Skeleton.Define(stage, SKELETON)
    skel.CreateJointsAttr(tokens)
    skel.CreateJointNamesAttr(Vt.TokenArray([str(n) for n in body.joint_names]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(_matrices(bind_pos, bind_quat)))
    rest_lp, rest_lq = _local(parents, bind_pos[None], bind_quat[None])
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(_matrices(rest_lp[0], rest_lq[0])))

    anim = UsdSkel.Animation.Define(stage, ANIMATION)
    anim.CreateJointsAttr(tokens)
    local_pos, local_quat = _local(parents, joints, quats)
    local_pos = local_pos.astype(np.float32)
    local_quat = local_quat.astype(np.float32)
    tr, ro, sc = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    ones = Vt.Vec3hArray.FromNumpy(np.ones((J, 3), np.float16))
    for t in range(len(joints)):
        tr.Set(Vt.Vec3fArray.FromNumpy(local_pos[t]), t)
        ro.Set(Vt.QuatfArray.FromNumpy(local_quat[t]), t)  # xyzw memory layout
        sc.Set(ones, t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([Sdf.Path(ANIMATION)])

    vertices = np.asarray(rest.vertices)
    if len(vertices) == 0:
        return
    skin = _mesh(stage, SKIN, vertices, np.asarray(body.faces))
    skin.CreateDoubleSidedAttr(True)
    binding = UsdSkel.BindingAPI.Apply(skin.GetPrim())
    K = int(rest.skin_indices.shape[1])
    binding.CreateJointIndicesPrimvar(False, K).Set(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(rest.skin_indices, np.int32).reshape(-1))
    )
    binding.CreateJointWeightsPrimvar(False, K).Set(
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(rest.skin_weights, np.float32).reshape(-1))
    )
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    binding.CreateSkeletonRel().SetTargets([Sdf.Path(SKELETON)])


def _local(parents, pos: np.ndarray, quat: np.ndarray):
    """Parent-relative joint transforms from world ones: pos (T, J, 3), quat (T, J, 4) xyzw ->
    (local pos (T, J, 3), local quat (T, J, 4)); the root keeps its world transform."""
    parents = np.asarray(parents)
    p = np.where(parents < 0, 0, parents)
    lp, lq = _relative(pos[:, p], quat[:, p], pos, quat)
    root = parents < 0
    lp[:, root] = pos[:, root]
    lq[:, root] = rot.normalize(quat[:, root])
    return lp, lq


# --- checker ----------------------------------------------------------------------------------


def check_scene(
    path: str | os.PathLike,
    expected_fps: float | None = None,
    expected_frames: int | None = None,
    joint_count: int | None = None,
    display_name: str | None = None,
) -> list[str]:
    """Violations of the scene contract in the USD file ``path``, one line each; [] when valid.

    Never raises: a file that cannot be opened as a stage gives one line. Every line starts with
    ``display_name`` (default ``str(path)``). ``expected_frames`` is T (time codes 0..T-1),
    ``joint_count`` is J (J links, J - 1 joints).
    """
    name = display_name if display_name is not None else str(path)
    try:
        from pxr import Sdf, Usd

        if not Path(path).exists():
            return [f"{name}: no such file"]
        if not Path(path).is_file():
            return [f"{name}: not a regular file"]
        # Anonymous open: always read from disk, even if a layer of that path is open in-process.
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
        if layer is None:
            return [f"{name}: cannot open as a USD stage"]
        stage = Usd.Stage.Open(layer, load=Usd.Stage.LoadAll)
        if stage is None:
            return [f"{name}: cannot open as a USD stage"]
    except Exception as exc:  # noqa: BLE001 - any failure to open is a violation, not a crash
        return [f"{name}: cannot open as a USD stage: {_reason(exc)}"]
    try:
        return [f"{name}: {line}" for line in _check_stage(stage, expected_fps, expected_frames, joint_count)]
    except Exception as exc:  # noqa: BLE001
        return [f"{name}: check failed: {type(exc).__name__}: {_reason(exc)}"]


def _reason(exc: BaseException) -> str:
    """The reason of an exception on one line; for Tf errors just their quoted messages
    ("Error in '<C++ function>' at line N in file F : 'message'")."""
    text = " ".join(str(exc).split())
    messages = re.findall(r" : '(.*?)'(?= Error in |$)", text)
    text = "; ".join(messages) if messages else text
    return text[:300] if text else type(exc).__name__


def _check_stage(stage, expected_fps, expected_frames, joint_count) -> list[str]:
    from pxr import Usd, UsdGeom, UsdPhysics

    out: list[str] = []
    up = UsdGeom.GetStageUpAxis(stage)
    if up != UsdGeom.Tokens.z:
        out.append(f"upAxis is {up!r}, expected 'Z'")
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if mpu != 1.0:
        out.append(f"metersPerUnit is {mpu}, expected 1.0")
    tcps = stage.GetTimeCodesPerSecond()
    if expected_fps is not None and abs(tcps - float(expected_fps)) > 1e-6:
        out.append(f"timeCodesPerSecond is {tcps:g}, expected {float(expected_fps):g} (the sequence fps)")
    default = stage.GetDefaultPrim()
    if not default or str(default.GetPath()) != WORLD:
        out.append(f"defaultPrim is {str(default.GetPath()) if default else 'unset'}, expected {WORLD}")

    if not any(p.IsA(UsdPhysics.Scene) for p in stage.Traverse()):
        out.append(f"no UsdPhysics.Scene prim (expected {PHYSICS_SCENE})")

    if expected_frames is not None:
        T = int(expected_frames)
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        if start != 0 or end != T - 1:
            out.append(f"time code range is [{start:g}, {end:g}], expected [0, {T - 1}] for {T} frames")

    # Humanoid
    humanoid = stage.GetPrimAtPath(HUMANOID)
    if not humanoid:
        out.append(f"prim {HUMANOID}: missing")
    elif not humanoid.HasAPI(UsdPhysics.ArticulationRootAPI):
        out.append(f"prim {HUMANOID}: missing UsdPhysics.ArticulationRootAPI")
    attr = humanoid.GetAttribute("hahoi:humanoid") if humanoid else None
    simulated = bool(attr and attr.Get() == "simulated")
    links = stage.GetPrimAtPath(LINKS)
    link_prims = list(links.GetChildren()) if links else []
    if not links:
        out.append(f"prim {LINKS}: missing")
    else:
        if simulated:
            joint_count = len(link_prims)  # the simulated links, one joint each but the root
        if joint_count is not None and len(link_prims) != joint_count:
            out.append(f"prim {LINKS}: {len(link_prims)} links, expected {joint_count} (one per body joint)")
        for link in link_prims:
            if not link.HasAPI(UsdPhysics.RigidBodyAPI):
                out.append(f"prim {link.GetPath()}: missing UsdPhysics.RigidBodyAPI")
        if expected_frames is not None and link_prims:
            out += _check_samples(link_prims[0], int(expected_frames))
    joints = stage.GetPrimAtPath(JOINTS)
    if not joints:
        out.append(f"prim {JOINTS}: missing")
    else:
        joint_prims = list(joints.GetChildren())
        if joint_count is not None and len(joint_prims) != joint_count - 1:
            out.append(f"prim {JOINTS}: {len(joint_prims)} joints, expected {joint_count - 1} (one per non-root joint)")
        for jp in joint_prims:
            out += _check_joint(stage, jp)

    # Object
    obj = stage.GetPrimAtPath(OBJECT)
    if not obj:
        out.append(f"prim {OBJECT}: missing")
    else:
        if not obj.HasAPI(UsdPhysics.RigidBodyAPI):
            out.append(f"prim {OBJECT}: missing UsdPhysics.RigidBodyAPI")
        if not obj.HasAPI(UsdPhysics.MassAPI):
            out.append(f"prim {OBJECT}: missing UsdPhysics.MassAPI")
        else:
            mass = UsdPhysics.MassAPI(obj).GetMassAttr().Get()
            if mass is None or not mass > 0:
                out.append(f"prim {OBJECT}: physics:mass is {mass}, expected > 0")
        colliders = [p for p in Usd.PrimRange(obj) if p.HasAPI(UsdPhysics.CollisionAPI)]
        if not colliders:
            out.append(f"prim {OBJECT}: no descendant with UsdPhysics.CollisionAPI")
        if expected_frames is not None:
            out += _check_samples(obj, int(expected_frames))
    return out


def _check_samples(prim, T: int) -> list[str]:
    """The prim's translate and orient ops carry one sample per frame, 0..T-1."""
    from pxr import UsdGeom

    out = []
    ops = {op.GetOpType(): op for op in UsdGeom.Xformable(prim).GetOrderedXformOps()}
    for op_type, label in ((UsdGeom.XformOp.TypeTranslate, "translate"), (UsdGeom.XformOp.TypeOrient, "orient")):
        op = ops.get(op_type)
        if op is None:
            out.append(f"prim {prim.GetPath()}: no {label} xformOp")
            continue
        times = op.GetTimeSamples()
        if len(times) != T or (T and (times[0] != 0 or times[-1] != T - 1)):
            span = f"[{times[0]:g}, {times[-1]:g}]" if times else "[]"
            out.append(
                f"prim {prim.GetPath()}: {op.GetName()} has {len(times)} time samples spanning {span}, "
                f"expected {T} frames [0, {T - 1}]"
            )
    return out


def _check_joint(stage, prim) -> list[str]:
    from pxr import UsdPhysics

    if not prim.IsA(UsdPhysics.Joint):
        return [f"prim {prim.GetPath()}: is a {prim.GetTypeName() or 'typeless prim'}, expected a UsdPhysics joint"]
    out = []
    joint = UsdPhysics.Joint(prim)
    for label, rel in (("body0", joint.GetBody0Rel()), ("body1", joint.GetBody1Rel())):
        targets = rel.GetTargets() if rel else []
        if len(targets) != 1:
            out.append(f"prim {prim.GetPath()}: {label} has {len(targets)} targets, expected 1")
            continue
        target = stage.GetPrimAtPath(targets[0])
        if not target:
            out.append(f"prim {prim.GetPath()}: {label} target {targets[0]} does not exist")
        elif not target.HasAPI(UsdPhysics.RigidBodyAPI):
            out.append(f"prim {prim.GetPath()}: {label} target {targets[0]} has no UsdPhysics.RigidBodyAPI")
    return out
