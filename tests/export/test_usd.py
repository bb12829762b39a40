"""Round trips of the USD scene writer and checker through pxr."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdSkel  # noqa: E402

from hahoi_batch.bodies.base import BodyModel, PosedBody, RestBody  # noqa: E402
from hahoi_batch.export import usd  # noqa: E402
from hahoi_batch.geometry import rotations as rot  # noqa: E402
from hahoi_batch.schema import SCHEMA_VERSION  # noqa: E402
from hahoi_batch.structures import (  # noqa: E402
    BodyTrack,
    Camera,
    ObjectMesh,
    ObjectTrack,
    Sequence,
    Trajectory,
)

# --- a tiny real body model -----------------------------------------------------------------


class TreeBody:
    """A small kinematic tree with linear-blend skinning.

    Every joint carries a ring of 4 vertices (radius 4 cm, in the xy plane of the rest pose);
    rings of parent and child are joined by quads. Vertex weights: 0.7 own joint, 0.3 parent
    (the root's ring is rigid). Rest joint frames are the world axes, so ``joint_world_quat`` is
    the product of the local rotations from the root down. The shape (P = 1) scales all bones.
    """

    name = "tree"
    shape_labels = ("scale",)
    contact_parts = ("all",)

    def __init__(self, parents: tuple[int, ...], offsets: np.ndarray):
        """parents (J,), parents[j] < j; offsets (J, 3) rest offset from the parent [m] (row 0 is
        the root's rest position)."""
        self.parents = tuple(int(p) for p in parents)
        self.joint_names = tuple(
            f"joint.{j:03d}" for j in range(len(parents))
        )  # '.' must be sanitised
        self.offsets = np.asarray(offsets, np.float64)
        ring = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], np.float64) * 0.04
        self._ring = ring
        faces = []
        for j, p in enumerate(self.parents):
            if p < 0:
                continue
            for k in range(4):
                a, b = 4 * p + k, 4 * p + (k + 1) % 4
                c, d = 4 * j + k, 4 * j + (k + 1) % 4
                faces += [(a, b, d), (a, d, c)]
        self.faces = np.asarray(faces, np.int32).reshape(-1, 3)

    @classmethod
    def chain(cls) -> "TreeBody":
        """5 joints: root, spine, neck, and two arms branching off the spine."""
        parents = (-1, 0, 1, 1, 1)
        offsets = np.array([[0, 0, 0.9], [0, 0, 0.3], [0, 0, 0.3], [0.2, 0, 0.25], [-0.2, 0, 0.25]])
        return cls(parents, offsets)

    @classmethod
    def random_tree(cls, J: int, seed: int = 0) -> "TreeBody":
        rng = np.random.default_rng(seed)
        parents = [-1] + [int(rng.integers(0, j)) for j in range(1, J)]
        offsets = rng.normal(0, 0.08, (J, 3))
        offsets[0] = (0, 0, 0.9)
        return cls(tuple(parents), offsets)

    def default_shape(self) -> np.ndarray:
        return np.ones(1, np.float32)

    def _rest_joints(self, shape) -> np.ndarray:
        s = float(np.asarray(shape).reshape(-1)[0])
        joints = np.zeros((len(self.parents), 3))
        for j, p in enumerate(self.parents):
            joints[j] = self.offsets[j] * (1.0 if p < 0 else s) + (joints[p] if p >= 0 else 0.0)
        return joints

    def _skin(self) -> tuple[np.ndarray, np.ndarray]:
        J = len(self.parents)
        idx = np.zeros((4 * J, 2), np.int32)
        w = np.zeros((4 * J, 2), np.float32)
        for j, p in enumerate(self.parents):
            idx[4 * j : 4 * j + 4] = (j, max(p, 0))
            w[4 * j : 4 * j + 4] = (1.0, 0.0) if p < 0 else (0.7, 0.3)
        return idx, w

    def rest(self, shape) -> RestBody:
        joints = self._rest_joints(shape)
        vertices = (joints[:, None, :] + self._ring[None]).reshape(-1, 3)
        idx, w = self._skin()
        return RestBody(joints.astype(np.float32), vertices.astype(np.float32), idx, w)

    def forward(self, shape, root_pos, joint_rot, with_vertices=False) -> PosedBody:
        rest = self._rest_joints(shape)
        root_pos = np.asarray(root_pos, np.float64)
        joint_rot = rot.normalize(joint_rot)
        T, J = joint_rot.shape[:2]
        pos = np.zeros((T, J, 3))
        quat = np.zeros((T, J, 4))
        for j, p in enumerate(self.parents):
            if p < 0:
                pos[:, j], quat[:, j] = root_pos, joint_rot[:, j]
            else:
                pos[:, j] = pos[:, p] + rot.rotate(quat[:, p], rest[j] - rest[p])
                quat[:, j] = rot.normalize(rot.multiply(quat[:, p], joint_rot[:, j]))
        verts = None
        if with_vertices:
            r = self.rest(shape)
            v = r.vertices.astype(np.float64)
            verts = np.zeros((T, len(v), 3))
            for k in range(r.skin_indices.shape[1]):
                j = r.skin_indices[:, k]
                w = r.skin_weights[:, k, None].astype(np.float64)
                verts += w * (rot.rotate(quat[:, j], v - rest[j]) + pos[:, j])
        return PosedBody(
            pos.astype(np.float32),
            quat.astype(np.float32),
            verts,
            np.zeros((T, 2, 21, 3), np.float32),
        )

    def part_of_vertex(self) -> np.ndarray:
        return np.zeros(4 * len(self.parents), np.int64)

    def part_of_joint(self) -> np.ndarray:
        return np.zeros(len(self.parents), np.int64)

    def fit_rig(self):
        raise NotImplementedError("a test body for the writers: not fitted to keypoints")


# --- a small real sequence ------------------------------------------------------------------


def _box_mesh(hulls: int = 2) -> ObjectMesh:
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    pieces = []
    for i in range(hulls):  # slabs along x, each a convex box
        w = 0.4 / hulls
        slab = trimesh.creation.box(extents=(w, 0.3, 0.2))
        slab.apply_translation((-0.2 + w * (i + 0.5), 0, 0))
        pieces.append((slab.vertices.astype(np.float32), slab.faces.astype(np.int32)))
    return ObjectMesh(
        box.vertices.astype(np.float32), box.faces.astype(np.int32), 1.0, "box", hulls=pieces
    )


def make_sequence(
    body: TreeBody, T: int = 12, fps: float = 30.0, hulls: int = 2, seed: int = 0
) -> Sequence:
    rng = np.random.default_rng(seed)
    J = len(body.parents)
    t = np.arange(T)
    shape = body.default_shape()
    root_pos = np.stack([0.01 * t, 0.02 * np.sin(t / 3), 0.9 + 0.0 * t], -1).astype(np.float32)
    aa = rng.normal(0, 0.3, (T, J, 3))
    joint_rot = rot.from_axis_angle(aa).astype(np.float32)
    posed = body.forward(shape, root_pos, joint_rot)
    obj_pos = np.stack([0.5 + 0.001 * t, 0.1 * np.cos(t / 5), 0.1 + 0.02 * t], -1).astype(
        np.float32
    )
    # Arbitrary orientations with w far from 1, so a wxyz/xyzw mix-up cannot pass unnoticed.
    obj_quat = rot.normalize(rng.normal(0, 1, (T, 4))).astype(np.float32)
    traj = Trajectory(
        kind="kinematic",
        frame_index=t.astype(np.int32),
        source_frame_index=t.astype(np.int32),
        source_time=t / fps,
        body=BodyTrack(shape, root_pos, joint_rot[:, 0], joint_rot, posed.joints, posed.hand_pos),
        object=ObjectTrack(obj_pos, obj_quat, np.ones(T, np.float32), np.full(T, 4, np.int8)),
        camera=Camera(
            np.tile(np.array([500, 500, 320, 240], np.float32), (T, 1)),
            np.tile(np.hstack([np.eye(3), [[0], [0], [3]]]).astype(np.float32), (T, 1, 1)),
            640,
            480,
        ),
        contacts=np.zeros((T, 1), bool),
    )
    return Sequence(
        sequence_id="seq_0001",
        fps=fps,
        source_uri="file:///videos/seq_0001.mp4",
        source_sha256="0" * 64,
        body_model=body.name,
        mesh=_box_mesh(hulls),
        trajectories={"kinematic": traj},
    )


@pytest.fixture(scope="module")
def body() -> TreeBody:
    return TreeBody.chain()


@pytest.fixture(scope="module")
def seq(body) -> Sequence:
    return make_sequence(body)


@pytest.fixture()
def scene(tmp_path, seq, body) -> Path:
    path = tmp_path / "scenes" / "seq_0001.usdc"
    usd.write_scene(path, seq, body)
    return path


def _open(path: Path) -> Usd.Stage:
    return Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))


# --- writer ---------------------------------------------------------------------------------


def test_body_is_a_body_model(body):
    assert isinstance(body, BodyModel)


def test_write_is_atomic_and_leaves_no_temp_files(scene):
    assert scene.is_file()
    assert scene.read_bytes()[:8] == b"PXR-USDC"
    assert [p.name for p in scene.parent.iterdir()] == [scene.name]


def test_stage_metadata(scene, seq):
    stage = _open(scene)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 30.0
    assert stage.GetFramesPerSecond() == 30.0
    assert stage.GetStartTimeCode() == 0
    assert stage.GetEndTimeCode() == seq.num_frames - 1
    assert str(stage.GetDefaultPrim().GetPath()) == "/World"
    world = stage.GetPrimAtPath("/World")
    assert world.GetAttribute("hahoi:sequence_id").Get() == "seq_0001"
    assert world.GetAttribute("hahoi:trajectory_kind").Get() == "kinematic"
    assert world.GetAttribute("hahoi:schema_version").Get() == SCHEMA_VERSION

    scene_prim = stage.GetPrimAtPath("/World/PhysicsScene")
    assert scene_prim.IsA(UsdPhysics.Scene)
    ps = UsdPhysics.Scene(scene_prim)
    assert tuple(ps.GetGravityDirectionAttr().Get()) == (0.0, 0.0, -1.0)
    assert ps.GetGravityMagnitudeAttr().Get() == pytest.approx(9.81)
    assert stage.GetPrimAtPath("/World/Ground").HasAPI(UsdPhysics.CollisionAPI)


def test_humanoid_articulation(scene, body, seq):
    stage = _open(scene)
    J = len(body.parents)
    assert stage.GetPrimAtPath("/World/Humanoid").HasAPI(UsdPhysics.ArticulationRootAPI)
    assert not stage.GetPrimAtPath("/World/Object").HasAPI(UsdPhysics.ArticulationRootAPI)
    links = stage.GetPrimAtPath("/World/Humanoid/Links").GetChildren()
    assert [p.GetName() for p in links] == [n.replace(".", "_") for n in body.joint_names]
    for link in links:
        assert link.HasAPI(UsdPhysics.RigidBodyAPI)
        assert UsdPhysics.MassAPI(link).GetMassAttr().Get() > 0
        cap = link.GetChild("Collider")
        assert cap.IsA(UsdGeom.Capsule) and cap.HasAPI(UsdPhysics.CollisionAPI)
        assert UsdGeom.Capsule(cap).GetRadiusAttr().Get() > 0

    joints = stage.GetPrimAtPath("/World/Humanoid/Joints").GetChildren()
    assert len(joints) == J - 1
    posed = body.forward(
        seq.trajectories["kinematic"].body.shape,
        seq.trajectories["kinematic"].body.root_pos,
        seq.trajectories["kinematic"].body.joint_rot,
    )
    cache = UsdGeom.XformCache(Usd.TimeCode(0))
    for jp in joints:
        assert jp.IsA(UsdPhysics.SphericalJoint)
        joint = UsdPhysics.Joint(jp)
        (b0,) = joint.GetBody0Rel().GetTargets()
        (b1,) = joint.GetBody1Rel().GetTargets()
        child = int(b1.name.split("_")[1])
        assert b0.name == f"joint_{body.parents[child]:03d}"
        # The joint frame seen from both bodies is the same world frame at frame 0.
        m0 = cache.GetLocalToWorldTransform(stage.GetPrimAtPath(b0))
        m1 = cache.GetLocalToWorldTransform(stage.GetPrimAtPath(b1))
        f0 = (
            Gf.Matrix4d().SetTransform(
                Gf.Rotation(Gf.Quatd(joint.GetLocalRot0Attr().Get())),
                Gf.Vec3d(joint.GetLocalPos0Attr().Get()),
            )
            * m0
        )
        f1 = (
            Gf.Matrix4d().SetTransform(
                Gf.Rotation(Gf.Quatd(joint.GetLocalRot1Attr().Get())),
                Gf.Vec3d(joint.GetLocalPos1Attr().Get()),
            )
            * m1
        )
        np.testing.assert_allclose(np.array(f0), np.array(f1), atol=1e-5)
        np.testing.assert_allclose(np.array(f1)[3, :3], posed.joints[0, child], atol=1e-5)

    # UsdPhysics' own parser sees one articulation spanning every link and joint.
    load = (
        getattr(UsdPhysics, "UsdPhysicsLoadStageFromPrimRange", None)
        or UsdPhysics.LoadUsdPhysicsFromRange
    )
    parsed = {str(k): v for k, v in load(stage, ["/World"]).items()}
    (articulation,) = parsed["Articulation"][1]
    assert len(articulation.articulatedBodies) == J
    assert len(articulation.articulatedJoints) == J - 1
    assert len(parsed["SphericalJoint"][0]) == J - 1
    assert len(parsed["CapsuleShape"][0]) == J


def test_link_animation_matches_forward_kinematics(scene, body, seq):
    stage = _open(scene)
    track = seq.trajectories["kinematic"].body
    posed = body.forward(track.shape, track.root_pos, track.joint_rot)
    T = seq.num_frames
    for j in (0, 2, 4):
        link = UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/Humanoid/Links/joint_{j:03d}"))
        translate, orient = link.GetOrderedXformOps()
        assert translate.GetTimeSamples() == list(range(T))
        for t in (0, T - 1):
            np.testing.assert_allclose(translate.Get(t), posed.joints[t, j], atol=1e-6)
            q = orient.Get(t)
            xyzw = np.array([*q.GetImaginary(), q.GetReal()])
            assert rot.angle_between(xyzw, posed.joint_world_quat[t, j]) < 1e-5


def test_object_physics_and_animation(scene, seq):
    stage = _open(scene)
    obj = stage.GetPrimAtPath("/World/Object")
    assert obj.HasAPI(UsdPhysics.RigidBodyAPI)
    assert obj.HasAPI(UsdPhysics.MassAPI)
    # 0.4 x 0.3 x 0.2 m box at 500 kg/m^3
    assert UsdPhysics.MassAPI(obj).GetMassAttr().Get() == pytest.approx(0.024 * 500, rel=1e-5)

    visual = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Object/Visual"))
    assert len(visual.GetPointsAttr().Get()) == len(seq.mesh.vertices)
    assert list(visual.GetFaceVertexIndicesAttr().Get()) == seq.mesh.faces.reshape(-1).tolist()
    assert not visual.GetPrim().HasAPI(UsdPhysics.CollisionAPI)

    hulls = stage.GetPrimAtPath("/World/Object/Collision").GetChildren()
    assert [h.GetName() for h in hulls] == ["hull_000", "hull_001"]
    for h in hulls:
        assert h.HasAPI(UsdPhysics.CollisionAPI)
        assert UsdPhysics.MeshCollisionAPI(h).GetApproximationAttr().Get() == "convexHull"

    traj = seq.trajectories["kinematic"].object
    T = seq.num_frames
    translate, orient = UsdGeom.Xformable(obj).GetOrderedXformOps()
    assert orient.GetOpType() == UsdGeom.XformOp.TypeOrient
    for t in (0, T - 1):
        np.testing.assert_allclose(np.array(translate.Get(t)), traj.pos[t], atol=1e-6)
        q = orient.Get(t)
        x, y, z, w = traj.quat[t] * (1 if traj.quat[t, 3] >= 0 else -1)  # writer fixes w >= 0
        assert q.GetReal() == pytest.approx(w, abs=1e-6)
        np.testing.assert_allclose(np.array(q.GetImaginary()), [x, y, z], atol=1e-6)
    # the composed world matrix agrees with rotating by the xyzw quaternion
    world = np.array(UsdGeom.XformCache(Usd.TimeCode(T - 1)).GetLocalToWorldTransform(obj))
    point = np.array([0.1, -0.2, 0.3])
    expected = rot.rotate(traj.quat[T - 1], point) + traj.pos[T - 1]
    np.testing.assert_allclose(np.append(point, 1.0) @ world, np.append(expected, 1.0), atol=1e-5)


def test_single_hull_fallback(tmp_path, body):
    seq = make_sequence(body, hulls=0)
    seq.mesh.mass = 7.5
    path = tmp_path / "s.usdc"
    usd.write_scene(path, seq, body)
    stage = _open(path)
    assert UsdPhysics.MassAPI(stage.GetPrimAtPath("/World/Object")).GetMassAttr().Get() == 7.5
    hulls = stage.GetPrimAtPath("/World/Object/Collision").GetChildren()
    assert [h.GetName() for h in hulls] == ["hull_000"]
    assert len(UsdGeom.Mesh(hulls[0]).GetPointsAttr().Get()) == 8  # hull of a box
    assert usd.check_scene(path, 30.0, seq.num_frames, len(body.parents)) == []


def test_object_mass_helper():
    box = trimesh.creation.box(extents=(1.0, 0.5, 0.2))
    mesh = ObjectMesh(box.vertices.astype(np.float32), box.faces.astype(np.int32))
    assert usd.object_mass(mesh) == pytest.approx(0.1 * 500)
    assert usd.object_mass(mesh, density=1000) == pytest.approx(100)
    open_box = ObjectMesh(mesh.vertices, mesh.faces[:-2])  # not watertight: convex hull volume
    assert usd.object_mass(open_box) == pytest.approx(0.1 * 500)
    assert usd.object_mass(ObjectMesh(mesh.vertices, mesh.faces, mass=3.0)) == 3.0


def test_object_mass_from_mesh_field(tmp_path, body):
    seq = make_sequence(body)
    seq.mesh.mass = 4.25
    path = tmp_path / "s.usdc"
    usd.write_scene(path, seq, body)
    assert (
        UsdPhysics.MassAPI(_open(path).GetPrimAtPath("/World/Object")).GetMassAttr().Get() == 4.25
    )


def test_skeleton_and_skinning_match_the_body(scene, body, seq):
    stage = _open(scene)
    J = len(body.parents)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Body/Skeleton"))
    joints = skel.GetJointsAttr().Get()
    assert len(joints) == J
    assert joints[2] == "joint_000/joint_001/joint_002"
    assert list(skel.GetJointNamesAttr().Get()) == list(body.joint_names)
    assert stage.GetPrimAtPath("/World/Body").IsA(UsdSkel.Root)

    track = seq.trajectories["kinematic"].body
    posed = body.forward(track.shape, track.root_pos, track.joint_rot, with_vertices=True)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Body"))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skel)
    assert query.GetAnimQuery().GetPrim().GetPath() == "/World/Body/Animation"
    skin_prim = stage.GetPrimAtPath("/World/Body/Skin")
    skinning = cache.GetSkinningQuery(skin_prim)
    assert skinning.GetNumInfluencesPerComponent() == 2
    rest_points = UsdGeom.Mesh(skin_prim).GetPointsAttr().Get()
    for t in (0, seq.num_frames - 1):
        xf = np.array(query.ComputeJointSkelTransforms(t))  # (J, 4, 4), skeleton space = world
        np.testing.assert_allclose(xf[:, 3, :3], posed.joints[t], atol=1e-5)
        skinned = pxr.Vt.Vec3fArray(rest_points)
        assert skinning.ComputeSkinnedPoints(query.ComputeSkinningTransforms(t), skinned, t)
        np.testing.assert_allclose(np.array(skinned), posed.vertices[t], atol=1e-5)


def test_unknown_kind_and_suffix_are_refused(tmp_path, seq, body):
    with pytest.raises(KeyError, match="physics"):
        usd.write_scene(tmp_path / "s.usdc", seq, body, kind="physics")
    with pytest.raises(ValueError, match=".usdc"):
        usd.write_scene(tmp_path / "s.usda", seq, body)
    assert list(tmp_path.iterdir()) == []


def test_write_time_300_frames_104_joints(tmp_path):
    body = TreeBody.random_tree(104)
    seq = make_sequence(body, T=300)
    path = tmp_path / "big.usdc"
    start = time.perf_counter()
    usd.write_scene(path, seq, body)
    elapsed = time.perf_counter() - start
    assert usd.check_scene(path, 30.0, 300, 104) == []
    assert elapsed < 10.0, f"write_scene took {elapsed:.2f} s for 300 frames x 104 joints"


# --- checker --------------------------------------------------------------------------------


def test_check_good_scene(scene, body, seq):
    assert (
        usd.check_scene(
            scene, expected_fps=30.0, expected_frames=seq.num_frames, joint_count=len(body.parents)
        )
        == []
    )
    assert usd.check_scene(scene) == []


def test_check_missing_articulation_root(scene, tmp_path):
    stage = _open(scene)
    assert stage.GetPrimAtPath("/World/Humanoid").RemoveAPI(UsdPhysics.ArticulationRootAPI)
    bad = tmp_path / "no_root.usdc"
    stage.GetRootLayer().Export(str(bad))
    assert usd.check_scene(bad, display_name="scenes/x.usdc") == [
        "scenes/x.usdc: prim /World/Humanoid: missing UsdPhysics.ArticulationRootAPI"
    ]


def test_check_wrong_fps_frames_and_joints(scene, seq, body):
    T, J = seq.num_frames, len(body.parents)
    assert usd.check_scene(scene, expected_fps=25.0) == [
        f"{scene}: timeCodesPerSecond is 30, expected 25 (the sequence fps)"
    ]
    problems = usd.check_scene(
        scene, expected_frames=T + 1, joint_count=J + 1, display_name="x.usdc"
    )
    assert problems == [
        f"x.usdc: time code range is [0, {T - 1}], expected [0, {T}] for {T + 1} frames",
        f"x.usdc: prim /World/Humanoid/Links: {J} links, expected {J + 1} (one per body joint)",
        f"x.usdc: prim /World/Humanoid/Links/joint_000: xformOp:translate has {T} time samples spanning "
        f"[0, {T - 1}], expected {T + 1} frames [0, {T}]",
        f"x.usdc: prim /World/Humanoid/Links/joint_000: xformOp:orient has {T} time samples spanning "
        f"[0, {T - 1}], expected {T + 1} frames [0, {T}]",
        f"x.usdc: prim /World/Humanoid/Joints: {J - 1} joints, expected {J} (one per non-root joint)",
        f"x.usdc: prim /World/Object: xformOp:translate has {T} time samples spanning "
        f"[0, {T - 1}], expected {T + 1} frames [0, {T}]",
        f"x.usdc: prim /World/Object: xformOp:orient has {T} time samples spanning "
        f"[0, {T - 1}], expected {T + 1} frames [0, {T}]",
    ]


def test_check_object_and_joint_problems(scene, tmp_path):
    stage = _open(scene)
    obj = stage.GetPrimAtPath("/World/Object")
    UsdPhysics.MassAPI(obj).GetMassAttr().Set(0.0)
    for hull in stage.GetPrimAtPath("/World/Object/Collision").GetChildren():
        hull.RemoveAPI(UsdPhysics.CollisionAPI)
    joint = UsdPhysics.Joint(stage.GetPrimAtPath("/World/Humanoid/Joints/joint_002"))
    joint.GetBody0Rel().SetTargets(["/World/Humanoid/Links/nowhere"])
    stage.RemovePrim("/World/PhysicsScene")
    bad = tmp_path / "bad.usdc"
    stage.GetRootLayer().Export(str(bad))
    assert usd.check_scene(bad, display_name="bad.usdc") == [
        "bad.usdc: no UsdPhysics.Scene prim (expected /World/PhysicsScene)",
        "bad.usdc: prim /World/Humanoid/Joints/joint_002: body0 target /World/Humanoid/Links/nowhere does not exist",
        "bad.usdc: prim /World/Object: physics:mass is 0.0, expected > 0",
        "bad.usdc: prim /World/Object: no descendant with UsdPhysics.CollisionAPI",
    ]


def test_check_truncated_file(scene, tmp_path):
    data = scene.read_bytes()
    bad = tmp_path / "truncated.usdc"
    bad.write_bytes(data[: len(data) // 2])
    problems = usd.check_scene(bad, 30.0, 12, 5, display_name="scenes/truncated.usdc")
    toc_offset = int.from_bytes(
        data[16:24], "little"
    )  # crate bootstrap: magic, version, TOC offset
    assert problems == [
        f"scenes/truncated.usdc: cannot open as a USD stage: Sdf crate file corrupt, possibly truncated: "
        f"table of contents at offset {toc_offset} but file size is {len(data) // 2}"
    ]


def test_check_text_file(tmp_path):
    bad = tmp_path / "notes.usdc"
    bad.write_text("this is not a USD file\n")
    assert usd.check_scene(bad) == [
        f"{bad}: cannot open as a USD stage: File too small to contain bootstrap structure"
    ]
    longer = tmp_path / "notes.usdc"
    longer.write_text("this is not a USD file\n" * 100)
    assert usd.check_scene(longer, display_name="notes.usdc") == [
        "notes.usdc: cannot open as a USD stage: Sdf crate bootstrap section corrupt"
    ]
    other = tmp_path / "notes.txt"
    other.write_text("this is not a USD file\n")
    assert usd.check_scene(other, display_name="notes.txt") == [
        f"notes.txt: cannot open as a USD stage: Cannot determine file format for @{other}@"
    ]


def test_check_missing_file(tmp_path):
    assert usd.check_scene(tmp_path / "absent.usdc", display_name="absent.usdc") == [
        "absent.usdc: no such file"
    ]
    assert usd.check_scene(tmp_path, display_name="dir") == ["dir: not a regular file"]


def test_check_reads_the_file_not_an_open_layer(scene, tmp_path):
    """A stage kept open in-process must not hide what is on disk."""
    held = Usd.Stage.Open(str(scene))  # registers the layer under the file's path
    assert held.GetPrimAtPath("/World/Humanoid").HasAPI(UsdPhysics.ArticulationRootAPI)
    stage = _open(scene)
    stage.GetPrimAtPath("/World/Humanoid").RemoveAPI(UsdPhysics.ArticulationRootAPI)
    stage.GetRootLayer().Export(str(scene))
    assert usd.check_scene(scene, display_name="x") == [
        "x: prim /World/Humanoid: missing UsdPhysics.ArticulationRootAPI"
    ]
    del held


# --- the real default body model, when it is there ------------------------------------------


def test_anny_scene(tmp_path):
    anny = pytest.importorskip("hahoi_batch.bodies.anny")
    try:
        body = anny.AnnyBody()
    except Exception as exc:  # noqa: BLE001 - model data not available on this machine
        pytest.skip(f"AnnyBody unavailable: {exc}")
    J = len(body.joint_names)
    T = 30
    shape = np.asarray(body.default_shape(), np.float32)
    rest = body.rest(shape)
    joint_rot = rot.from_axis_angle(np.random.default_rng(0).normal(0, 0.1, (T, J, 3))).astype(
        np.float32
    )
    root_pos = np.tile(rest.joints[:1], (T, 1)).astype(np.float32)
    posed = body.forward(shape, root_pos, joint_rot)
    seq = make_sequence(TreeBody.chain(), T=T)
    traj = seq.trajectories["kinematic"]
    traj.body = BodyTrack(shape, root_pos, joint_rot[:, 0], joint_rot, posed.joints, posed.hand_pos)
    seq.body_model = body.name
    path = tmp_path / "anny.usdc"
    start = time.perf_counter()
    usd.write_scene(path, seq, body)
    elapsed = time.perf_counter() - start
    assert usd.check_scene(path, 30.0, T, J) == []
    stage = _open(path)
    assert (
        len(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Body/Skeleton")).GetJointsAttr().Get())
        == J
    )
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Body/Skin")).GetPointsAttr().Get()) == len(
        rest.vertices
    )
    assert elapsed < 10.0
