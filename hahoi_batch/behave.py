"""Reader for the BEHAVE dataset's 30 fps parameters (``behave-30fps-params-v1``).

BEHAVE (Bhatnagar et al., CVPR'22) records people handling 20 objects with 4 Kinects; its 30 fps
release stores, per sequence, SMPL-H fits and 6-DoF object fits. This module reads them into plain
arrays (``BehaveSequence``), poses the object template, and poses SMPL-H when the user has the
SMPL-H model files (``.npz``, read without pickle; nothing is ever downloaded).

Layout read (sequence names like ``Date03_Sub03_boxlong`` = date, subject, object[, action])::

    <root>/sequences/<seq>/smpl_fit_all.npz    poses (T, 156) SMPL-H axis-angle [rad],
                                               betas (T, 10), trans (T, 3) [m], frame_times (T,)
    <root>/sequences/<seq>/object_fit_all.npz  angles (T, 3) axis-angle [rad], trans (T, 3) [m],
                                               frame_times (T,)
    <root>/sequences/<seq>/info.json           optional: {"gender": ..., "cat": <object>, ...}
    <root>/objects/<name>/<name>_f1000.ply     simplified template used for the fits

``<root>/<seq>/`` (the unpacked ``behave-30fps-params-v1`` folder itself) is accepted too, with
the templates under ``objects_dir``. Test split: sequences of ``Date03`` (``TEST_DATE``).

What was read to pin this down (xiexh20/behave-dataset and xiexh20/VisTracker on GitHub):

* ``README.md`` of behave-dataset: object parameters "transform the *centered* canonical
  templates to the Kinect camera coordinate"; templates ``objects/<name>/<name>_fxxx.ply``;
  SMPL-H (MANO v1.2) body model; 30 fps files carry ``frame_times``.
* ``tools/parse_obj_pose.py``: template = simplified mesh minus its vertex mean;
  ``v_world = v @ R(angle).T + trans``; the per-object template file names (most ``_f1000``,
  chairs ``_f2500``, ``tablesquare_f2000``, ``monitor_closed_f1000``), copied in ``TEMPLATES``.
* ``tools/smpl_params2mesh.py`` and VisTracker ``lib_smpl/.../smpl_layer.py``: SMPL-H vertices =
  LBS(pose, betas) + trans, no re-centring; the gender per sequence is ``info.json``'s
  ``gender``; ``data/seq_utils.py``: ``info.json`` keys ``cat``, ``gender``.
* VisTracker ``recon/eval/evalvideo_packed.py`` / ``evaluate_video.py``: the evaluation protocol
  of ``hahoi_batch.evaluate`` (window alignment, cm units), evaluated in Kinect 1's view;
  VisTracker ``behave/utils.py`` (``load_kinect_poses_back``): "kinect y-axis pointing down".
* Public preprocessing scripts for the 30 fps release: the npz key names ``poses``, ``betas``,
  ``trans``, ``angles``, ``frame_times`` and the folder name ``behave-30fps-params-v1``.

Coordinates. BEHAVE fits live in a Kinect colour-camera frame (Kinect 1 of the capture day;
OpenCV camera axes: x right, **y down**, z forward), metres. ``BEHAVE_TO_ZUP`` maps it to our
z-up convention, ``x_zup = BEHAVE_TO_ZUP @ x_behave`` (x kept, y_zup = z_cam, z_zup = -y_cam): a
+90 degree rotation about x. Kinect 1 looks roughly horizontally, so "up" is only approximately
+z (the camera's tilt remains) and the ground is not at z = 0; the origin is the camera.
Evaluation aligns by similarity transforms and does not care; for simulation, level and lift the
scene (e.g. a plane fit to the lowest body vertices).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import ObjectMesh

FPS = 30.0
TEST_DATE = "Date03"
"""Sequences whose name starts with this are BEHAVE's test split (the others: train)."""

BEHAVE_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""(3, 3) rotation taking BEHAVE's y-down camera frame to z-up: x_zup = BEHAVE_TO_ZUP @ x."""

TEMPLATES = {
    "backpack": "backpack/backpack_f1000.ply",
    "basketball": "basketball/basketball_f1000.ply",
    "boxlarge": "boxlarge/boxlarge_f1000.ply",
    "boxlong": "boxlong/boxlong_f1000.ply",
    "boxmedium": "boxmedium/boxmedium_f1000.ply",
    "boxsmall": "boxsmall/boxsmall_f1000.ply",
    "boxtiny": "boxtiny/boxtiny_f1000.ply",
    "chairblack": "chairblack/chairblack_f2500.ply",
    "chairwood": "chairwood/chairwood_f2500.ply",
    "keyboard": "keyboard/keyboard_f1000.ply",
    "monitor": "monitor/monitor_closed_f1000.ply",
    "plasticcontainer": "plasticcontainer/plasticcontainer_f1000.ply",
    "stool": "stool/stool_f1000.ply",
    "suitcase": "suitcase/suitcase_f1000.ply",
    "tablesmall": "tablesmall/tablesmall_f1000.ply",
    "tablesquare": "tablesquare/tablesquare_f2000.ply",
    "toolbox": "toolbox/toolbox_f1000.ply",
    "trashbin": "trashbin/trashbin_f1000.ply",
    "yogaball": "yogaball/yogaball_f1000.ply",
    "yogamat": "yogamat/yogamat_f1000.ply",
}
"""Object name -> template path under ``objects/`` (the simplified meshes the fits used)."""

SMPLH_POSE_DIM = 156
"""52 joints x 3: global orient (3), body (21 x 3), left hand (15 x 3), right hand (15 x 3)."""


class BehaveError(ValueError):
    """A BEHAVE file is missing or malformed (the message names the file)."""


def split_of(sequence_name: str) -> str:
    """``"test"`` for Date03 sequences, else ``"train"``."""
    return "test" if sequence_name.startswith(TEST_DATE) else "train"


def object_name_of(sequence_name: str) -> str:
    """Object of a sequence from its name: ``Date03_Sub03_boxlong_hand`` -> ``boxlong``."""
    parts = sequence_name.split("_")
    if len(parts) < 3:
        raise BehaveError(f"{sequence_name!r} is not a BEHAVE sequence name (DateXX_SubYY_object[_action])")
    return parts[2]


@dataclass
class BehaveSequence:
    """One BEHAVE sequence at 30 fps, in BEHAVE's own (y-down camera) frame unless stated.

    name: sequence name; object_name: template name (``boxlong``); gender: from ``info.json``
        (``"male"`` / ``"female"``) or None when absent.
    frame_times: (T,) str frame names (``t0003.000``), or ``"0".."T-1"`` when absent.
    poses: (T, 156) float32 SMPL-H axis-angle [rad]; betas: (T, 10) float32; trans: (T, 3) [m].
    object_angles: (T, 3) float32 axis-angle [rad]; object_trans: (T, 3) [m]: the template's
        pose, x = R(angle) v + trans.
    template_vertices: (V, 3) float32 centred template [m] (file vertices minus their mean);
    template_faces: (F, 3) int32.
    """

    name: str
    object_name: str
    gender: str | None
    frame_times: np.ndarray
    poses: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    object_angles: np.ndarray
    object_trans: np.ndarray
    template_vertices: np.ndarray
    template_faces: np.ndarray
    fps: float = FPS

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def split(self) -> str:
        return split_of(self.name)

    def object_mesh(self) -> ObjectMesh:
        """The centred template as an ``ObjectMesh`` (its frame is the object frame)."""
        return ObjectMesh(
            vertices=self.template_vertices.astype(np.float32),
            faces=self.template_faces.astype(np.int32),
            scale=1.0,
            category=self.object_name,
        )

    def object_pose(self, zup: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Object pose per frame: (pos (T, 3) [m], quat (T, 4) xyzw), object frame -> world.

        zup: in our z-up frame (``BEHAVE_TO_ZUP``), else in BEHAVE's camera frame.
        """
        r = rot.to_matrix(rot.from_axis_angle(self.object_angles))  # (T, 3, 3)
        t = np.asarray(self.object_trans, np.float64)
        if zup:
            r = BEHAVE_TO_ZUP @ r
            t = t @ BEHAVE_TO_ZUP.T
        return t, rot.from_matrix(r)

    def object_vertices(self, frames: np.ndarray | None = None, zup: bool = True) -> np.ndarray:
        """Posed template vertices (n, V, 3) [m] of the given frames (default all)."""
        frames = np.arange(self.num_frames) if frames is None else np.asarray(frames)
        pos, quat = self.object_pose(zup)
        r = rot.to_matrix(quat[frames])
        return np.einsum("nij,vj->nvi", r, self.template_vertices.astype(np.float64)) + pos[frames, None, :]

    def smplh_vertices(
        self, model_dir: str | Path, frames: np.ndarray | None = None, zup: bool = True, gender: str | None = None
    ) -> np.ndarray:
        """SMPL-H vertices (n, 6890, 3) [m] of the given frames (default all), posed with ``smplx``.

        model_dir: folder with the user's SMPL-H model files (see ``find_smplh_model``).
        gender: overrides ``self.gender`` (needed when ``info.json`` is absent).
        """
        model = load_smplh(model_dir, gender or self._require_gender())
        frames = np.arange(self.num_frames) if frames is None else np.asarray(frames)
        v = model.vertices(self.poses[frames], self.betas[frames], self.trans[frames])
        return v @ BEHAVE_TO_ZUP.T if zup else v

    def posed_motion(self, model_dir: str | Path, zup: bool = True, gender: str | None = None):
        """This sequence as an ``evaluate.PosedMotion`` (SMPL-H human, posed template), to score
        a BEHAVE-format reconstruction against ground truth with ``evaluate.evaluate_motion``."""
        from hahoi_batch.evaluate import PosedMotion

        model = load_smplh(model_dir, gender or self._require_gender())
        pos, quat = self.object_pose(zup)

        def human_vertices(frames: np.ndarray) -> np.ndarray:
            v = model.vertices(self.poses[frames], self.betas[frames], self.trans[frames])
            return v @ BEHAVE_TO_ZUP.T if zup else v

        return PosedMotion(
            num_frames=self.num_frames,
            human_vertices=human_vertices,
            human_faces=model.faces,
            object_vertices=self.template_vertices,
            object_faces=self.template_faces,
            object_pos=pos,
            object_quat=quat,
        )

    def _require_gender(self) -> str:
        if self.gender is None:
            raise BehaveError(f"{self.name}: no gender (no info.json); pass gender='male' or 'female'")
        return self.gender


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named arrays of an npz file; ``frame_times`` is optional. Never unpickles."""
    if not path.is_file():
        raise BehaveError(f"{path}: missing")
    out = {}
    with np.load(path, allow_pickle=False) as data:
        for key in keys:
            if key not in data.files:
                raise BehaveError(f"{path}: no array {key!r} (has {', '.join(data.files)})")
            out[key] = np.asarray(data[key])
        if "frame_times" in data.files:
            try:
                out["frame_times"] = np.asarray(data["frame_times"]).astype(str)
            except ValueError:  # stored as a pickled object array: ignore, frames are then indexed
                pass
    return out


def _as_float(a: np.ndarray, shape_tail: tuple[int, ...], path: Path, key: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise BehaveError(f"{path}: {key} must be (T, {', '.join(map(str, shape_tail))}), got {a.shape}")
    return a


class BehaveDataset:
    """The BEHAVE 30 fps parameters under ``root`` (see the module docstring for the layout)."""

    def __init__(self, root: str | Path, objects_dir: str | Path | None = None):
        self.root = Path(root)
        seq_dir = self.root / "sequences"
        self.sequences_dir = seq_dir if seq_dir.is_dir() else self.root
        self.objects_dir = Path(objects_dir) if objects_dir is not None else self.root / "objects"
        if not self.sequences_dir.is_dir():
            raise BehaveError(f"{self.root}: no such directory")
        self.sequence_names: list[str] = sorted(
            p.name for p in self.sequences_dir.iterdir() if (p / "smpl_fit_all.npz").is_file()
        )
        """Sequences that have ``smpl_fit_all.npz``, sorted."""

    def split(self, name: str) -> list[str]:
        """Sequence names of the ``"train"`` or ``"test"`` (Date03) split."""
        if name not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {name!r}")
        return [s for s in self.sequence_names if split_of(s) == name]

    def template_path(self, object_name: str) -> Path:
        """Path of an object's simplified template: ``TEMPLATES``, else ``<name>/<name>_f1000.ply``,
        else the only ``<name>/<name>_f*.ply``."""
        path = self.objects_dir / TEMPLATES.get(object_name, f"{object_name}/{object_name}_f1000.ply")
        if path.is_file():
            return path
        found = sorted((self.objects_dir / object_name).glob(f"{object_name}_f*.ply"))
        if len(found) == 1:
            return found[0]
        raise BehaveError(f"{path}: object template missing (objects dir {self.objects_dir})")

    def template(self, object_name: str) -> tuple[np.ndarray, np.ndarray]:
        """Centred template (vertices (V, 3) float32 minus their mean, faces (F, 3) int32)."""
        import trimesh

        path = self.template_path(object_name)
        mesh = trimesh.load(path, process=False, force="mesh")
        v = np.asarray(mesh.vertices, dtype=np.float64)
        return (v - v.mean(axis=0)).astype(np.float32), np.asarray(mesh.faces, dtype=np.int32)

    def load(self, name: str) -> BehaveSequence:
        """Read one sequence (SMPL-H and object parameters, template, gender)."""
        folder = self.sequences_dir / name
        if not folder.is_dir():
            raise BehaveError(f"{folder}: no such sequence")
        info = {}
        if (folder / "info.json").is_file():
            info = json.loads((folder / "info.json").read_text(encoding="utf-8"))
        object_name = info.get("cat") or object_name_of(name)
        smpl_path, obj_path = folder / "smpl_fit_all.npz", folder / "object_fit_all.npz"
        smpl = _load_npz(smpl_path, ("poses", "betas", "trans"))
        obj = _load_npz(obj_path, ("angles", "trans"))
        poses = _as_float(smpl["poses"], (SMPLH_POSE_DIM,), smpl_path, "poses")
        betas = np.asarray(smpl["betas"], np.float32)
        trans = _as_float(smpl["trans"], (3,), smpl_path, "trans")
        if betas.ndim == 1:  # one shape for the whole sequence
            betas = np.broadcast_to(betas, (len(poses), len(betas))).copy()
        angles = _as_float(obj["angles"], (3,), obj_path, "angles")
        obj_trans = _as_float(obj["trans"], (3,), obj_path, "trans")
        times = smpl.get("frame_times")
        obj_times = obj.get("frame_times")
        if times is not None and obj_times is not None and not np.array_equal(times, obj_times):
            # Keep the frames both files have, in the SMPL file's order.
            times, i_h, i_o = np.intersect1d(times, obj_times, assume_unique=True, return_indices=True)
            order = np.argsort(i_h)
            times, i_h, i_o = times[order], i_h[order], i_o[order]
            poses, betas, trans = poses[i_h], betas[i_h], trans[i_h]
            angles, obj_trans = angles[i_o], obj_trans[i_o]
        if not (len(poses) == len(betas) == len(trans) == len(angles) == len(obj_trans)):
            raise BehaveError(
                f"{folder}: frame counts differ (poses {len(poses)}, betas {len(betas)}, trans {len(trans)}, "
                f"object angles {len(angles)}, object trans {len(obj_trans)})"
            )
        if times is None:
            times = np.arange(len(poses)).astype(str)
        vertices, faces = self.template(object_name)
        return BehaveSequence(
            name=name,
            object_name=object_name,
            gender=info.get("gender"),
            frame_times=np.asarray(times),
            poses=poses,
            betas=betas,
            trans=trans,
            object_angles=angles,
            object_trans=obj_trans,
            template_vertices=vertices,
            template_faces=faces,
        )


def open_behave(root: str | Path, objects_dir: str | Path | None = None) -> BehaveDataset:
    """Open a BEHAVE 30 fps parameter folder (see ``BehaveDataset``)."""
    return BehaveDataset(root, objects_dir)


# --- SMPL-H (optional, user's model files) ------------------------------------------------------


def smplh_model_candidates(model_dir: str | Path, gender: str) -> list[Path]:
    """Where SMPL-H model files are looked for, in order: smplx's layout
    (``[smplh/]SMPLH_MALE.npz|pkl``), BEHAVE's libsmpl names (``SMPLH_male.pkl``) and AMASS's
    extended SMPL+H (``smplh/male/model.npz``)."""
    d = Path(model_dir)
    g = gender.lower()
    names = [f"SMPLH_{g.upper()}.npz", f"SMPLH_{g.upper()}.pkl", f"SMPLH_{g}.pkl", f"{g}/model.npz"]
    return [base / name for base in (d, d / "smplh") for name in names]


def find_smplh_model(model_dir: str | Path, gender: str) -> Path:
    """The SMPL-H model file for ``gender`` under ``model_dir``; ``FileNotFoundError`` naming
    every path tried when there is none (the files come from https://mano.is.tue.mpg.de, under
    their licence: they are never downloaded here)."""
    if gender not in ("male", "female", "neutral"):
        raise ValueError(f"gender must be 'male', 'female' or 'neutral', got {gender!r}")
    candidates = smplh_model_candidates(model_dir, gender)
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"no SMPL-H model file for gender {gender!r} under {model_dir}: looked for "
        + ", ".join(str(p) for p in candidates)
        + ". Download SMPL-H (MANO v1.2 or AMASS's extended SMPL+H) from https://mano.is.tue.mpg.de "
        "and point model_dir at it."
    )


class SmplhModel:
    """SMPL-H with BEHAVE's conventions, through ``bodies.smplx_body.SmplxBody`` (smplx's LBS, the
    model file read without pickle): full 45-D hand poses (no PCA), no hand mean pose added (as
    BEHAVE's libsmpl, ``flat_hand_mean=True``), vertices = LBS + trans in BEHAVE's own frame."""

    def __init__(self, path: Path, gender: str):
        self.path = Path(path)
        if self.path.suffix == ".pkl":
            raise ValueError(f"{self.path}: .pkl model files are not read (unpickling can run code); "
                             "convert it to .npz (numeric arrays only) or use the .npz release")
        self._gender = gender
        self._bodies: dict[int, object] = {}  # num_betas -> SmplxBody

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int32 triangles of the SMPL-H mesh."""
        return self._body(10).faces

    def _body(self, num_betas: int):
        if num_betas not in self._bodies:
            from hahoi_batch.bodies.smplx_body import SmplxBody

            self._bodies[num_betas] = SmplxBody.load(self.path, kind="smplh", gender=self._gender, num_betas=num_betas)
        return self._bodies[num_betas]

    def vertices(self, poses: np.ndarray, betas: np.ndarray, trans: np.ndarray, batch: int = 256) -> np.ndarray:
        """poses (T, 156), betas (T, B), trans (T, 3) -> vertices (T, 6890, 3) float64 [m]."""
        from hahoi_batch.bodies.smplx_body import C

        poses, betas, trans = (np.asarray(a, np.float64) for a in (poses, betas, trans))
        body = self._body(int(betas.shape[1]))
        names = body.joint_names  # pelvis, 21 body joints, 15 left and 15 right finger joints
        out = np.zeros((len(poses), body.rest(body.default_shape()).vertices.shape[0], 3))
        for s in range(0, len(poses), batch):
            sl = slice(s, s + batch)
            rows, inverse = np.unique(betas[sl], axis=0, return_inverse=True)
            for k, row in enumerate(rows):  # one shape per call; BEHAVE's betas are per frame
                f = np.flatnonzero(inverse.reshape(-1) == k) + s
                joint_aa = poses[f, 3:].reshape(len(f), -1, 3)
                shape, root, q = body.from_smpl_params(row, poses[f, :3], trans[f],
                                                       {names[1 + j]: joint_aa[:, j] for j in range(joint_aa.shape[1])})
                v = body.forward(shape, root, q, with_vertices=True).vertices.astype(np.float64)
                out[f] = v @ C  # back to the file's (BEHAVE's) axes: x_smpl = C^T x
        return out


def load_smplh(model_dir: str | Path, gender: str) -> SmplhModel:
    """The SMPL-H model of ``gender`` from the user's ``model_dir`` (see ``find_smplh_model``)."""
    return SmplhModel(find_smplh_model(model_dir, gender), gender)
