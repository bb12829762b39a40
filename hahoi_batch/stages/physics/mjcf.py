"""Simulated humanoid from a body-model shape: MJCF with one fixed topology for every shape.

The body model (Anny: 104 bones) is reduced to 33 rigid links with a fixed tree, fixed joint types
and fixed order, so that the humanoids of all sequences can share one batched MuJoCo-Warp model
(worlds must share topology; sizes, masses and gains differ per world):

* ``pelvis`` (free joint, the root), ``spine``, ``chest``, ``neck``, ``head``;
* per side (``L``/``R``): ``thigh``, ``shin``, ``foot``, ``toes``, ``clavicle``, ``upper_arm``,
  ``forearm``, ``hand``, ``thumb1..3``, ``fingers1..3`` (the four fingers grouped, one link per
  phalanx level).

Conventions (those of the body model, see ``bodies/anny.py``): z-up, the body faces -y, its left
is +x, and every link frame is world-axis-aligned in the rest pose (the body model's A-pose), so
``qpos = 0`` is the rest pose and a link's joint rotation equals the body model's rotation of the
bone it follows relative to the bone its parent link follows.

Joints:

* main joints (spine, chest, neck, head, hips, knees, ankles, clavicles, shoulders, elbows, wrists,
  thumb base) are **three hinges x, y, z** in the link frame (intrinsic XYZ Euler angles:
  R = Rx(q0) Ry(q1) Rz(q2)). Hinges rather than ball joints: the residual action
  q_target = q_ref + alpha * a is then a plain sum per coordinate, every coordinate has its own
  limit and gain, and MuJoCo's position actuators drive hinges natively. Three hinges at knees and
  elbows keep the reduction exact: the body model's twist bones (upperarm02, lowerarm02,
  lowerleg02...) fold into the next joint. The Euler decomposition is exact except at its
  singularity (|q1| = 90 deg);
* toes, thumb phalanges 2-3 and the grouped finger phalanges are **single flexion hinges** whose
  axes come from the rest-pose hand / foot geometry (positive = flexion).

That is 6 (root) + 72 hinge degrees of freedom: 4 x 3 for the trunk and head, and per side 3 x 8
(hip, knee, ankle, clavicle, shoulder, elbow, wrist, thumb base) + 6 single hinges (toes, thumb 2-3,
finger groups 1-3). All 72 hinges are PD-driven.

Geometry and mass: every body-model vertex belongs to the link of its dominant skinning bone;
links get capsules (limbs, neck, head, clavicles, thumbs) or boxes (pelvis, spine, chest, feet,
toes, hands, finger groups) fitted to their vertices. Masses, centres of mass and inertias come
from interior samples of the closed body mesh at ``HumanoidConfig.density`` (each sample belongs to
the link of its nearest vertex), so the total mass is the mesh volume times the density and follows
the shape; links with too few samples (fingers) use their geometry's mass instead.

PD gains are not in the MJCF (no ``<motor>``; Newton drives joint targets): ``HumanoidSpec.kp``
and ``kd`` hold them per degree of freedom. Load-bearing joints (legs, spine, chest) get
``kp_load_per_kg x total mass`` (toes a tenth of it), the others ``kp_free_per_kg x subtree mass``;
kd = ``kd_ratio x kp``. MuJoCo integrates the PD stiffness explicitly, so every joint's armature is
at least ``kp x armature_dt^2``: light links (feet, hands, fingers) then stay stable at simulation
steps up to ``armature_dt`` (without it a standing humanoid rocks and falls at dt = 1/120 s).

Reference conversion (``reference_to_qpos`` / ``qpos_to_body_track``): exact on the mapped bones,
up to the reduction: a body-model bone that is not followed by a link (twist bones, metacarpals,
toes other than the middle one's first phalanx, eyes...) is folded into its link (identity when
expanding back), the four fingers of a phalanx level share the mean of their flexion angles, and a
single-hinge joint keeps the twist of the rotation about its axis. ``qpos`` is Newton's
``joint_q`` layout for one humanoid: root position (3), root quaternion xyzw (4), then the hinge
coordinates in ``HumanoidSpec.dof_names`` order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.stages.physics.config import HumanoidConfig
from hahoi_batch.structures import BodyTrack

JointKind = Literal["free", "xyz", "hinge"]
GeomKind = Literal["capsule", "box", "box_pca"]
AxisKind = Literal["toe", "finger", "thumb"]


@dataclass(frozen=True)
class LinkDef:
    """One link of the reduced skeleton (topology only, shape-independent).

    bone: the body-model joint whose rotation the link follows (its origin is that joint's rest
        position).
    members: body-model joints that share the link's joint value (the grouped fingers; else just
        ``bone``).
    load: load-bearing (gains scale with total mass) or not (gains scale with subtree mass).
    gain: multiplier of the PD stiffness (toes: a tenth of the leg joints').
    limits: per degree of freedom (lower, upper) [deg].
    """

    name: str
    bone: str
    parent: str | None
    joint: JointKind
    geom: GeomKind
    load: bool
    limits: tuple[tuple[float, float], ...] = ()
    axis: AxisKind | None = None
    gain: float = 1.0
    members: tuple[str, ...] = ()


def _anny_fingers(side: str) -> list[tuple[str, str, str]]:
    return [tuple(f"finger{f}-{k}.{side}" for k in (1, 2, 3)) for f in range(1, 6)]


def _smpl_fingers(side: str) -> list[tuple[str, str, str]]:
    prefix = {"L": "left", "R": "right"}[side]
    return [tuple(f"{prefix}_{f}{k}" for k in (1, 2, 3)) for f in ("thumb", "index", "middle", "ring", "pinky")]


FINGER_CHAINS = {"anny": _anny_fingers, "smplx": _smpl_fingers, "smplh": _smpl_fingers}
"""Per body model: side ("L" / "R") -> five (base, middle, tip) phalanx joint names, thumb to
pinky (the hinge axes come from their rest positions)."""

# The joint each link follows, per body model ("{s}": the side as the model spells it). An SMPL
# joint's rotation moves the segment below it, as an Anny bone does, so each link follows the joint
# at its origin (the shin ``left_knee``, the toes ``left_foot``); SMPL's spine2 folds into the spine
# link, jaw and eyes into the head.
_ANNY_BONES = {"pelvis": "root", "thigh": "upperleg01.{s}", "shin": "lowerleg01.{s}", "foot": "foot.{s}",
               "toes": "toe3-1.{s}", "spine": "spine03", "chest": "spine01", "neck": "neck01", "head": "head",
               "clavicle": "clavicle.{s}", "upper_arm": "upperarm01.{s}", "forearm": "lowerarm01.{s}", "hand": "wrist.{s}"}
_SMPL_BONES = {"pelvis": "pelvis", "thigh": "{s}_hip", "shin": "{s}_knee", "foot": "{s}_ankle", "toes": "{s}_foot",
               "spine": "spine1", "chest": "spine3", "neck": "neck", "head": "head", "clavicle": "{s}_collar",
               "upper_arm": "{s}_shoulder", "forearm": "{s}_elbow", "hand": "{s}_wrist"}


def _reduced_skeleton(bones: dict[str, str], sides: dict[str, str], fingers) -> tuple[LinkDef, ...]:
    """The reduced skeleton in MJCF (depth-first) order. bones: link -> body-model joint name
    (``{s}`` = ``sides[L / R]``); fingers: ``FINGER_CHAINS`` entry (thumb links follow its thumb
    chain, the finger groups its middle finger, with the other four fingers as members)."""
    L = LinkDef
    b = lambda link, s="": bones[link].format(s=sides.get(s, s))  # noqa: E731
    links = [L("pelvis", b("pelvis"), None, "free", "box", True)]
    for s in ("L", "R"):
        links += [
            L(f"{s}_thigh", b("thigh", s), "pelvis", "xyz", "capsule", True, ((-150, 50), (-70, 70), (-70, 70))),
            L(f"{s}_shin", b("shin", s), f"{s}_thigh", "xyz", "capsule", True, ((-10, 165), (-30, 30), (-60, 60))),
            L(f"{s}_foot", b("foot", s), f"{s}_shin", "xyz", "box", True, ((-60, 60), (-45, 45), (-45, 45))),
            L(f"{s}_toes", b("toes", s), f"{s}_foot", "hinge", "box", True, ((-60, 45),), axis="toe", gain=0.1),
        ]
    links += [
        L("spine", b("spine"), "pelvis", "xyz", "box", True, ((-60, 90), (-60, 60), (-60, 60))),
        L("chest", b("chest"), "spine", "xyz", "box", True, ((-60, 90), (-60, 60), (-60, 60))),
        L("neck", b("neck"), "chest", "xyz", "capsule", False, ((-60, 80), (-60, 60), (-80, 80))),
        L("head", b("head"), "neck", "xyz", "capsule", False, ((-60, 80), (-60, 60), (-80, 80))),
    ]
    for s in ("L", "R"):
        thumb, *others = fingers(s)
        links += [
            L(f"{s}_clavicle", b("clavicle", s), "chest", "xyz", "capsule", False, ((-45, 45), (-45, 45), (-45, 45))),
            L(f"{s}_upper_arm", b("upper_arm", s), f"{s}_clavicle", "xyz", "capsule", False, ((-180, 180), (-100, 100), (-180, 180))),
            L(f"{s}_forearm", b("forearm", s), f"{s}_upper_arm", "xyz", "capsule", False, ((-170, 40), (-100, 100), (-130, 130))),
            L(f"{s}_hand", b("hand", s), f"{s}_forearm", "xyz", "box_pca", False, ((-100, 100), (-100, 100), (-130, 130))),
            L(f"{s}_thumb1", thumb[0], f"{s}_hand", "xyz", "capsule", False, ((-70, 70), (-70, 70), (-70, 70))),
            L(f"{s}_thumb2", thumb[1], f"{s}_thumb1", "hinge", "capsule", False, ((-30, 90),), axis="thumb"),
            L(f"{s}_thumb3", thumb[2], f"{s}_thumb2", "hinge", "capsule", False, ((-30, 90),), axis="thumb"),
        ]
        for k in (1, 2, 3):
            links.append(L(f"{s}_fingers{k}", others[1][k - 1], f"{s}_hand" if k == 1 else f"{s}_fingers{k - 1}",
                           "hinge", "box_pca", False, ((-30, 100),), axis="finger",
                           members=tuple(chain[k - 1] for chain in others)))
    return tuple(links)


_SMPL_SKELETON = _reduced_skeleton(_SMPL_BONES, {"L": "left", "R": "right"}, _smpl_fingers)
SKELETONS: dict[str, tuple[LinkDef, ...]] = {
    "anny": _reduced_skeleton(_ANNY_BONES, {}, _anny_fingers), "smplx": _SMPL_SKELETON, "smplh": _SMPL_SKELETON}
"""Reduced skeleton per body model (``BodyModel.name``)."""

_HAND_LINK_SUFFIXES = ("hand", "thumb1", "thumb2", "thumb3", "fingers1", "fingers2", "fingers3")


@dataclass
class HumanoidSpec:
    """The simulated humanoid of one shape and its mapping to the body model.

    Shapes: B links (33), D hinge degrees of freedom (72), J body-model joints. Link order is the
    MJCF body order (= Newton body order within one humanoid), dof order the MJCF joint order
    (= Newton ``joint_qd`` order after the 6 free-joint dofs).

    mjcf: the MJCF document (no actuators).
    link_parent: (B,) parent link index, -1 for the pelvis.
    link_bone: (B,) body-model joint followed by each link.
    link_members / link_anchors: per link, the body-model joints sharing its value and, for each,
        the ancestor joint its rotation is taken relative to (a member of the parent link).
    link_kind: per link ``"free"`` | ``"xyz"`` | ``"hinge"``.
    link_dof_start / link_dof_count: (B,) slice of each link's dofs in ``dof_names``.
    hinge_axis: (B, 3) unit axis of single-hinge links in the link (= parent) frame, else 0.
    bone_link: (J,) link that carries each body-model joint (folded joints -> their link).
    link_rest_pos: (B, 3) rest position of each link origin relative to the pelvis origin [m].
    link_mass: (B,) [kg]; link_com: (B, 3) centre of mass in the link frame [m]; total_mass [kg].
    root_height: pelvis height above the ground when standing in the rest pose [m].
    height: top of the head geometry above the ground in the rest pose [m].
    dof_lower / dof_upper: (D,) joint limits [rad].
    kp [N m/rad], kd [N m s/rad], armature [kg m^2], effort_limit [N m]: (D,) per dof.
    hand_links: (2, 7) link indices of the left and right hand (hand, thumb1-3, fingers1-3).
    link_part: (B,) index into ``BodyModel.contact_parts`` of each link (-1 none).
    bone_parent: (J,) parent of each body-model joint (-1 for the root).
    """

    body_model: str
    shape: np.ndarray
    mjcf: str
    link_names: tuple[str, ...]
    link_parent: np.ndarray
    link_bone: np.ndarray
    link_members: tuple[tuple[int, ...], ...]
    link_anchors: tuple[tuple[int, ...], ...]
    link_kind: tuple[str, ...]
    link_dof_start: np.ndarray
    link_dof_count: np.ndarray
    hinge_axis: np.ndarray
    dof_names: tuple[str, ...]
    bone_link: np.ndarray
    link_rest_pos: np.ndarray
    link_mass: np.ndarray
    link_com: np.ndarray
    total_mass: float
    root_height: float
    height: float
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    armature: np.ndarray
    effort_limit: np.ndarray
    hand_links: np.ndarray
    link_part: np.ndarray
    bone_parent: np.ndarray

    @property
    def num_body_joints(self) -> int:
        return len(self.bone_parent)

    @property
    def num_links(self) -> int:
        return len(self.link_names)

    @property
    def num_dofs(self) -> int:
        """Hinge degrees of freedom (actuated), without the root's 6."""
        return len(self.dof_names)

    @property
    def num_q(self) -> int:
        """Coordinates of one humanoid in Newton's ``joint_q``: 7 (root) + num_dofs."""
        return 7 + self.num_dofs


# --- geometry fitting ------------------------------------------------------------------------


@dataclass
class _Geom:
    """A fitted collision primitive in its link's frame: capsule (size = radius, half-length along
    the local z of ``quat``) or box (size = half-extents)."""

    kind: Literal["capsule", "box"]
    pos: np.ndarray
    quat: np.ndarray  # xyzw, local z = capsule axis
    size: np.ndarray

    def volume(self) -> float:
        if self.kind == "box":
            return float(8.0 * np.prod(self.size))
        r, h = self.size[:2]
        return float(np.pi * r * r * (2.0 * h) + 4.0 / 3.0 * np.pi * r**3)

    def inertia(self, mass: float) -> np.ndarray:
        """(3, 3) inertia about the geometry's centre in the link frame [kg m^2] (capsule as a
        cylinder of the full length: adequate for the small links that use it)."""
        if self.kind == "box":
            a, b, c = 2.0 * self.size
            local = mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        else:
            r, h = self.size[:2]
            length = 2.0 * h + 2.0 * r
            ixx = mass * (3.0 * r * r + length * length) / 12.0
            local = np.diag([ixx, ixx, 0.5 * mass * r * r])
        m = rot.to_matrix(self.quat)
        return m @ local @ m.T

    def top(self) -> float:
        """Highest z of the primitive in the link frame [m]."""
        m = rot.to_matrix(self.quat)
        if self.kind == "box":
            return float(self.pos[2] + np.abs(m[2]) @ self.size)
        r, h = self.size[:2]
        return float(self.pos[2] + abs(m[2, 2]) * h + r)

    def bottom(self) -> float:
        m = rot.to_matrix(self.quat)
        if self.kind == "box":
            return float(self.pos[2] - np.abs(m[2]) @ self.size)
        r, h = self.size[:2]
        return float(self.pos[2] - abs(m[2, 2]) * h - r)


def _quat_z_to(axis: np.ndarray) -> np.ndarray:
    """xyzw rotation taking +z onto ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.clip(z @ axis, -1.0, 1.0))
    if c < -1.0 + 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    v = np.cross(z, axis)
    q = np.array([v[0], v[1], v[2], 1.0 + c])
    return q / np.linalg.norm(q)


def _pca_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) columns = principal axes (largest variance first), right-handed."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.T
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return axes


def _fit_capsule(points: np.ndarray) -> _Geom:
    """Capsule along the points' principal axis: radius = mean distance from the axis, ends at the
    0.5th / 99.5th percentile of the projections."""
    centre = points.mean(axis=0)
    axis = _pca_axes(points)[:, 0]
    t = (points - centre) @ axis
    radial = np.linalg.norm((points - centre) - t[:, None] * axis, axis=1)
    r = max(float(radial.mean()), 0.004)
    lo, hi = np.percentile(t, [0.5, 99.5])
    half = max(0.5 * (hi - lo) - r, 0.002)
    pos = centre + 0.5 * (lo + hi) * axis
    return _Geom("capsule", pos, _quat_z_to(axis), np.array([r, half, 0.0]))


def _fit_box(points: np.ndarray, pca: bool, exact_bottom: bool = False) -> _Geom:
    """Box over the 2nd-98th percentile of the points, axis-aligned in the link frame or along the
    principal axes; ``exact_bottom`` puts the bottom at the lowest point (feet: the sole)."""
    axes = _pca_axes(points) if pca else np.eye(3)
    local = points @ axes
    lo, hi = np.percentile(local, [2.0, 98.0], axis=0)
    if exact_bottom and not pca:
        lo[2] = local[:, 2].min()
    half = np.maximum(0.5 * (hi - lo), 0.003)
    pos = axes @ (0.5 * (lo + hi))
    return _Geom("box", pos, rot.from_matrix(axes), half)


# --- mass properties -------------------------------------------------------------------------


def _mass_properties(
    vertices: np.ndarray, faces: np.ndarray, vertex_link: np.ndarray, num_links: int, pitch: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-link sample count (B,), volume (B,) [m^3], centre of mass (B, 3) and inertia about it
    (B, 3, 3) per unit density, from interior grid samples of the closed mesh."""
    from hahoi_batch.stages.physics.collision import points_inside_mesh

    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    axes = [np.arange(lo[k] + 0.5 * pitch, hi[k], pitch) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = grid[points_inside_mesh(vertices, faces, grid)]
    from scipy.spatial import cKDTree  # only when building specs, not on the GPU step path

    _, nearest = cKDTree(vertices).query(inside)
    link = vertex_link[nearest]
    cell = pitch**3
    count = np.bincount(link, minlength=num_links)
    volume = count * cell
    com = np.zeros((num_links, 3))
    inertia = np.zeros((num_links, 3, 3))
    for b in range(num_links):
        p = inside[link == b]
        if len(p) == 0:
            continue
        com[b] = p.mean(axis=0)
        d = p - com[b]
        second = d.T @ d * cell
        inertia[b] = np.trace(second) * np.eye(3) - second + np.eye(3) * volume[b] * pitch**2 / 6.0
    return count, volume, com, inertia


# --- building --------------------------------------------------------------------------------


def _hand_axes(joints: np.ndarray, index: dict[str, int], chains) -> tuple[np.ndarray, np.ndarray]:
    """Flexion axes (positive = curl toward the palm) of the grouped fingers and of the thumb of one
    hand, in the (world-aligned) rest frame. chains: five (base, middle, tip) joint names, thumb
    to pinky."""
    p = [[joints[index[name]] for name in chain] for chain in chains]  # p[finger][phalanx]
    d = p[2][2] - p[2][0]
    d /= np.linalg.norm(d)
    line = p[4][0] - p[1][0]
    line -= d * (line @ d)
    line /= np.linalg.norm(line)
    normal = np.cross(d, line)
    # The palm is on the side the fingers curl toward in the rest pose (fallback: the thumb's side).
    bend = np.zeros(3)
    for f in (1, 2, 3, 4):
        a, b, c = p[f]
        bend += (c - b) / np.linalg.norm(c - b) - (b - a) / np.linalg.norm(b - a)
    side_score = bend @ normal
    if abs(side_score) < 1e-4:
        side_score = (p[0][2] - p[2][0]) @ normal
    palm = normal if side_score > 0 else -normal
    finger_axis = np.cross(d, palm)
    # Thumb: curls toward the palm centre (between the index and little knuckles, palm side).
    dt = p[0][2] - p[0][1]
    dt /= np.linalg.norm(dt)
    toward = 0.5 * (p[1][0] + p[4][0]) + 0.02 * palm - p[0][1]
    toward -= dt * (toward @ dt)
    toward /= np.linalg.norm(toward)
    thumb_axis = np.cross(dt, toward)
    return finger_axis / np.linalg.norm(finger_axis), thumb_axis / np.linalg.norm(thumb_axis)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def build_humanoid_mjcf(
    body: BodyModel, shape: np.ndarray, config: HumanoidConfig | None = None
) -> tuple[str, HumanoidSpec]:
    """MJCF of the simulated humanoid for one body-model shape, and its ``HumanoidSpec``.

    body: the body model (its ``name`` selects the reduced skeleton in ``SKELETONS``).
    shape: (P,) shape parameters.
    Returns (mjcf, spec) with ``spec.mjcf == mjcf``. The humanoid stands in the rest pose with its
    feet on z = 0 at ``qpos = 0`` (pelvis at ``spec.root_height``). Costs ~2-4 s (interior sampling).
    """
    config = config or HumanoidConfig()
    skeleton = SKELETONS.get(body.name)
    if skeleton is None:
        raise ValueError(f"no reduced humanoid skeleton for body model {body.name!r}; known: {sorted(SKELETONS)}")
    shape = np.asarray(shape, dtype=np.float32).reshape(-1)
    rest = body.rest(shape)
    joints = rest.joints.astype(np.float64)
    vertices = rest.vertices.astype(np.float64)
    names = list(body.joint_names)
    index = {n: i for i, n in enumerate(names)}
    parents = np.asarray(body.parents)
    link_names = [lk.name for lk in skeleton]
    link_index = {n: i for i, n in enumerate(link_names)}
    B = len(skeleton)

    # Which link carries each body-model joint: a link's members, else the nearest ancestor's link.
    bone_link = np.full(len(names), -1, dtype=np.int64)
    for b, lk in enumerate(skeleton):
        for m in lk.members or (lk.bone,):
            bone_link[index[m]] = b
    for j in range(len(names)):
        if bone_link[j] < 0:
            p = parents[j]
            if p < 0:
                raise ValueError(f"body-model root {names[j]!r} is not followed by any link")
            bone_link[j] = bone_link[p]  # parents[j] < j: already assigned

    link_parent = np.array([link_index[lk.parent] if lk.parent else -1 for lk in skeleton])
    link_bone = np.array([index[lk.bone] for lk in skeleton])
    members = tuple(tuple(index[m] for m in (lk.members or (lk.bone,))) for lk in skeleton)
    member_sets = [set(m) for m in members]
    anchors = []
    for b, lk in enumerate(skeleton):
        row = []
        for m in members[b]:
            a = parents[m]
            if link_parent[b] >= 0:
                while a >= 0 and a not in member_sets[link_parent[b]]:
                    a = parents[a]
                if a < 0:
                    raise ValueError(f"link {lk.name}: member {names[m]} has no ancestor in its parent link")
            row.append(int(a))
        anchors.append(tuple(row))

    origin = joints[link_bone]  # (B, 3) link origins in the rest frame (pelvis at 0)
    # Geometry from the vertices of each link (dominant skinning bone -> link).
    dominant = rest.skin_indices[np.arange(len(vertices)), np.argmax(rest.skin_weights, axis=1)]
    vertex_link = bone_link[dominant]
    geoms: list[_Geom] = []
    for b, lk in enumerate(skeleton):
        pts = vertices[vertex_link == b] - origin[b]
        if len(pts) < 8:
            raise ValueError(f"link {lk.name} has only {len(pts)} vertices to fit its geometry")
        if lk.geom == "capsule":
            geoms.append(_fit_capsule(pts))
        else:
            exact_bottom = lk.name.endswith(("_foot", "_toes"))
            geoms.append(_fit_box(pts, pca=lk.geom == "box_pca", exact_bottom=exact_bottom))

    # Mass properties per unit density from interior samples; small links from their geometry.
    count, volume, com, inertia = _mass_properties(vertices, body.faces, vertex_link, B, config.mass_grid_pitch)
    rho = config.density
    mass = np.zeros(B)
    link_com = np.zeros((B, 3))
    link_inertia = np.zeros((B, 3, 3))
    for b in range(B):
        if count[b] >= config.min_link_samples:
            mass[b] = rho * volume[b]
            link_com[b] = com[b] - origin[b]
            link_inertia[b] = rho * inertia[b]
        else:
            mass[b] = rho * geoms[b].volume()
            link_com[b] = geoms[b].pos
            link_inertia[b] = geoms[b].inertia(mass[b])
    subtree = mass.copy()
    for b in range(B - 1, 0, -1):
        subtree[link_parent[b]] += subtree[b]
    total_mass = float(mass.sum())

    # Standing height: the soles (lowest geometry) on z = 0.
    bottoms = np.array([origin[b, 2] + geoms[b].bottom() for b in range(B)])
    tops = np.array([origin[b, 2] + geoms[b].top() for b in range(B)])
    root_height = float(-bottoms.min())
    height = float(tops.max() + root_height)

    # Joints: dofs, axes, limits, gains.
    axes_by_side = {s: _hand_axes(joints, index, FINGER_CHAINS[body.name](s)) for s in ("L", "R")}
    dof_names: list[str] = []
    dof_link: list[int] = []
    lower: list[float] = []
    upper: list[float] = []
    hinge_axis = np.zeros((B, 3))
    link_kind = tuple(lk.joint for lk in skeleton)
    dof_start = np.zeros(B, dtype=np.int64)
    dof_count = np.zeros(B, dtype=np.int64)
    dof_axes: list[np.ndarray] = []
    for b, lk in enumerate(skeleton):
        dof_start[b] = len(dof_names)
        if lk.joint == "free":
            continue
        if lk.joint == "xyz":
            axes = [np.eye(3)[k] for k in range(3)]
            suffixes = ["_x", "_y", "_z"]
        else:
            side = lk.name[0]
            if lk.axis == "toe":
                a = np.array([1.0, 0.0, 0.0])
            elif lk.axis == "finger":
                a = axes_by_side[side][0]
            else:
                a = axes_by_side[side][1]
            hinge_axis[b] = a
            axes = [a]
            suffixes = ["_flex"]
        for k, (axis, suffix) in enumerate(zip(axes, suffixes)):
            dof_names.append(lk.name + suffix)
            dof_link.append(b)
            dof_axes.append(axis)
            lower.append(np.deg2rad(lk.limits[k][0]))
            upper.append(np.deg2rad(lk.limits[k][1]))
        dof_count[b] = len(axes)
    dof_link_arr = np.array(dof_link)
    load = np.array([skeleton[b].load for b in dof_link_arr])
    kp = np.where(load, config.kp_load_per_kg * total_mass, config.kp_free_per_kg * subtree[dof_link_arr])
    kp = np.maximum(kp * np.array([skeleton[b].gain for b in dof_link_arr]), config.kp_min)
    kd = config.kd_ratio * kp
    # MuJoCo integrates the PD stiffness explicitly: armature >= kp dt^2 keeps sqrt(kp / I) dt <= 1.
    armature = np.maximum.reduce(
        [config.armature_per_kg * subtree[dof_link_arr], np.full(len(kp), config.armature_min), kp * config.armature_dt**2]
    )
    effort = config.effort_limit_per_kp * kp

    # MJCF document.
    children: dict[int, list[int]] = {b: [] for b in range(B)}
    for b in range(1, B):
        children[int(link_parent[b])].append(b)
    lines = [
        f'<mujoco model="hahoi_{body.name}_humanoid">',
        '  <compiler angle="radian" autolimits="true"/>',
        "  <default>",
        f'    <joint type="hinge" damping="{config.joint_damping:.9g}" limited="true"/>',
        f'    <geom condim="3" friction="{config.friction:.9g} 0.005 0.0001" density="0"/>',
        "  </default>",
        "  <worldbody>",
    ]

    def emit(b: int, depth: int) -> None:
        pad = "  " * depth
        lk = skeleton[b]
        pos = origin[b] - (origin[link_parent[b]] if link_parent[b] >= 0 else np.array([0.0, 0.0, -root_height]))
        lines.append(f'{pad}<body name="{lk.name}" pos="{_fmt(pos)}">')
        if lk.joint == "free":
            lines.append(f'{pad}  <freejoint name="root"/>')
        for d in range(dof_start[b], dof_start[b] + dof_count[b]):
            lines.append(
                f'{pad}  <joint name="{dof_names[d]}" axis="{_fmt(dof_axes[d])}" range="{lower[d]:.9g} {upper[d]:.9g}" '
                f'armature="{armature[d]:.9g}" actuatorfrcrange="{-effort[d]:.9g} {effort[d]:.9g}"/>'
            )
        ine = link_inertia[b]
        lines.append(
            f'{pad}  <inertial pos="{_fmt(link_com[b])}" mass="{mass[b]:.9g}" '
            f'fullinertia="{_fmt([ine[0, 0], ine[1, 1], ine[2, 2], ine[0, 1], ine[0, 2], ine[1, 2]])}"/>'
        )
        g = geoms[b]
        size = g.size[:2] if g.kind == "capsule" else g.size
        q = g.quat  # xyzw -> MJCF wxyz
        lines.append(
            f'{pad}  <geom name="{lk.name}_geom" type="{g.kind}" pos="{_fmt(g.pos)}" '
            f'quat="{_fmt([q[3], q[0], q[1], q[2]])}" size="{_fmt(size)}"/>'
        )
        for c in children[b]:
            emit(c, depth + 1)
        lines.append(f"{pad}</body>")

    emit(0, 2)
    lines += ["  </worldbody>", "</mujoco>", ""]
    xml = "\n".join(lines)

    part_of_joint = body.part_of_joint()
    spec = HumanoidSpec(
        body_model=body.name,
        shape=shape.copy(),
        mjcf=xml,
        link_names=tuple(link_names),
        link_parent=link_parent,
        link_bone=link_bone,
        link_members=members,
        link_anchors=tuple(anchors),
        link_kind=link_kind,
        link_dof_start=dof_start,
        link_dof_count=dof_count,
        hinge_axis=hinge_axis,
        dof_names=tuple(dof_names),
        bone_link=bone_link,
        link_rest_pos=origin,
        link_mass=mass,
        link_com=link_com,
        total_mass=total_mass,
        root_height=root_height,
        height=height,
        dof_lower=np.array(lower),
        dof_upper=np.array(upper),
        kp=kp,
        kd=kd,
        armature=armature,
        effort_limit=effort,
        hand_links=np.array([[link_index[f"{s}_{n}"] for n in _HAND_LINK_SUFFIXES] for s in ("L", "R")]),
        link_part=np.asarray(part_of_joint)[link_bone],
        bone_parent=parents.astype(np.int64),
    )
    return xml, spec


# --- reference conversion ----------------------------------------------------------------------


def euler_xyz_from_quat(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3) intrinsic XYZ angles (a, b, c) with R = Rx(a) Ry(b) Rz(c) [rad];
    b in [-pi/2, pi/2]."""
    m = rot.to_matrix(q)
    b = np.arcsin(np.clip(m[..., 0, 2], -1.0, 1.0))
    a = np.arctan2(-m[..., 1, 2], m[..., 2, 2])
    c = np.arctan2(-m[..., 0, 1], m[..., 0, 0])
    return np.stack([a, b, c], axis=-1)


def quat_from_euler_xyz(e: np.ndarray) -> np.ndarray:
    """(..., 3) intrinsic XYZ angles [rad] -> (..., 4) xyzw, R = Rx(e0) Ry(e1) Rz(e2)."""
    e = np.asarray(e, dtype=np.float64)
    eye = np.eye(3)
    qs = [rot.from_axis_angle(e[..., k : k + 1] * eye[k]) for k in range(3)]
    return rot.multiply(rot.multiply(qs[0], qs[1]), qs[2])


def _hinge_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw -> (...,) angle of the twist of q about the unit ``axis`` [rad], in (-pi, pi]."""
    q = np.asarray(q, dtype=np.float64)
    angle = 2.0 * np.arctan2(q[..., :3] @ axis, q[..., 3])
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def world_rotations(joint_rot: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(T, J, 4) local rotations (entry 0 = root world rotation) -> (T, J, 4) world rotations."""
    world = np.empty_like(np.asarray(joint_rot, dtype=np.float64))
    for j, p in enumerate(parents):
        world[:, j] = joint_rot[:, j] if p < 0 else rot.multiply(world[:, p], joint_rot[:, j])
    return world


def reference_to_qpos(spec: HumanoidSpec, body_track: BodyTrack) -> np.ndarray:
    """Body-model motion -> humanoid coordinates (T, 7 + D) in Newton ``joint_q`` layout.

    body_track: T frames; uses ``joint_rot`` (T, J, 4) local xyzw and ``root_pos`` (T, 3).
    A link's rotation relative to its parent link is ``G_anchor^-1 G_member`` (world rotations of
    the body model); three-hinge links take its XYZ Euler angles, single hinges its twist about the
    hinge axis, averaged over the grouped members.
    """
    parents = spec.bone_parent
    joint_rot = rot.normalize(np.asarray(body_track.joint_rot, dtype=np.float64))
    T = joint_rot.shape[0]
    world = world_rotations(joint_rot, parents)
    qpos = np.zeros((T, spec.num_q))
    qpos[:, :3] = body_track.root_pos
    qpos[:, 3:7] = rot.normalize(world[:, spec.link_bone[0]])
    for b in range(1, spec.num_links):
        s = spec.link_dof_start[b]
        rel = [
            rot.multiply(rot.conjugate(world[:, a]), world[:, m])
            for m, a in zip(spec.link_members[b], spec.link_anchors[b])
        ]
        if spec.link_kind[b] == "xyz":
            qpos[:, 7 + s : 7 + s + 3] = euler_xyz_from_quat(rel[0])
        else:
            qpos[:, 7 + s] = np.mean([_hinge_angle(r, spec.hinge_axis[b]) for r in rel], axis=0)
    return qpos


def qpos_to_joint_rot(spec: HumanoidSpec, qpos: np.ndarray) -> np.ndarray:
    """Humanoid coordinates (T, 7 + D) -> body-model local rotations (T, J, 4) xyzw: every member
    of a link gets the link's rotation, every other joint identity, joint 0 the root rotation."""
    qpos = np.asarray(qpos, dtype=np.float64)
    T = qpos.shape[0]
    joint_rot = rot.identity(T, spec.num_body_joints)
    joint_rot[:, spec.link_bone[0]] = rot.normalize(qpos[:, 3:7])
    for b in range(1, spec.num_links):
        s = 7 + spec.link_dof_start[b]
        if spec.link_kind[b] == "xyz":
            q = quat_from_euler_xyz(qpos[:, s : s + 3])
        else:
            q = rot.from_axis_angle(qpos[:, s : s + 1] * spec.hinge_axis[b])
        for m in spec.link_members[b]:
            joint_rot[:, m] = q
    return rot.normalize(joint_rot)


def qpos_to_body_track(spec: HumanoidSpec, qpos: np.ndarray, body: BodyModel) -> BodyTrack:
    """Humanoid coordinates (T, 7 + D) -> ``BodyTrack`` of the body model (shape ``spec.shape``),
    joint positions and hand keypoints by the body model's forward kinematics."""
    if body.name != spec.body_model:
        raise ValueError(f"spec is for body model {spec.body_model!r}, got {body.name!r}")
    qpos = np.asarray(qpos, dtype=np.float64)
    joint_rot = qpos_to_joint_rot(spec, qpos)
    posed = body.forward(spec.shape, qpos[:, :3], joint_rot)
    return BodyTrack(
        shape=spec.shape.astype(np.float32),
        root_pos=qpos[:, :3].astype(np.float32),
        root_quat=joint_rot[:, 0].astype(np.float32),
        joint_rot=joint_rot.astype(np.float32),
        joint_pos=posed.joints,
        hand_pos=posed.hand_pos,
    )
