"""Precomputed world-grounded SMPL-X / SMPL parameters (GVHMR, WHAM and similar), named in the
sidecar as ``precomputed.smplx_params``: the human stage then takes the body from them instead of
detecting keypoints and fitting (``stages.human.human_from_params``).

Accepted files (one entry per video frame, in frame order):

* GVHMR's ``hmr4d_results.pt``, read with ``torch.load(weights_only=True)`` (tensors only)::

      {"smpl_params_global": {"global_orient": (T, 3), "body_pose": (T, 63), "betas": (T, 10), "transl": (T, 3)},
       "smpl_params_incam":  {... the same, in the camera frame of each frame ...},
       "K_fullimg": (T, 3, 3) or (3, 3)}

* ``.npz`` (numeric arrays only, read without pickle) with the same quantities under flat names:
  ``global_orient``, ``body_pose``, ``betas``, ``transl``, optional ``left_hand_pose`` /
  ``right_hand_pose`` (T, 45) (full axis-angle, no PCA), ``incam_global_orient``,
  ``incam_transl`` and ``K``; or WHAM's names ``pose_world`` (T, 72), ``trans_world`` (T, 3),
  ``betas``, ``pose`` (T, 72) and ``trans`` (T, 3) (in camera). WHAM writes a pickle: convert it
  to ``.npz`` first (this project never unpickles).

Poses are axis-angle [rad] in SMPL's joint order; ``body_pose`` holds joints 1-21 (63 values; SMPL's
69 or WHAM's 72-value pose with the root first also work: only the 21 body joints shared with
SMPL-X are read). The world frame may have any orientation (GVHMR's is y-up): the human stage finds
the ground and gravity from the feet, as it does for its own fit. The in-camera parameters place the
camera (``R_w2c = R_c R_w^T``, ``t_w2c = J_0 + t_c - R_w2c (J_0 + t_w)``: SMPL rotates about the
pelvis joint ``J_0``); without them the file cannot be used, since the object stage needs the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch.video import InputError


@dataclass
class SmplWorldParams:
    """T frames of SMPL-convention parameters.

    betas: (B,) one shape (the per-frame mean); global_orient / transl: (T, 3) world root rotation
    (axis-angle) and translation [m]; body_pose: (T, 21, 3) joints 1-21; hand_pose: (T, 2, 15, 3)
    left / right finger joints in SMPL-X order, or None; cam_orient / cam_transl: (T, 3) the same
    root in each frame's camera (x right, y down, z forward); intrinsics: (T, 4) fx, fy, cx, cy
    [px] or None.
    """

    betas: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    body_pose: np.ndarray
    hand_pose: np.ndarray | None
    cam_orient: np.ndarray
    cam_transl: np.ndarray
    intrinsics: np.ndarray | None

    def __len__(self) -> int:
        return len(self.global_orient)


def _read(path: Path) -> dict[str, np.ndarray]:
    """Flat name -> array of a ``.pt`` (GVHMR) or ``.npz`` file."""
    if path.suffix == ".pt":
        import torch

        try:
            doc = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
            raise InputError(f"{path}: not a readable tensor file ({type(e).__name__}: {e})") from None
        if not isinstance(doc, dict) or "smpl_params_global" not in doc:
            raise InputError(f"{path}: expected GVHMR's results (a dict with 'smpl_params_global')")
        as_np = lambda v: np.asarray(v.detach().cpu().numpy() if torch.is_tensor(v) else v, np.float64)  # noqa: E731
        flat = {}
        for group, prefix in (("smpl_params_global", ""), ("smpl_params_incam", "incam_")):
            for k, v in (doc.get(group) or {}).items():
                flat[prefix + k] = as_np(v)
        if "K_fullimg" in doc:
            flat["K"] = as_np(doc["K_fullimg"])
        return flat
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                out = {}
                for k in data.files:
                    a = data[k]
                    if not np.issubdtype(a.dtype, np.number):
                        raise InputError(f"{path}: array {k!r} is not numeric ({a.dtype})")
                    out[k] = a.astype(np.float64)
                return out
        except InputError:
            raise
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: not a readable .npz of numeric arrays ({e})") from None
    if path.suffix == ".pkl":
        raise InputError(f"{path}: pickle files are not read (unpickling can run code); convert it to .npz")
    raise InputError(f"{path}: unknown SMPL parameter file type {path.suffix!r} (expected .pt or .npz)")


def load_smpl_world_params(path, num_frames: int) -> SmplWorldParams:
    """Read a parameter file (module docstring) for a video of ``num_frames`` frames. Raises
    ``InputError`` naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: precomputed SMPL parameter file not found")
    a = _read(path)
    if "pose_world" in a:  # WHAM's names
        a = {"global_orient": a["pose_world"][:, :3], "body_pose": a["pose_world"][:, 3:],
             "transl": a.get("trans_world"), "betas": a.get("betas"),
             **({"incam_global_orient": a["pose"][:, :3], "incam_transl": a.get("trans")} if "pose" in a else {})}
    for key in ("global_orient", "body_pose", "transl", "betas", "incam_global_orient", "incam_transl"):
        if a.get(key) is None:
            why = " (the in-camera parameters place the camera)" if key.startswith("incam") else ""
            raise InputError(f"{path}: missing {key!r}{why}")

    def frames(key: str, width: int | tuple) -> np.ndarray:
        x = np.asarray(a[key], np.float64)
        widths = width if isinstance(width, tuple) else (width,)
        x = x.reshape(len(x), -1) if x.ndim > 1 else x.reshape(1, -1)
        if x.shape[0] != num_frames:
            raise InputError(f"{path}: {key!r} has {x.shape[0]} frames, the video {num_frames}")
        if x.shape[1] not in widths:
            raise InputError(f"{path}: {key!r} has {x.shape[1]} values per frame, expected {' or '.join(map(str, widths))}")
        if not np.isfinite(x).all():
            raise InputError(f"{path}: {key!r} has NaN or infinite values")
        return x

    body = frames("body_pose", (63, 69, 72))
    if body.shape[1] == 72:  # root first, as WHAM's pose
        body = body[:, 3:]
    betas = np.asarray(a["betas"], np.float64)
    betas = betas.reshape(-1, betas.shape[-1]).mean(0) if betas.ndim > 1 else betas
    if not np.isfinite(betas).all():
        raise InputError(f"{path}: 'betas' has NaN or infinite values")
    hands = None
    if "left_hand_pose" in a or "right_hand_pose" in a:
        hands = np.stack([frames(k, 45).reshape(-1, 15, 3) if k in a else np.zeros((num_frames, 15, 3))
                          for k in ("left_hand_pose", "right_hand_pose")], axis=1)
    K = None
    if "K" in a:
        k = np.asarray(a["K"], np.float64)
        k = np.broadcast_to(k, (num_frames, 3, 3)) if k.shape == (3, 3) else k
        if k.shape != (num_frames, 3, 3) or not np.isfinite(k).all() or (k[:, 0, 0] <= 0).any():
            raise InputError(f"{path}: 'K' must be (3, 3) or ({num_frames}, 3, 3) with positive focal lengths, got {k.shape}")
        K = np.stack([k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2]], axis=1)
    return SmplWorldParams(
        betas=betas, global_orient=frames("global_orient", 3), transl=frames("transl", 3),
        body_pose=body[:, :63].reshape(-1, 21, 3), hand_pose=hands,
        cam_orient=frames("incam_global_orient", 3), cam_transl=frames("incam_transl", 3), intrinsics=K,
    )
