"""The Anny body model (``anny`` on PyPI, CC0 / Apache-2.0) behind the ``BodyModel`` protocol.

Anny is a MakeHuman-based parametric human: 104 bones (fingers and toes included), 13,718
vertices, z-up, metres, float64, with 6 phenotype parameters (gender, age, muscle, weight, height,
proportions, each in [0, 1]) as its shape. This adapter maps our motion convention onto Anny's
``local-ref`` pose parameterisation:

* **Rest pose** = Anny's default pose, i.e. its forward pass with identity pose parameters (the
  MakeHuman A-pose, arms ~45 degrees down), with joint 0 at the origin. Our joint positions are
  Anny's posed bone heads.
* **Joint 0** is Anny's bone ``root``. Its head coincides with the heads of ``pelvis.L``,
  ``pelvis.R`` and ``spine05``: it is the pelvis centre, so ``root_pos`` is the world position of
  the pelvis and ``root_quat`` the world orientation of the pelvis (identity = upright, facing -y,
  the body's left along +x).
* **Joint frames are world-axis-aligned in the rest pose** (as in SMPL). ``joint_world_quat[c]`` is
  the rotation of joint c relative to its rest orientation, and
  ``joint_world_quat[c] = joint_world_quat[parent(c)] * joint_rot[c]``; a joint's world position is
  ``x_c = x_p + joint_world_quat[p] (rest_c - rest_p)``. These are exactly Anny's ``local-ref``
  kinematics (each delta is a rotation in world-aligned axes of the reference pose), so
  ``joint_rot`` are Anny ``local-ref`` pose parameters as they are, with ``root_pos`` as the
  root's translation. ``forward`` evaluates this chain itself (quaternions, one tree level at a
  time, much faster than Anny's matrix chain) and skins the mesh with Anny's skinning; the tests
  check it against ``anny.Anny.forward``.

Building the model the first time on a machine takes ~50 s (Anny caches its data); later
constructions take ~0.3-2 s. ``AnnyBody.load()`` returns one shared instance per process.
"""

from __future__ import annotations

import functools
from collections import OrderedDict

import numpy as np
import torch

from hahoi_batch.bodies.base import FIT_LANDMARKS, FitRig, PosedBody, RestBody
from hahoi_batch.geometry import rotations as rot

CONTACT_PARTS = (
    "left_hand",
    "right_hand",
    "left_forearm",
    "right_forearm",
    "left_upper_arm",
    "right_upper_arm",
    "torso",
    "pelvis",
    "left_thigh",
    "right_thigh",
    "left_shin",
    "right_shin",
    "left_foot",
    "right_foot",
    "head",
)
"""Body-part names of the per-frame contact flags, in column order."""

SKIN_TOP_K = 4
"""Skinning influences kept per vertex in ``RestBody`` (weights renormalised)."""

_SHAPE_CACHE_SIZE = 8

# FIT_LANDMARKS (MediaPipe names) -> Anny's COCO-WholeBody keypoint regressor labels.
_LANDMARK_TO_COCO = {name: name for name in FIT_LANDMARKS} | {
    "left_foot_index": "left_big_toe", "right_foot_index": "right_big_toe"}

# Bones a fit holds at rest: twist segments (their parents' rotations already express the twist),
# face, eyes and toes, which no detector here constrains.
_FROZEN_PREFIXES = ("upperarm02", "lowerarm02", "upperleg02", "lowerleg02", "eye", "jaw", "tongue",
                    "toe", "special", "oris", "levator", "orbicularis", "temporalis", "risorius")

# Anny finger chains, MediaPipe finger order: thumb, index, middle, ring, pinky. Each chain is the
# three phalanx bones; MediaPipe points 1-3 (or 5-7, ...) are their heads, point 4 (8, ...) the tip.
_FINGERS = ("finger1", "finger2", "finger3", "finger4", "finger5")


def _part_of_bone(label: str) -> str | None:
    """Contact part of an Anny bone label (``upperarm01.L`` -> ``left_upper_arm``)."""
    base, _, side_code = label.partition(".")
    side = {"L": "left", "R": "right"}.get(side_code, "")
    if base == "wrist" or base.startswith(("finger", "metacarpal")):
        return f"{side}_hand"
    if base.startswith("lowerarm"):
        return f"{side}_forearm"
    if base.startswith("upperarm") or base == "shoulder01":
        return f"{side}_upper_arm"
    if base.startswith("upperleg"):
        return f"{side}_thigh"
    if base.startswith("lowerleg"):
        return f"{side}_shin"
    if base == "foot" or base.startswith("toe"):
        return f"{side}_foot"
    if base in ("root", "pelvis", "spine05"):
        return "pelvis"
    if base.startswith("spine") or base == "clavicle":
        return "torso"
    if base.startswith("neck") or base in ("head", "eye"):
        return "head"
    return None


class AnnyBody:
    """Anny behind the ``BodyModel`` protocol (see the module docstring for the conventions).

    Shapes are the phenotype vectors (P,) = (6,) in ``shape_labels`` order, values in [0, 1].
    """

    name = "anny"

    def __init__(self, model=None):
        """Wrap an ``anny.Anny`` model (default: ``anny.Anny()``, float64, ``local-ref`` poses).

        Prefer ``AnnyBody.load()``, which builds the model once per process.
        """
        if model is None:
            import anny

            model = anny.Anny()
        if model.pose_parameterization != "local-ref":
            raise ValueError(
                f"AnnyBody needs an Anny model with pose_parameterization='local-ref', "
                f"got {model.pose_parameterization!r}"
            )
        self.model = model.eval()
        self.joint_names: tuple[str, ...] = tuple(model.bone_labels)
        self.parents: tuple[int, ...] = tuple(int(p) for p in model.bone_parents)
        self.shape_labels: tuple[str, ...] = tuple(model.phenotype_labels)
        self.contact_parts: tuple[str, ...] = CONTACT_PARTS
        self.faces: np.ndarray = model.faces.detach().cpu().numpy().astype(np.int32)
        if any(p >= j for j, p in enumerate(self.parents[1:], start=1)) or self.parents[0] != -1:
            raise ValueError("Anny bones are expected in topological order (parents[j] < j)")

        n = len(self.joint_names)
        ref = model.reference_bone_orientations
        self._ref = ref if ref is not None else torch.eye(3, dtype=model.dtype).expand(n, 3, 3)
        depth = np.zeros(n, dtype=np.int64)
        for j in range(1, n):
            depth[j] = depth[self.parents[j]] + 1
        parents = np.asarray(self.parents)
        self._levels = [
            (np.flatnonzero(depth == d), parents[depth == d])
            for d in range(1, int(depth.max()) + 1)
        ]

        skin_w = model.vertex_bone_weights.detach().cpu().numpy()
        skin_i = model.vertex_bone_indices.detach().cpu().numpy()
        order = np.argsort(-skin_w, axis=1, kind="stable")[:, :SKIN_TOP_K]
        top_w = np.take_along_axis(skin_w, order, axis=1)
        self._skin_indices = np.take_along_axis(skin_i, order, axis=1).astype(np.int32)
        self._skin_weights = (top_w / top_w.sum(axis=1, keepdims=True)).astype(np.float32)
        dominant_bone = self._skin_indices[:, 0]

        bone_part = np.array(
            [
                CONTACT_PARTS.index(p) if (p := _part_of_bone(lbl)) else -1
                for lbl in self.joint_names
            ]
        )
        self._part_of_joint = bone_part.astype(np.int64)
        self._part_of_vertex = bone_part[dominant_bone].astype(np.int64)

        # MediaPipe hand layout: the joint of each of the 21 points per side (wrist, then per finger
        # the three phalanx heads; a fingertip slot holds its last phalanx and is replaced by the
        # tip vertex: the vertex skinned mostly to that phalanx that lies farthest along it).
        self._rest_cache: OrderedDict[tuple, dict] = OrderedDict()
        rest0 = self._rest_cache_entry(self.default_shape())
        self._hand_joint = np.zeros((2, 21), dtype=np.int64)
        self._tip_vertex = np.zeros((2, 5), dtype=np.int64)
        for s, side in enumerate(("L", "R")):
            self._hand_joint[s, 0] = self.joint_names.index(f"wrist.{side}")
            for f, finger in enumerate(_FINGERS):
                chain = [self.joint_names.index(f"{finger}-{k}.{side}") for k in (1, 2, 3)]
                self._hand_joint[s, 1 + 4 * f : 4 + 4 * f] = chain
                self._hand_joint[s, 4 + 4 * f] = chain[2]
                direction = rest0["joints"][chain[2]] - rest0["joints"][chain[1]]
                candidates = np.flatnonzero(dominant_bone == chain[2])
                along = (rest0["vertices"][candidates] - rest0["joints"][chain[2]]) @ direction
                self._tip_vertex[s, f] = candidates[np.argmax(along)]

    # --- construction ------------------------------------------------------------------------

    @classmethod
    def load(cls) -> "AnnyBody":
        """The process-wide shared instance (built on first use)."""
        return _shared_body()

    # --- BodyModel protocol ------------------------------------------------------------------

    def default_shape(self) -> np.ndarray:
        """(P,) phenotype of an average young adult: androgynous (gender 0.5), age 2/3 (Anny's
        'young' anchor), average muscle/weight/proportions, height 0.4 (~1.73 m tall)."""
        values = {"gender": 0.5, "age": 2.0 / 3.0, "height": 0.4}
        return np.array([values.get(label, 0.5) for label in self.shape_labels], dtype=np.float32)

    def rest(self, shape: np.ndarray) -> RestBody:
        """Rest-pose body (Anny's default pose, joint 0 at the origin) for one shape (P,).

        The skinning data are Anny's ``SKIN_TOP_K`` strongest influences per vertex (weights
        renormalised). Linear blend skinning of these rest vertices with the posed joint frames
        (``v = sum_k w_k (G_k (v_rest - rest_k) + x_k)``) reproduces ``forward``'s vertices, which
        use all of Anny's influences and its own rest frames, to a few millimetres (median 0,
        99th percentile ~5 mm on random poses).
        """
        entry = self._rest_cache_entry(shape)
        return RestBody(
            joints=entry["joints"].astype(np.float32),
            vertices=entry["vertices"].astype(np.float32),
            skin_indices=self._skin_indices.copy(),
            skin_weights=self._skin_weights.copy(),
        )

    def forward(
        self,
        shape: np.ndarray,
        root_pos: np.ndarray,
        joint_rot: np.ndarray,
        with_vertices: bool = False,
    ) -> PosedBody:
        """Pose the body over T frames.

        shape: (P,) phenotype; root_pos: (T, 3) world position of joint 0 [m];
        joint_rot: (T, J, 4) xyzw local rotations relative to the parent and the rest pose, entry 0
        the root's world rotation. Returns float32 joints (T, J, 3), joint_world_quat (T, J, 4),
        vertices (T, V, 3) when ``with_vertices``, and hand_pos (T, 2, 21, 3) [m].
        """
        root_pos = np.asarray(root_pos, dtype=np.float64)
        joint_rot = np.asarray(joint_rot, dtype=np.float64)
        n = len(self.joint_names)
        if joint_rot.ndim != 3 or joint_rot.shape[1:] != (n, 4):
            raise ValueError(f"joint_rot must be (T, {n}, 4), got {joint_rot.shape}")
        T = joint_rot.shape[0]
        if root_pos.shape != (T, 3):
            raise ValueError(f"root_pos must be ({T}, 3), got {root_pos.shape}")
        entry = self._rest_cache_entry(shape)
        q = rot.normalize(joint_rot)

        # Forward kinematics, one depth level of the tree at a time:
        # G_c = G_p q_c (world rotation relative to rest), x_c = x_p + G_p (rest_c - rest_p).
        world_q = np.empty_like(q)
        joints = np.empty((T, n, 3))
        world_q[:, 0] = q[:, 0]
        joints[:, 0] = root_pos
        for bones, parents in self._levels:
            world_q[:, bones] = rot.multiply(world_q[:, parents], q[:, bones])
            joints[:, bones] = joints[:, parents] + rot.rotate(
                world_q[:, parents], entry["offsets"][bones]
            )

        # Skinning transforms T_c = W_c P_c^-1 of Anny's own rest frames P_c = [R_c | h_c]: the
        # posed bone frame is W_c = [G_c U_c | x_c] (U_c: Anny's reference orientation), so
        # T_c = [G_c B_c | x_c - G_c B_c h_c] with B_c = U_c R_c^T.
        with torch.no_grad():
            dtype = self.model.dtype
            linear = torch.as_tensor(rot.to_matrix(world_q), dtype=dtype) @ entry["ref_from_rest"]
            transforms = torch.zeros((T, n, 4, 4), dtype=dtype)
            transforms[..., :3, :3] = linear
            transforms[..., :3, 3] = (
                torch.as_tensor(joints, dtype=dtype)
                - (linear @ entry["anny_heads"][..., None])[..., 0]
            )
            transforms[..., 3, 3] = 1.0
            vertices = None
            if with_vertices:
                vertices = self.model.get_skinned_vertices(
                    entry["anny_rest_vertices"].expand(T, -1, -1), transforms
                ).numpy()
            tips = self._fingertips(entry, transforms)

        hand = joints[:, self._hand_joint]  # (T, 2, 21, 3); fingertips replaced below
        hand[:, :, 4::4] = tips
        return PosedBody(
            joints=joints.astype(np.float32),
            joint_world_quat=rot.normalize(world_q).astype(np.float32),
            vertices=None if vertices is None else vertices.astype(np.float32),
            hand_pos=hand.astype(np.float32),
        )

    def part_of_vertex(self) -> np.ndarray:
        """(V,) index into ``contact_parts`` of each vertex, from its dominant skinning bone."""
        return self._part_of_vertex.copy()

    def part_of_joint(self) -> np.ndarray:
        """(J,) index into ``contact_parts`` of each joint (bone)."""
        return self._part_of_joint.copy()

    def fit_rig(self) -> FitRig:
        """Landmarks from Anny's COCO-WholeBody keypoint regressor (each carried by the bone that
        dominates the skinning of its vertices), hands as in ``forward``, phenotype in [0, 1]."""
        from anny.keypoints import KeypointsRegressor

        names = self.joint_names
        reg = KeypointsRegressor.coco(self.model)
        coco = reg.regression_weights.detach().cpu().numpy()
        weights = coco[[reg.labels.index(_LANDMARK_TO_COCO[n]) for n in FIT_LANDMARKS]]  # (21, V)
        skin_i = self.model.vertex_bone_indices.detach().cpu().numpy()
        skin_w = self.model.vertex_bone_weights.detach().cpu().numpy()
        influence = np.zeros((coco.shape[1], len(names)))
        np.add.at(influence, (np.arange(coco.shape[1])[:, None].repeat(skin_i.shape[1], 1), skin_i), skin_w)
        pair = lambda fmt: np.array([names.index(fmt.format(s)) for s in "LR"])  # noqa: E731

        def rest_points(shape):
            entry = self._rest_cache_entry(shape)
            return entry["joints"], entry["vertices"]

        P = len(self.shape_labels)
        return FitRig(
            rest_points=rest_points,
            landmark_weights=weights,
            landmark_bones=np.argmax(weights @ influence, axis=1),
            hand_joints=self._hand_joint.copy(),
            tip_vertices=self._tip_vertex.copy(),
            thighs=pair("upperleg01.{}"), shins=pair("lowerleg01.{}"),
            upper_arms=pair("upperarm01.{}"), forearms=pair("lowerarm01.{}"),
            fingers=np.array([j for j, n in enumerate(names) if n.startswith(("finger", "metacarpal"))]),
            frozen=np.array([j for j, n in enumerate(names) if n.startswith(_FROZEN_PREFIXES)]),
            shape_low=np.zeros(P), shape_high=np.ones(P), shape_step=0.02,
        )

    # --- helpers -----------------------------------------------------------------------------

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` (an Anny bone label, e.g. ``"wrist.L"``)."""
        return self.joint_names.index(name)

    def _fingertips(self, entry, transforms: torch.Tensor) -> np.ndarray:
        """(T, 2, 5, 3) fingertip positions: the tip vertex moved rigidly with its phalanx."""
        bones = torch.as_tensor(self._hand_joint[:, 4::4])  # (2, 5) last phalanx per finger
        points = entry["anny_rest_vertices"][0, torch.as_tensor(self._tip_vertex)]  # (2, 5, 3)
        m = transforms[:, bones]  # (T, 2, 5, 4, 4)
        return (torch.einsum("tsfij,sfj->tsfi", m[..., :3, :3], points) + m[..., :3, 3]).numpy()

    def _rest_cache_entry(self, shape: np.ndarray) -> dict:
        """Rest quantities of one shape, cached (a few shapes per process are kept)."""
        shape = np.asarray(shape, dtype=np.float64).reshape(-1)
        if shape.shape[0] != len(self.shape_labels):
            raise ValueError(f"shape must be ({len(self.shape_labels)},), got {shape.shape}")
        key = tuple(np.round(shape, 9).tolist())
        cache = self._rest_cache
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        model = self.model
        with torch.no_grad():
            phenotype = torch.as_tensor(shape, dtype=model.dtype)[None]
            out = model(pose_parameters=None, phenotype_kwargs=phenotype)
            root = out["bone_poses"][0, 0, :3, 3]
            joints = (out["bone_poses"][0, :, :3, 3] - root).numpy()  # (J, 3) our rest joints
            parents = np.asarray(self.parents)
            offsets = joints - joints[np.maximum(parents, 0)]
            offsets[0] = 0.0
            rest_poses = out["rest_bone_poses"][0]  # (J, 4, 4) Anny's own rest frames P_c
            entry = {
                "joints": joints,
                "offsets": offsets,  # (J, 3) rest offset of each joint from its parent
                "vertices": (out["vertices"][0] - root).numpy(),  # (V, 3) our rest vertices
                "anny_rest_vertices": out["rest_vertices"],  # (1, V, 3) Anny's skinning input
                "anny_heads": rest_poses[:, :3, 3].contiguous(),  # (J, 3) h_c
                "ref_from_rest": (
                    self._ref @ rest_poses[:, :3, :3].transpose(-1, -2)
                ).contiguous(),  # B_c
            }
        cache[key] = entry
        while len(cache) > _SHAPE_CACHE_SIZE:
            cache.popitem(last=False)
        return entry


@functools.lru_cache(maxsize=1)
def _shared_body() -> AnnyBody:
    return AnnyBody()
