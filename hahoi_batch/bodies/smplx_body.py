"""SMPL-X and SMPL-H (the ``smplx`` package's LBS) behind the ``BodyModel`` protocol.

Model files are the official ``.npz`` releases (``SMPLX_NEUTRAL.npz``, ``SMPLH_MALE.npz``, ...),
read with ``allow_pickle=False`` (only numeric arrays); ``.pkl`` files are refused: the project
never unpickles, convert them to ``.npz``. The conventions are ``AnnyBody``'s:

* **Body frame** z-up, metres. SMPL files are y-up, facing +z, the body's left along +x; we apply
  the fixed change of axes ``C`` (x -> x, y -> z, z -> -y: +90 degrees about x), so the identity
  root is upright, faces -y, with the body's left along +x. Rest quantities are ``C`` applied to
  SMPL's; a local rotation is ``L_ours = C L_smpl C^T``, the root too (SMPL's ``global_orient`` is
  ``C^T q0 C``), and world points are ``C (p_smpl - J_0) + root_pos``.
* **Rest pose** = the shaped template (SMPL's T-pose) with joint 0 (pelvis) at the origin:
  ``root_pos`` is the world position of the pelvis joint.
* **Joint frames are world-axis-aligned in rest**: ``joint_world_quat[c] = joint_world_quat[p] *
  joint_rot[c]`` and ``x_c = x_p + joint_world_quat[p] (rest_c - rest_p)``, which is exactly SMPL's
  rigid chain. ``forward`` runs ``smplx.lbs.lbs`` (pose-corrective blend shapes included).
* **Shape** = the first ``num_betas`` betas (P,); SMPL-X expressions are held at 0.
* A joint's bone is the segment from it to its child (SMPL skinning): vertices skinned mostly to
  ``left_knee`` are the shin; contact parts follow the dominant skinning joint.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from smplx.joint_names import JOINT_NAMES, SMPLH_JOINT_NAMES
from smplx.lbs import batch_rigid_transform, lbs
from smplx.vertex_ids import vertex_ids as VERTEX_IDS

from hahoi_batch.bodies.anny import CONTACT_PARTS, SKIN_TOP_K
from hahoi_batch.bodies.base import FIT_LANDMARKS, FitRig, PosedBody, RestBody
from hahoi_batch.geometry import rotations as rot

C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""SMPL axes (y-up, facing +z) -> body frame (z-up, facing -y)."""

KINDS = {"smplx": tuple(JOINT_NAMES[:55]), "smplh": tuple(SMPLH_JOINT_NAMES[:52])}
_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")
_FINGERS = ("thumb", "index", "middle", "ring", "pinky")  # MediaPipe order
_LANDMARK_VERTEX = {  # FIT_LANDMARKS carried by a vertex: smplx.vertex_ids key
    "nose": "nose", "left_eye": "leye", "right_eye": "reye", "left_ear": "lear",
    "right_ear": "rear", "left_heel": "LHeel", "right_heel": "RHeel",
    "left_foot_index": "LBigToe", "right_foot_index": "RBigToe",
}
_LIMB_PART = {"hip": "thigh", "knee": "shin", "ankle": "foot", "foot": "foot",
              "shoulder": "upper_arm", "elbow": "forearm", "wrist": "hand"}
_SHAPE_CACHE_SIZE = 8


def _part_of_joint_name(name: str) -> str | None:
    """Contact part of the bone of an SMPL joint (``left_knee`` -> ``left_shin``)."""
    if name == "pelvis":
        return "pelvis"
    if name.startswith("spine") or name.endswith("_collar"):
        return "torso"
    if name in ("neck", "head", "jaw") or "_eye" in name:
        return "head"
    side, _, base = name.partition("_")
    if base in _LIMB_PART:
        return f"{side}_{_LIMB_PART[base]}"
    if base.rstrip("123") in _FINGERS:
        return f"{side}_hand"
    return None


def _candidates(model_dir: Path, kind: str, gender: str) -> list[Path]:
    if model_dir.suffix in (".npz", ".pkl"):
        return [model_dir]
    stem = f"{kind.upper()}_{gender.upper()}.npz"
    paths = [model_dir / stem, model_dir / kind / stem]
    if kind == "smplh":  # AMASS layout: smplh/<gender>/model.npz
        paths += [model_dir / gender.lower() / "model.npz",
                  model_dir / "smplh" / gender.lower() / "model.npz"]
    return paths


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The numeric model arrays of an ``.npz`` (never unpickles)."""
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    with data:
        arrays = {}
        for key in _KEYS:
            if key not in data.files:
                raise ValueError(f"{path}: missing key {key!r} (has {', '.join(data.files)})")
            try:
                arrays[key] = data[key]
            except ValueError as exc:  # object (pickled) arrays, e.g. a scipy sparse regressor
                raise ValueError(f"{path}: key {key!r} is not a numeric array ({exc})") from exc
            if not np.issubdtype(arrays[key].dtype, np.number):
                raise ValueError(f"{path}: key {key!r} has dtype {arrays[key].dtype}")
    return arrays


class SmplxBody:
    """SMPL-X / SMPL-H behind the ``BodyModel`` protocol (conventions: module docstring).

    Shapes are betas (P,) = (``num_betas``,); poses are xyzw local rotations of all J joints
    (SMPL-X 55: body, jaw, eyes, hands; SMPL-H 52: body, hands).
    """

    def __init__(self, arrays: dict, kind: str = "smplx", num_betas: int = 10,
                 dtype: torch.dtype = torch.float32, source: str = "<arrays>"):
        """Build from the model arrays (``_KEYS``); prefer ``SmplxBody.load``."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {sorted(KINDS)}, got {kind!r}")
        a = {k: np.asarray(arrays[k]) for k in _KEYS}
        names = KINDS[kind]
        V, J = a["v_template"].shape[0], a["kintree_table"].shape[-1]
        shapes = {"v_template": (V, 3), "kintree_table": (2, J), "weights": (V, J),
                  "J_regressor": (J, V), "posedirs": (V, 3, (J - 1) * 9)}
        for key, want in shapes.items():
            if a[key].shape != want:
                raise ValueError(f"{source}: {key} has shape {a[key].shape}, expected {want}")
        S = a["shapedirs"].shape[-1]
        if a["shapedirs"].shape[:2] != (V, 3) or a["f"].ndim != 2 or a["f"].shape[1] != 3:
            raise ValueError(f"{source}: shapedirs {a['shapedirs'].shape} / f {a['f'].shape} "
                             f"do not fit {V} vertices")
        if J != len(names):
            raise ValueError(f"{source}: {J} joints, but a {kind} model has {len(names)}")
        faces = a["f"].astype(np.int64)
        if faces.min() < 0 or faces.max() >= V:
            raise ValueError(f"{source}: face indices outside 0..{V - 1}")
        vid = VERTEX_IDS[kind]
        if max(vid.values()) >= V:
            raise ValueError(f"{source}: {V} vertices, too few for smplx's {kind} vertex ids")
        parents = a["kintree_table"][0].astype(np.int64)
        parents[0] = -1
        if any(not 0 <= p < j for j, p in enumerate(parents[1:], start=1)):
            raise ValueError(f"{source}: kintree_table is not in topological order")
        # SMPL-X: 300 shape + 100 expression columns (v1.1) or 10 + 10 (v1.0); SMPL-H: all shape
        n_shape = (300 if S >= 400 else 10 if S >= 20 else S) if kind == "smplx" else S
        P = min(int(num_betas), n_shape)
        if P < 1:
            raise ValueError(f"{source}: no shape columns (num_betas={num_betas}, S={S})")

        self.name, self.kind, self.dtype, self.source = kind, kind, dtype, source
        self.joint_names: tuple[str, ...] = names
        self.parents: tuple[int, ...] = tuple(int(p) for p in parents)
        self.shape_labels: tuple[str, ...] = tuple(f"beta{i}" for i in range(P))
        self.contact_parts: tuple[str, ...] = CONTACT_PARTS
        self.faces: np.ndarray = faces.astype(np.int32)
        self._v_template = a["v_template"].astype(np.float64)
        self._shapedirs = a["shapedirs"][:, :, :P].astype(np.float64)
        self._J_regressor = a["J_regressor"].astype(np.float64)
        weights = a["weights"].astype(np.float64)
        t = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)  # noqa: E731
        self._t = {
            "v_template": t(self._v_template), "shapedirs": t(self._shapedirs),
            "posedirs": t(a["posedirs"].reshape(-1, (J - 1) * 9).T),
            "J_regressor": t(self._J_regressor), "weights": t(weights),
            "parents": torch.as_tensor(parents),
        }

        depth = np.zeros(J, dtype=np.int64)
        for j in range(1, J):
            depth[j] = depth[parents[j]] + 1
        self._levels = [(np.flatnonzero(depth == d), parents[depth == d])
                        for d in range(1, int(depth.max()) + 1)]
        order = np.argsort(-weights, axis=1, kind="stable")[:, :SKIN_TOP_K]
        top_w = np.take_along_axis(weights, order, axis=1)
        self._skin_indices = order.astype(np.int32)
        self._skin_weights = (top_w / top_w.sum(axis=1, keepdims=True)).astype(np.float32)
        self._dominant = np.argmax(weights, axis=1)
        part = np.array([CONTACT_PARTS.index(p) if (p := _part_of_joint_name(n)) else -1
                         for n in names], dtype=np.int64)
        self._part_of_joint, self._part_of_vertex = part, part[self._dominant]

        # MediaPipe hands: wrist, then per finger the three joints; tip slots hold the tip vertex
        self._hand_joint = np.zeros((2, 21), dtype=np.int64)
        self._tip_vertex = np.zeros((2, 5), dtype=np.int64)
        for s, side in enumerate(("left", "right")):
            self._hand_joint[s, 0] = names.index(f"{side}_wrist")
            for f, finger in enumerate(_FINGERS):
                chain = [names.index(f"{side}_{finger}{k}") for k in (1, 2, 3)]
                self._hand_joint[s, 1 + 4 * f: 5 + 4 * f] = chain + chain[2:]
                self._tip_vertex[s, f] = vid[f"{side[0]}{finger}"]
        tips = self._tip_vertex.reshape(-1)
        self._t["tip_posedirs"] = self._t["posedirs"].view(-1, V, 3)[:, tips].reshape(-1, 30)
        self._t["tip_weights"] = self._t["weights"][tips]
        self._rest_cache: OrderedDict[tuple, dict] = OrderedDict()

    @classmethod
    def load(cls, model_dir, kind: str = "smplx", gender: str = "neutral", num_betas: int = 10,
             dtype: torch.dtype = torch.float32) -> "SmplxBody":
        """Load ``<model_dir>/[<kind>/]SMPLX_<GENDER>.npz`` (``SMPLH_<GENDER>.npz`` for smplh;
        also AMASS's ``smplh/<gender>/model.npz``), or ``model_dir`` itself if it is a file."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {sorted(KINDS)}, got {kind!r}")
        tried = _candidates(Path(model_dir), kind, gender)
        for path in tried + [p.with_suffix(".pkl") for p in tried]:
            if path.is_file() and path.suffix == ".pkl":
                raise ValueError(f"{path}: .pkl body models are not read (unpickling can run "
                                 f"code); convert it to .npz (numeric arrays only)")
            if path.is_file():
                return cls(_read_npz(path), kind, num_betas, dtype, source=str(path))
        raise FileNotFoundError(f"no {kind} model ({gender}) found; tried: "
                                + ", ".join(str(p) for p in tried))

    # --- BodyModel protocol ------------------------------------------------------------------

    def default_shape(self) -> np.ndarray:
        """(P,) zero betas: the model's mean shape."""
        return np.zeros(len(self.shape_labels), dtype=np.float32)

    def rest(self, shape: np.ndarray) -> RestBody:
        """Rest (T-pose) body, joint 0 at the origin, float32, with the ``SKIN_TOP_K`` strongest
        skinning influences per vertex (renormalised; LBS of these rest vertices reproduces
        ``forward`` up to the pose-corrective blend shapes and the dropped influences)."""
        entry = self._entry(shape)
        return RestBody(joints=entry["joints"].astype(np.float32),
                        vertices=entry["vertices"].astype(np.float32),
                        skin_indices=self._skin_indices.copy(),
                        skin_weights=self._skin_weights.copy())

    def forward(self, shape: np.ndarray, root_pos: np.ndarray, joint_rot: np.ndarray,
                with_vertices: bool = False) -> PosedBody:
        """Pose the body over T frames: shape (P,), root_pos (T, 3) pelvis position [m],
        joint_rot (T, J, 4) xyzw local rotations (entry 0 the root's world rotation). Returns
        float32 joints (T, J, 3), joint_world_quat (T, J, 4), vertices (T, V, 3) when asked and
        hand_pos (T, 2, 21, 3) [m] (fingertips: the posed ``vertex_ids`` tip vertices)."""
        root_pos = np.asarray(root_pos, dtype=np.float64)
        joint_rot = np.asarray(joint_rot, dtype=np.float64)
        J = len(self.joint_names)
        if joint_rot.ndim != 3 or joint_rot.shape[1:] != (J, 4):
            raise ValueError(f"joint_rot must be (T, {J}, 4), got {joint_rot.shape}")
        T = joint_rot.shape[0]
        if root_pos.shape != (T, 3):
            raise ValueError(f"root_pos must be ({T}, 3), got {root_pos.shape}")
        entry, m = self._entry(shape), self._t
        q = rot.normalize(joint_rot)
        world_q = q.copy()
        for level, parents in self._levels:
            world_q[:, level] = rot.multiply(world_q[:, parents], q[:, level])
        smpl_rot = C.T @ rot.to_matrix(q) @ C  # (T, J, 3, 3) SMPL local rotations

        chunk = 64 if with_vertices else 1024
        posed_j, posed_v, tips = [], [], []
        with torch.no_grad():
            for start in range(0, T, chunk):
                rm = torch.as_tensor(smpl_rot[start: start + chunk], dtype=self.dtype)
                B = rm.shape[0]
                if with_vertices:
                    v, j = lbs(entry["betas"].expand(B, -1), rm, m["v_template"], m["shapedirs"],
                               m["posedirs"], m["J_regressor"], m["parents"], m["weights"],
                               pose2rot=False)
                    posed_v.append(v.numpy())
                    tips.append(v[:, self._tip_vertex.reshape(-1)].numpy())
                else:  # the rigid chain and the 10 tip vertices only, as ``lbs`` computes them
                    j, A = batch_rigid_transform(rm, entry["J"].expand(B, -1, -1), m["parents"],
                                                 dtype=self.dtype)
                    feature = (rm[:, 1:] - torch.eye(3, dtype=self.dtype)).reshape(B, -1)
                    vt = entry["v_tips"] + (feature @ m["tip_posedirs"]).view(B, -1, 3)
                    M = (m["tip_weights"] @ A.reshape(B, J, 16)).view(B, -1, 4, 4)
                    tips.append(((M[..., :3, :3] @ vt[..., None])[..., 0]
                                 + M[..., :3, 3]).numpy())
                posed_j.append(j.numpy())

        def world(points):  # (T, N, 3) SMPL -> (T, N, 3) body frame, float32
            return ((points - entry["j0"]) @ C.T + root_pos[:, None]).astype(np.float32)

        joints = world(np.concatenate(posed_j))
        hand = joints[:, self._hand_joint]  # (T, 2, 21, 3); fingertip slots replaced
        hand[:, :, 4::4] = world(np.concatenate(tips)).reshape(T, 2, 5, 3)
        return PosedBody(joints=joints,
                         joint_world_quat=rot.normalize(world_q).astype(np.float32),
                         vertices=world(np.concatenate(posed_v)) if with_vertices else None,
                         hand_pos=hand)

    def part_of_vertex(self) -> np.ndarray:
        """(V,) index into ``contact_parts`` of each vertex, from its dominant skinning joint."""
        return self._part_of_vertex.copy()

    def part_of_joint(self) -> np.ndarray:
        """(J,) index into ``contact_parts`` of each joint's bone."""
        return self._part_of_joint.copy()

    def fit_rig(self) -> FitRig:
        """Landmarks: joints through their ``J_regressor`` rows, face and foot points through the
        ``smplx.vertex_ids`` vertices; jaw and eyes frozen; betas bounded to [-5, 5]."""
        idx, vid = self.joint_names.index, VERTEX_IDS[self.kind]
        V, P = self._v_template.shape[0], len(self.shape_labels)
        weights, bones = np.zeros((len(FIT_LANDMARKS), V)), np.zeros(len(FIT_LANDMARKS), int)
        for i, name in enumerate(FIT_LANDMARKS):
            if name in _LANDMARK_VERTEX:
                v = vid[_LANDMARK_VERTEX[name]]
                weights[i, v], bones[i] = 1.0, self._dominant[v]
            else:
                row = self._J_regressor[idx(name)]
                weights[i], bones[i] = row / row.sum(), idx(name)
        pair = lambda b: np.array([idx(f"left_{b}"), idx(f"right_{b}")])  # noqa: E731
        fingers = [j for j, n in enumerate(self.joint_names) if n.partition("_")[2].rstrip("123")
                   in _FINGERS]
        frozen = [j for j, n in enumerate(self.joint_names) if n == "jaw" or "_eye" in n]

        def rest_points(shape):
            entry = self._entry(shape)
            return entry["joints"].copy(), entry["vertices"].copy()

        return FitRig(rest_points=rest_points, landmark_weights=weights, landmark_bones=bones,
                      hand_joints=self._hand_joint.copy(), tip_vertices=self._tip_vertex.copy(),
                      thighs=pair("hip"), shins=pair("knee"), upper_arms=pair("shoulder"),
                      forearms=pair("elbow"), fingers=np.array(fingers, dtype=np.int64),
                      frozen=np.array(frozen, dtype=np.int64), shape_low=np.full(P, -5.0),
                      shape_high=np.full(P, 5.0), shape_step=0.5)

    def from_smpl_params(self, betas: np.ndarray, global_orient: np.ndarray, transl: np.ndarray,
                         poses: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """SMPL-convention parameters (``smplx``'s forward arguments) -> ``(shape (P,), root_pos
        (T, 3), joint_rot (T, J, 4))`` of this body, in the parameters' world with its axes
        relabelled by ``C`` (a y-up world becomes z-up): ``x = C (g (v - J_0) + J_0 + transl)``.

        betas: (B,) padded with zeros or cut to P; global_orient: (T, 3) axis-angle [rad];
        transl: (T, 3) [m]; poses: joint name -> (T, 3) axis-angle local rotation (joints not
        named stay at rest)."""
        P, J = len(self.shape_labels), len(self.joint_names)
        betas = np.asarray(betas, np.float64).reshape(-1)
        shape = np.zeros(P)
        shape[: min(P, len(betas))] = betas[:P]
        global_orient = np.asarray(global_orient, np.float64)
        T = len(global_orient)
        aa = np.zeros((T, J, 3))
        aa[:, 0] = global_orient
        for name, value in poses.items():
            aa[:, self.joint_index(name)] = value
        local = C @ rot.to_matrix(rot.from_axis_angle(aa)) @ C.T
        root = (self._entry(shape)["j0"] + np.asarray(transl, np.float64)) @ C.T
        return shape.astype(np.float32), root, rot.from_matrix(local)

    def smpl_pelvis(self, shape: np.ndarray) -> np.ndarray:
        """(3,) rest pelvis joint J_0 of ``shape`` in the model file's own (SMPL) coordinates [m]."""
        return self._entry(shape)["j0"].copy()

    # --- helpers -----------------------------------------------------------------------------

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` (an ``smplx.joint_names`` name)."""
        return self.joint_names.index(name)

    def _entry(self, shape: np.ndarray) -> dict:
        """Rest quantities of one shape (float64 numpy; torch in ``self.dtype``), cached."""
        betas = np.asarray(shape, dtype=np.float64).reshape(-1)
        if betas.shape[0] != len(self.shape_labels):
            raise ValueError(f"shape must be ({len(self.shape_labels)},), got {betas.shape}")
        key = tuple(np.round(betas, 9).tolist())
        if key in self._rest_cache:
            self._rest_cache.move_to_end(key)
            return self._rest_cache[key]
        v = self._v_template + self._shapedirs @ betas  # (V, 3) SMPL frame
        joints = self._J_regressor @ v
        entry = {
            "j0": joints[0], "joints": (joints - joints[0]) @ C.T,
            "vertices": (v - joints[0]) @ C.T,
            "betas": torch.as_tensor(betas, dtype=self.dtype)[None],
            "J": torch.as_tensor(joints, dtype=self.dtype)[None],
            "v_tips": torch.as_tensor(v[self._tip_vertex.reshape(-1)], dtype=self.dtype),
        }
        self._rest_cache[key] = entry
        while len(self._rest_cache) > _SHAPE_CACHE_SIZE:
            self._rest_cache.popitem(last=False)
        return entry
