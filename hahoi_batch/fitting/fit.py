"""Temporal body-model fit to detected keypoints, batched in torch over the whole sequence.

One shape per sequence, per-frame pose (the body model's free joints: 65 of Anny, 51 of SMPL-X), root rotation and
translation, in the camera frame (x right, y down, z forward). The objective (weights in
``FitConfig``):

* 2D reprojection of the 21 modelled body landmarks and the 2 x 21 hand landmarks, each weighted by
  its detector confidence (body: visibility x presence; hands: hand score), robust (Charbonnier)
  and measured in units of the image height, so the weights do not depend on the resolution;
* 3D consistency with the detector's metric world landmarks (body, hip-centred; hands,
  wrist-centred), which fixes what one view leaves open (depth order of limbs, bone lengths);
* a pose prior (squared rotation angles), knees as hinges that do not hyper-extend, a shape prior towards
  the average adult;
* temporal smoothness: squared second differences of the modelled points [m].

Frames without a person get zero data weight: smoothness bridges short gaps (``HumanFit.observed``
marks them). Metric depth comes from the body's size: a person of the fitted shape must span the
observed pixels, so focal length and shape set the distance.

Stages: (1) root rotation and translation only, on the torso; (2) everything; (3) shape
relinearised at its estimate, everything again, fewer iterations.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from hahoi_batch.fitting.config import FitConfig
from hahoi_batch.fitting.skeleton import BODY_POINTS, POINT, Skeleton, axis_angle_to_matrix
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.metrics import similarity_transform
from hahoi_batch.perception.mediapipe import SequenceKeypoints


@dataclass
class Ground:
    """What the world-frame refinement holds fixed: world-to-camera ``rotation`` (3, 3) and
    ``translation`` (3,) (x_cam = R x_world + t), ``stance`` (T, 4) bool and ``sole_heights`` (4,)
    [m] of the sole points ``points`` (4 indices into ``BODY_POINTS``); the ground is z = 0."""

    rotation: np.ndarray
    translation: np.ndarray
    stance: np.ndarray
    sole_heights: np.ndarray
    points: tuple[int, ...]


@dataclass
class HumanFit:
    """A fitted body in the camera frame over T frames (x right, y down, z forward) [m].

    shape: (P,); root_pos: (T, 3); root_rot: (T, 3, 3) root world rotation; pose: (T, K, 3)
    axis-angle of ``Skeleton.fitted``; joints: (T, J, 3); body_points (T, 21, 3) and hand_points
    (T, 2, 21, 3): the modelled landmarks; reproj_px: (T,) median 2D error of the confident body
    landmarks [px] (NaN where none); observed: (T,) a person was detected; seconds: fit time.
    """

    shape: np.ndarray
    root_pos: np.ndarray
    root_rot: np.ndarray
    pose: np.ndarray
    joints: np.ndarray
    body_points: np.ndarray
    hand_points: np.ndarray
    reproj_px: np.ndarray
    observed: np.ndarray
    seconds: float

    def joint_rotations(self, skeleton: Skeleton, world_rot: np.ndarray | None = None) -> np.ndarray:
        """(T, J, 4) xyzw local rotations; ``world_rot`` (3, 3) maps camera to world axes."""
        R = self.root_rot if world_rot is None else np.einsum("ij,tjk->tik", world_rot, self.root_rot)
        return skeleton.full_rotations(self.pose, rot.from_matrix(R))


def _fill_gaps(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Linear interpolation over frames where ``ok`` is False (nearest value at the ends)."""
    out = x.copy()
    idx = np.flatnonzero(ok)
    if len(idx) == 0 or len(idx) == len(x):
        return out
    t = np.arange(len(x))
    flat = x.reshape(len(x), -1)
    res = np.stack([np.interp(t, idx, flat[idx, k]) for k in range(flat.shape[1])], axis=1)
    out[~ok] = res.reshape(x.shape)[~ok]
    return out


_TORSO = [POINT["left_shoulder"], POINT["right_shoulder"], POINT["left_hip"], POINT["right_hip"]]


def _hip_translation(uv: np.ndarray, rel: np.ndarray, w: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Camera-frame position (3,) of the hip centre that best projects hip-centred 3D points
    rel (N, 3) [m] onto their pixels uv (N, 2), weights w (N,): linear least squares in the
    translation, since u (z + t_z) = f_x (x + t_x) + c_x (z + t_z) (and the same for v)."""
    fx, fy, cx, cy = k
    du, dv = uv[:, 0] - cx, uv[:, 1] - cy
    ok = w > 0
    if ok.sum() < 3:
        ok = np.ones_like(ok)
    zeros = np.zeros(ok.sum())
    a = np.concatenate([np.stack([np.full_like(zeros, fx), zeros, -du[ok]], 1), np.stack([zeros, np.full_like(zeros, fy), -dv[ok]], 1)])
    b = np.concatenate([du[ok] * rel[ok, 2] - fx * rel[ok, 0], dv[ok] * rel[ok, 2] - fy * rel[ok, 1]])
    sw = np.sqrt(np.concatenate([w[ok], w[ok]]) + 1e-6)
    t = np.linalg.lstsq(a * sw[:, None], b * sw, rcond=None)[0]
    if not np.isfinite(t).all() or t[2] < 0.3:  # degenerate view: a person ~3 m away
        t = np.array([0.0, 0.0, 3.0])
    return t


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) smallest rotations taking directions a (T, 3) to b (T, 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True).clip(1e-9)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True).clip(1e-9)
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis, axis=-1), (a * b).sum(-1))
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True).clip(1e-9)
    return rot.to_matrix(rot.from_axis_angle(axis * angle[:, None]))


def _frame(d: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(T, 3, 3) orthonormal frames with columns (d, a orthogonalised, d x a)."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True).clip(1e-9)
    a = a - (a * d).sum(-1, keepdims=True) * d
    a = a / np.linalg.norm(a, axis=-1, keepdims=True).clip(1e-9)
    return np.stack([d, a, np.cross(d, a)], axis=-1)


def _limb_ik(skeleton: Skeleton, shape, root_t, root_R, pose: np.ndarray, rel3d: np.ndarray) -> np.ndarray:
    """Initial limb rotations (T, K, 3) from hip-centred 3D landmarks rel3d (T, 21, 3) (camera
    axes): each thigh turned so its knee lands on the observed one with the knee's hinge axis in
    the observed leg plane, the knee flexed to the observed angle, each upper arm and forearm
    swung onto the observed elbow and wrist. Other joints keep ``pose``."""
    rig = skeleton.rig
    k_of = {j: int(np.flatnonzero(skeleton.fitted == j)[0]) for j in skeleton.fitted}
    pose = pose.copy()
    dt = skeleton.dtype

    def fk():
        with torch.no_grad():
            out = skeleton.forward(shape, root_t, root_R, torch.as_tensor(pose, dtype=dt, device=skeleton.device))
        return out.rotations.cpu().numpy().astype(np.float64), out.body.cpu().numpy().astype(np.float64)

    def set_world(bone: int, delta: np.ndarray, G: np.ndarray) -> None:
        parent = skeleton.parents[bone]
        local = np.einsum("tji,tjk,tkl->til", G[:, parent], delta, G[:, bone])  # G_p^T delta G_b
        pose[:, k_of[bone]] = rot.to_axis_angle(rot.from_matrix(local))

    for s, side in enumerate(("left", "right")):
        hip, knee, ankle = (POINT[f"{side}_{n}"] for n in ("hip", "knee", "ankle"))
        thigh, shin = int(rig.thighs[s]), int(rig.shins[s])
        G, pts = fk()
        d_obs, d_cur = rel3d[:, knee] - rel3d[:, hip], pts[:, knee] - pts[:, hip]
        shin_obs = rel3d[:, ankle] - rel3d[:, knee]
        axis_obs = np.cross(d_obs, shin_obs)
        bent = np.linalg.norm(axis_obs, axis=-1) > 0.2 * np.linalg.norm(d_obs, axis=-1) * np.linalg.norm(shin_obs, axis=-1)
        axis_cur = G[:, skeleton.parents[shin]] @ np.array([1.0, 0.0, 0.0])  # the knee's hinge axis
        delta = _align(d_cur, d_obs)
        two = np.einsum("tij,tkj->tik", _frame(d_obs, axis_obs), _frame(d_cur, axis_cur))
        delta[bent] = two[bent]
        set_world(thigh, delta, G)
        cosang = (d_obs * shin_obs).sum(-1) / (np.linalg.norm(d_obs, axis=-1) * np.linalg.norm(shin_obs, axis=-1)).clip(1e-9)
        pose[:, k_of[shin]] = 0.0
        pose[:, k_of[shin], 0] = np.arccos(np.clip(cosang, -1.0, 1.0))
        for bone, a, b in ((int(rig.upper_arms[s]), f"{side}_shoulder", f"{side}_elbow"),
                           (int(rig.forearms[s]), f"{side}_elbow", f"{side}_wrist")):
            G, pts = fk()
            set_world(bone, _align(pts[:, POINT[b]] - pts[:, POINT[a]], rel3d[:, POINT[b]] - rel3d[:, POINT[a]]), G)
    return pose



def _charbonnier(r2: torch.Tensor, scale: float) -> torch.Tensor:
    return torch.sqrt(r2 / scale**2 + 1.0) - 1.0


def fit_sequence(kp: SequenceKeypoints, intrinsics: np.ndarray, skeleton: Skeleton,
                 config: FitConfig | None = None, log=None, *, ground: Ground | None = None,
                 init: HumanFit | None = None, camera_rotations: np.ndarray | None = None) -> HumanFit:
    """Fit the body to keypoints of T frames.

    kp: detections in original pixels; intrinsics: (4,) or (T, 4) fx, fy, cx, cy [px] of that frame
    size; skeleton: the body's ``Skeleton``. Raises ValueError when no frame has a person.
    ``log(str)`` receives one line per stage.

    camera_rotations: (T, 3, 3) rotation of the camera at each frame relative to the first one
    (camera-0 to camera-t coordinates, ``perception.camera_motion``); the fit is expressed in the
    first frame's camera coordinates, so camera motion stays out of the body's trajectory. None:
    a static camera.

    Without ``ground`` the fit runs in the camera frame (stages 1-3). With ``ground`` and ``init``
    (a fit already expressed in that world frame) it refines ``init`` in the world frame, shape
    fixed, adding the ground-contact terms (``config.world_iterations``).
    """
    config = config or FitConfig()
    if config.threads:
        torch.set_num_threads(config.threads)
    t_start = time.perf_counter()
    T = len(kp)
    present = np.asarray(kp.present, bool)
    if not present.any():
        raise ValueError("no frame has a person")
    K = np.broadcast_to(np.asarray(intrinsics, np.float64), (T, 4))
    dt, dev = skeleton.dtype, skeleton.device
    tt = lambda a: torch.as_tensor(np.array(a), dtype=dt, device=dev)  # noqa: E731
    H = float(kp.height)

    # --- observations
    body2d = np.nan_to_num(kp.landmarks[:, BODY_POINTS, :2].astype(np.float64))
    conf = (kp.visibility * kp.presence)[:, BODY_POINTS].astype(np.float64)
    conf = np.where((conf >= config.min_confidence) & present[:, None], conf, 0.0)
    has3d = np.isfinite(kp.world_landmarks[:, BODY_POINTS]).all(-1)  # (T, 21); none in 2D-only inputs
    body3d = np.nan_to_num(kp.world_landmarks[:, BODY_POINTS].astype(np.float64))
    w3d = np.where(present[:, None] & has3d, np.clip(kp.visibility[:, BODY_POINTS], 0, 1), 0.0)
    frame3d = present & has3d[:, _TORSO].all(1)
    hand_ok = kp.hand_present & (kp.hand_score >= config.min_hand_score)
    hand2d = np.nan_to_num(kp.hand_landmarks[..., :2].astype(np.float64))
    hand3d = np.nan_to_num(kp.hand_world_landmarks.astype(np.float64))
    hand3d = hand3d - hand3d[:, :, :1]
    hand_w = np.where(hand_ok, kp.hand_score, 0.0).astype(np.float64)
    hand_w3 = np.where(np.isfinite(kp.hand_world_landmarks).all((-1, -2)), hand_w, 0.0)

    # --- initialisation: root rotation by Kabsch on the torso, depth from its size in pixels
    with torch.no_grad():
        rest = skeleton.forward(skeleton.base_shape, torch.zeros(1, 3, dtype=dt, device=dev), torch.eye(3, dtype=dt, device=dev)[None],
                                torch.zeros(1, len(skeleton.fitted), 3, dtype=dt, device=dev))
    rest_torso = rest.body[0, _TORSO].cpu().numpy().astype(np.float64)
    rest_hip = rest.body[0, [POINT["left_hip"], POINT["right_hip"]]].mean(0).cpu().numpy()
    Rm = np.tile(np.eye(3), (T, 1, 1)) if camera_rotations is None else np.asarray(camera_rotations, np.float64)
    R0 = np.tile(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), (T, 1, 1))  # upright, facing the camera
    tr0 = np.zeros((T, 3))
    turn = np.diag([-1.0, 1.0, -1.0])  # half a turn about the camera's vertical axis
    for t in np.flatnonzero(present):  # detections are in camera-t axes; the fit in camera-0 ones
        if frame3d[t]:
            R = similarity_transform(rest_torso, body3d[t, _TORSO], with_scale=False).rotation
        else:  # 2D only: upright, facing the camera unless the shoulders say the back is seen
            sh = body2d[t, [POINT["left_shoulder"], POINT["right_shoulder"]], 0]
            R = R0[t] if sh[0] >= sh[1] else turn @ R0[t]
        rel = body3d[t] if frame3d[t] else (rest.body[0].cpu().numpy().astype(np.float64) - rest_hip) @ R.T
        R0[t] = Rm[t].T @ R
        tr0[t] = Rm[t].T @ _hip_translation(body2d[t], rel, conf[t], K[t]) - R0[t] @ rest_hip
    tr0 = _fill_gaps(tr0, present)
    aa0 = _fill_gaps(rot.to_axis_angle(rot.from_matrix(R0)), present)

    if init is not None:
        aa0, tr0 = rot.to_axis_angle(rot.from_matrix(init.root_rot)), init.root_pos
    root_aa = tt(aa0).requires_grad_(True)
    root_t = tt(tr0).requires_grad_(True)
    pose = (tt(init.pose) if init is not None else torch.zeros((T, len(skeleton.fitted), 3), dtype=dt, device=dev)).requires_grad_(True)
    shape = (tt(init.shape) if init is not None else skeleton.base_shape.clone()).requires_grad_(True)
    # Knees are hinges: only their flexion (x) is free.
    dof_mask = torch.ones((len(skeleton.fitted), 3), dtype=dt, device=dev)
    dof_mask[torch.as_tensor(skeleton.knee, device=dev), 1:] = 0.0
    Rc = tt(ground.rotation if ground else np.eye(3))
    tc = tt(ground.translation if ground else np.zeros(3))
    Rmt = tt(Rm)

    def to_cam(x):  # (T, ..., 3) fit coordinates -> camera-t coordinates of each frame
        y = x @ Rc.T + tc
        return torch.einsum("tij,t...j->t...i", Rmt, y)
    if ground is not None:
        sole_idx = torch.as_tensor(list(ground.points), device=dev)
        sole_h, stance = tt(ground.sole_heights), tt(ground.stance.astype(np.float64))
    mean_shape = tt(skeleton.body.default_shape())

    Kt = tt(K)
    b2, bc, b3, bw3 = tt(body2d), tt(conf), tt(body3d), tt(w3d)
    h2, h3, hw, hw3 = tt(hand2d), tt(hand3d), tt(hand_w), tt(hand_w3)
    hips = [POINT["left_hip"], POINT["right_hip"]]
    torso_mask = torch.zeros(len(BODY_POINTS), dtype=dt, device=dev)
    torso_mask[_TORSO] = 1.0

    def project(x):  # (T, ..., 3) -> (T, ..., 2) pixels
        k = Kt.view(T, *([1] * (x.dim() - 2)), 4)
        z = x[..., 2].clamp(min=0.05)
        return torch.stack([k[..., 0] * x[..., 0] / z + k[..., 2], k[..., 1] * x[..., 1] / z + k[..., 3]], -1)

    def loss_terms(torso_only: bool, use_2d: bool = True):
        out = skeleton.forward(skeleton.clamp_shape(shape), root_t, axis_angle_to_matrix(root_aa), pose * dof_mask)
        terms = {}
        cam_body = to_cam(out.body)
        wb = bc * torso_mask if torso_only else bc
        r2 = ((project(cam_body) - b2) / H).pow(2).sum(-1)
        if use_2d:
            terms["2d"] = config.w_2d * (wb * _charbonnier(r2, config.robust_scale)).sum() / wb.sum().clamp(min=1.0)
        rel = cam_body - cam_body[:, hips].mean(1, keepdim=True)
        w3 = bw3 * torso_mask if torso_only else bw3
        terms["3d"] = config.w_3d * (w3 * (rel - b3).pow(2).sum(-1)).sum() / w3.sum().clamp(min=1.0)
        if not torso_only:
            cam_hands = to_cam(out.hands)
            hr2 = ((project(cam_hands) - h2) / H).pow(2).sum(-1)  # (T, 2, 21)
            if use_2d:
                terms["hand_2d"] = config.w_hand_2d * (hw[..., None] * _charbonnier(hr2, config.robust_scale)).sum() / (21 * hw.sum()).clamp(min=1.0)
            hrel = cam_hands - cam_hands[:, :, :1]
            terms["hand_3d"] = config.w_hand_3d * (hw3[..., None] * (hrel - h3).pow(2).sum(-1)).sum() / (21 * hw3.sum()).clamp(min=1.0)
            ang2 = pose.pow(2).sum(-1)  # (T, K)
            finger = torch.zeros(ang2.shape[1], dtype=torch.bool, device=dev)
            finger[torch.as_tensor(skeleton.fingers, device=dev)] = True
            terms["pose"] = config.w_pose * ang2[:, ~finger].mean() * 10 + config.w_finger * ang2[:, finger].mean() * 10
            knee = pose[:, skeleton.knee, 0]  # flexion = +x (the shin swings back)
            terms["limits"] = config.w_limits * torch.relu(-knee).pow(2).mean()
            terms["shape"] = config.w_shape * (shape - mean_shape).pow(2).sum()
        pts = torch.cat([out.body, out.hands.reshape(T, -1, 3)], 1)
        if T >= 3:
            terms["smooth"] = config.w_smooth * (pts[2:] - 2 * pts[1:-1] + pts[:-2]).pow(2).sum(-1).mean()
        if ground is not None:
            sole = out.body[:, sole_idx]  # (T, 4, 3) world
            z = sole[..., 2] - sole_h
            terms["ground"] = config.w_ground * torch.relu(-z).pow(2).mean()
            terms["stance"] = config.w_stance * (stance * z.pow(2)).sum() / stance.sum().clamp(min=1.0)
            if T >= 2:
                both = stance[1:] * stance[:-1]
                slide = (sole[1:, :, :2] - sole[:-1, :, :2]).pow(2).sum(-1)
                terms["skate"] = config.w_skate * (both * slide).sum() / both.sum().clamp(min=1.0)
        return out, terms

    def run(params, iterations, torso_only, label, use_2d=True):
        if iterations <= 0:
            return
        opt = torch.optim.Adam(params, lr=config.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations, eta_min=config.lr * 0.05)
        for _ in range(iterations):
            opt.zero_grad(set_to_none=True)
            _, terms = loss_terms(torso_only, use_2d)
            total = sum(terms.values())
            total.backward()
            opt.step()
            sched.step()
        if log:
            log(f"{label}: " + ", ".join(f"{k} {float(v.detach()):.4g}" for k, v in terms.items()))

    def result() -> HumanFit:
        with torch.no_grad():
            out, _ = loss_terms(False)
            err = torch.linalg.norm(project(to_cam(out.body)) - b2, dim=-1).cpu().numpy()
        confident = conf > 0
        reproj = np.array([np.median(err[t, confident[t]]) if confident[t].any() else np.nan for t in range(T)])
        c = lambda x: x.detach().cpu().numpy().astype(np.float64)  # noqa: E731
        return HumanFit(
            shape=np.clip(c(shape), skeleton.shape_low, skeleton.shape_high), root_pos=c(root_t), root_rot=c(axis_angle_to_matrix(root_aa)),
            pose=c(pose * dof_mask), joints=c(out.joints), body_points=c(out.body), hand_points=c(out.hands),
            reproj_px=reproj, observed=present, seconds=time.perf_counter() - t_start,
        )

    if ground is not None:
        run([root_aa, root_t, pose], config.world_iterations, False, "world refinement")
        return result()
    it1, it2, it3 = config.iterations
    run([root_aa, root_t], it1, True, "stage 1 (root)")
    if frame3d.any():  # 3D landmarks: a limb IK start (2D-only inputs start at the rest pose)
        with torch.no_grad():
            init_pose = _limb_ik(skeleton, shape.detach(), root_t.detach(), axis_angle_to_matrix(root_aa.detach()),
                                 pose.detach().cpu().numpy().astype(np.float64), np.einsum("tnj,tji->tni", body3d, Rm))
            pose.copy_(tt(_fill_gaps(init_pose, frame3d)))  # frames without 3D landmarks start in between
        run([root_aa, pose], config.ik_iterations, False, "stage 1b (pose on 3D landmarks)", use_2d=False)
    run([root_aa, root_t, pose, shape], it2, False, "stage 2 (all)")
    if it3 > 0:
        with torch.no_grad():
            est = skeleton.clamp_shape(shape).cpu().numpy()
        skeleton.relinearize(est)
        with torch.no_grad():
            shape.copy_(skeleton.base_shape)
        run([root_aa, root_t, pose, shape], it3, False, "stage 3 (shape relinearised)")

    return result()
