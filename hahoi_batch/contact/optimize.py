"""The seed paper's four-stage interaction optimisation: tau0 + contact proposals -> tau*.

1. **depth**: each frame's object position slides along its viewing ray (the coordinate a
   monocular tracker knows least), the human fixed; nearest-neighbour contact, penetration,
   temporal smoothness.
2. **object pose**: the object's full 6-DoF pose per frame, the human anchored; plus an image
   anchor that keeps the object where the camera saw it (its move across the image costs, its
   move along the ray does not).
3. **joint**: object pose, the arms' joints (upper arm, forearm, wrist) and the hand pose (PCA
   coefficients) together; contact is now the object's signed distance of the body contact
   vertices; the refined joints stay near tau0's (the keypoint fit is the human anchor).
4. **hands**: wrists and hand pose with the object fixed: SDF contact, coverage of the object's
   contact points, penetration, repulsion of hand vertices outside the contact set and the hand
   PCA prior.

Every iteration count, learning rate and weight is a field of ``stages.contact_config``; the
paper's appendix gives the defaults. Every frame is optimised at once (tensors (T, ...)); Adam
normalises each frame's parameters on its own, and its step decays linearly to a tenth over a
stage. Contact terms act on the frames of each interaction segment; the object's offsets fade
back to tau0's pose over ``blend_frames`` around the segments. Penetration acts on every frame,
on the (frame, vertex) pairs of body vertices within ``penetration_band_m`` of the object at tau0
(at most ``penetration_vertices`` vertices, the deepest first). The arms' and hands' vertices move
with the refined joints (``contact.posing``); stage 4 re-poses from stage 3's body with only the
wrists and fingers free. Loss terms are in square centimetres (``contact.losses``).

Stages 1-3 also keep the object's correction from tau0 slowly varying (``w_drift``: squared
first differences of the offsets, not of the poses). That term is not in the paper. A tracker's
error is a bias that changes slowly, and contact leaves the directions along the touched faces
unconstrained. Without the term, the correction wandered along those faces from frame to frame:
on the perturbed lift of a cylinder the object's depth error went from -4.7 cm in tau0 to +5.7
and -5.8 cm within one clip.

Three more departures from the paper, each for tau0's fingers, the least reliable part of the
hand estimate (left open they sit centimetres inside the object). Stages 1 and 2 move only the
object, so they leave the fingers out of contact and penetration (``fingers``): on a 300-frame
lift of a box the fingers' penetration alone pushed the object 11 cm along the ray, away from the
truth. Stage 3 moves the hand-pose coefficients at stage 4's rate (``lr_hand``): at the arms'
rate the fingers hardly moved, and their penetration was resolved by pushing the object instead.
And the penetration term's vertex budget is shared by the body regions in turn: deepest first
over the whole body, open fingers took every place and left palms, forearms and thighs out.

Stages 1-3 keep the object's convex hull above the floor (``w_floor``, world z = 0, where the
human stage puts it; not in the paper): tau0 keeps it there, but contacts alone pushed a pushed
box 10-20 cm into the floor on the benchmark videos.

On a GPU (``config.device``) the per-frame work outside the stages runs there too: the body's
vertices are skinned there (``contact.posed``) and the penetration band is queried there in one
batch; on the CPU the numpy versions run, which are faster there.

Shapes: T frames, F free joints, K PCA components.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from hahoi_batch.contact import losses
from hahoi_batch.contact.posed import posed_vertices, to_object_frame as posed_to_object_frame
from hahoi_batch.contact.posing import BodyPosing, matrix_to_axis_angle, with_local_rotations
from hahoi_batch.contact.proposals import HAND_REGIONS, Proposals, body_regions, to_object_frame
from hahoi_batch.fitting.skeleton import axis_angle_to_matrix
from hahoi_batch.geometry import camera, rotations as rot
from hahoi_batch.structures import ObjectTrack, Trajectory, replace

log = logging.getLogger(__name__)

CM = losses.CM2 ** 0.5  # positions enter the temporal terms in centimetres


@dataclass
class RefineReport:
    """losses: stage name -> (first, last) total loss; seconds: stage name -> wall time [s];
    vertices: body vertices the stages pose, of which ``moving`` follow the refined joints;
    pairs: (frame, vertex) pairs of the penetration term."""

    losses: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    vertices: int = 0
    moving: int = 0
    pairs: int = 0


def resolve_device(name: str) -> torch.device:
    """The torch device of ``config.device``; the CPU, with a warning, where a GPU is asked for but none is visible."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        log.warning("contact: %s requested but no GPU is visible; optimising on the CPU", name)
        return torch.device("cpu")
    return torch.device(name)


def _band(body, traj: Trajectory, sdf, band: float, limit: int, groups: np.ndarray | None = None, device="cpu",
          chunk: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """The penetration term's body vertices and the frames it looks at them in: (vertices (N,)
    within ``band`` [m] of the object in some tau0 frame, at most ``limit`` chosen by ``_choose``;
    pairs (P, 2) of (frame, index into vertices) where the vertex lies within ``band`` in that
    frame). A vertex far from the object in a frame cannot reach it within the few centimetres a
    refinement moves, so those frames are left out of its term. Every vertex of every frame is
    posed and queried on ``device`` (float64 queries, float32 distances as ``_band_reference``);
    on the CPU the numpy reference is faster and runs instead."""
    if torch.device(device).type == "cpu":
        return _band_reference(body, traj, sdf, band, limit, groups)
    return _band_torch(body, traj, sdf, band, limit, groups, device, chunk)


def _choose(nearest: np.ndarray, band: float, limit: int, groups: np.ndarray | None) -> np.ndarray:
    """(N,) sorted vertex indices: those whose ``nearest`` (V,) signed distance [m] is below
    ``band``, at most ``limit``, the deepest first within each of the vertices' ``groups`` (V,)
    int (body regions) and the groups taking turns: the first of every group, then the second
    ... . A hand's open fingers lie deepest and number in the thousands; deepest first over the
    whole body, they took every place and left the palms, forearms and thighs out of the term."""
    near = np.flatnonzero(nearest < band)
    order = near[np.argsort(nearest[near], kind="stable")]  # deepest first
    if groups is not None and len(order) > limit:
        g = np.asarray(groups)[order]
        rank = np.empty(len(order), np.int64)  # place of each vertex within its group
        for k in np.unique(g):
            rank[g == k] = np.arange(int((g == k).sum()))
        order = order[np.lexsort((np.arange(len(order)), rank))]  # by rank, then depth
    return np.sort(order[:limit])


def _band_torch(body, traj: Trajectory, sdf, band: float, limit: int, groups, device, chunk: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """``_band`` on a torch device, ``chunk`` frames at a time."""
    b, T = traj.body, traj.num_frames
    dist = None
    for s in range(0, T, chunk):
        sl = slice(s, min(T, s + chunk))
        v = posed_vertices(body, b, frames=sl, device=device)
        d = sdf.query(posed_to_object_frame(v, traj.object.pos[sl], traj.object.quat[sl])).float()
        if dist is None:
            dist = torch.empty((T, d.shape[1]), dtype=torch.float32, device=device)  # (T, V) [m]
        dist[sl] = d
    ids = _choose(dist.min(0).values.cpu().numpy(), band, limit, groups)
    t, k = torch.nonzero(dist[:, torch.as_tensor(ids, device=device)] < band, as_tuple=True)
    return ids, np.stack([t.cpu().numpy(), k.cpu().numpy()], 1)


def _band_reference(body, traj: Trajectory, sdf, band: float, limit: int, groups=None) -> tuple[np.ndarray, np.ndarray]:
    """``_band`` in numpy, 32 frames at a time through the body model (the plain version ``_band`` replaces)."""
    b = traj.body
    T = traj.num_frames
    dist = []
    for s in range(0, T, 32):
        sl = slice(s, min(T, s + 32))
        v = body.forward(b.shape, b.root_pos[sl], b.joint_rot[sl], with_vertices=True).vertices
        dist.append(sdf.query_reference(to_object_frame(v, traj, sl)).astype(np.float32))
    dist = np.concatenate(dist)  # (T, V)
    ids = _choose(dist.min(0), band, limit, groups)
    t, k = np.nonzero(dist[:, ids] < band)
    return ids, np.stack([t, k], 1)


def _hull_vertices(vertices: np.ndarray) -> np.ndarray:
    """(H, 3) the vertices of the convex hull of ``vertices`` (V, 3) (all of them when there is none: a flat or tiny mesh)."""
    try:
        from scipy.spatial import ConvexHull

        return vertices[ConvexHull(vertices).vertices]
    except Exception:  # degenerate (coplanar, fewer than 4 points): every vertex
        return vertices


def _to_world(points: torch.Tensor, p: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Object-frame points (M, 3) at poses p (T, 3), R (T, 3, 3) -> world (T, M, 3)."""
    return (R[:, None] * points[None, :, None, :]).sum(-1) + p[:, None]


class _Scene:
    """Everything the four stages share: constants of tau0 and the free parameters' layout."""

    def __init__(self, body, traj: Trajectory, mesh, proposals: Proposals, sdf, priors, config, device):
        self.body, self.traj, self.config = body, traj, config
        self.device = device
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=device)  # noqa: E731
        T = self.num_frames = traj.num_frames
        self.sdf = sdf
        self.p0 = t(traj.object.pos)
        self.R0 = t(rot.to_matrix(rot.normalize(traj.object.quat.astype(np.float64))))
        ray = traj.object.pos.astype(np.float64) - camera.centres(traj.camera.world_to_camera)
        self.ray = t(ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9))
        step = max(1, len(mesh.vertices) // 64)
        self.anchor_points = t(np.asarray(mesh.vertices, np.float64)[::step])  # (A, 3) object frame
        # the lowest point of the object in any pose is a vertex of its convex hull
        self.hull_points = t(_hull_vertices(np.asarray(mesh.vertices, np.float64)))  # (H, 3) object frame
        # the object's radius [cm]: a turn of omega [rad] moves its surface about omega * radius
        self.radius_cm = float(np.linalg.norm(np.asarray(mesh.vertices, np.float64), axis=1).max()) * CM

        # Free joints: the arms (upper arm, forearm per side), the wrists, then the fingers of each hand.
        rig = body.fit_rig()
        self.arms = np.concatenate([rig.upper_arms, rig.forearms]).astype(np.int64)
        self.wrists = np.asarray(rig.hand_joints[:, 0], np.int64)
        self.priors = priors
        self.n_wrist = len(self.wrists)

        # Body vertices: contact sets, hands, and everything near the object at tau0.
        regions = body_regions(body)
        hands = np.concatenate([regions[r][:: max(1, len(regions[r]) // 80)] for r in HAND_REGIONS if r in regions])
        contact = np.concatenate([s.body_vertices for s in proposals.segments]) if proposals.segments else np.zeros(0, np.int64)
        groups = np.full(len(body.part_of_vertex()), -1, np.int64)  # body regions; -1: none
        for k, r in enumerate(regions):
            groups[regions[r]] = k
        band, pairs = _band(body, traj, sdf, config.penetration_band_m, config.penetration_vertices, groups, device)
        ids = np.unique(np.concatenate([band, hands, contact]).astype(np.int64))
        self.ids = ids
        col = {int(v): k for k, v in enumerate(ids)}
        band_cols = np.array([col[int(v)] for v in band], dtype=np.int64)
        self.pen_frames = torch.as_tensor(pairs[:, 0], dtype=torch.long, device=device)  # (P,)
        self.band_cols = torch.as_tensor(band_cols, dtype=torch.long, device=device)  # (B,)
        self.pen_cols = torch.as_tensor(band_cols[pairs[:, 1]], dtype=torch.long, device=device)  # (P,)
        self.hand_cols = torch.as_tensor([col[int(v)] for v in hands], dtype=torch.long, device=device)
        in_contact = np.zeros(len(ids), bool)
        in_contact[[col[int(v)] for v in contact]] = True
        self.non_contact_hand_cols = torch.as_tensor([col[int(v)] for v in hands if not in_contact[col[int(v)]]], dtype=torch.long, device=device)

        self.pose_from(traj.body, arms=True)

        # The object moves where contacts say so: 1 on a segment's frames, fading to 0 over
        # ``blend_frames`` around it; elsewhere tau0's tracked pose stands.
        inside = proposals.frames(T)
        gap = np.full(T, np.inf)
        for k in np.flatnonzero(inside):
            gap = np.minimum(gap, np.abs(np.arange(T) - k))
        u = np.clip(gap / max(1, config.blend_frames + 1), 0.0, 1.0)
        self.reach = t(0.5 * (1.0 + np.cos(np.pi * u)))  # a cosine ramp: no kink for the object's acceleration

        # Contact segments as index tensors into the vertex table.
        self.segments = []
        for s in proposals.segments:
            cols = torch.as_tensor([col[int(v)] for v in s.body_vertices], dtype=torch.long, device=device)
            self.segments.append((slice(s.start, s.end), cols, t(s.object_points)))

        # Stages 1 and 2 move only the object, so tau0's fingers there are fixed evidence, and the
        # least reliable there is: fingers left open or clenched sit centimetres inside or off the
        # object, and their penetration alone pushed it along the ray by more than tau0's error.
        # Without ``fingers`` those stages see the segments' other vertices, the object points
        # nearest to them, and the penetration of everything but the fingers.
        finger_ids = np.concatenate([regions[r] for r in ("left_fingers", "right_fingers") if r in regions] or [np.zeros(0, np.int64)])
        is_finger = np.isin(ids, finger_ids)
        self.rigid_segments = [seg for seg in (self._without(seg, is_finger) for seg in self.segments) if seg is not None]
        rigid = torch.as_tensor(~is_finger[band_cols[pairs[:, 1]]], device=device)
        self.rigid_pen_frames, self.rigid_pen_cols = self.pen_frames[rigid], self.pen_cols[rigid]

    def _without(self, segment, is_finger: np.ndarray):
        """A segment (frames, vertex columns, object points) without its finger columns and the
        object points nearest to them at tau0 (over up to 8 of its frames); None when only
        fingers are left out of it."""
        sl, cols, pts = segment
        finger = torch.as_tensor(is_finger, device=cols.device)[cols]
        if not bool(finger.any()):
            return segment
        if bool(finger.all()):
            return None
        frames = np.unique(np.linspace(sl.start, sl.stop - 1, min(8, sl.stop - sl.start)).round().astype(int))
        f = torch.as_tensor(frames, device=cols.device)
        local = torch.bmm(self.v0[f][:, cols] - self.p0[f, None], self.R0[f])  # (F, C, 3) object frame
        nearest = torch.cdist(pts, local.reshape(-1, 3)).argmin(1) % len(cols)  # (M,) column of each point's nearest vertex
        keep = ~finger[nearest]
        return sl, cols[~finger], pts[keep] if bool(keep.any()) else pts

    def pose_from(self, track, arms: bool) -> None:
        """Pose the vertex table from ``track`` (a ``BodyTrack``) with the free joints: the arms
        (when ``arms``), the wrists and the fingers. Stage 4 re-poses from stage 3's result without
        the arms, so only the vertices below the wrists move there."""
        body, device = self.body, self.device
        self.n_arm = len(self.arms) if arms else 0
        fingers = [np.asarray(p.joints, np.int64) for p in self.priors]
        self.free = np.concatenate([self.arms[: self.n_arm], self.wrists, *fingers])
        self.finger_slices, at = [], self.n_arm + self.n_wrist
        for f in fingers:
            self.finger_slices.append(slice(at, at + len(f)))
            at += len(f)
        # the vertices that follow the free joints: those skinned to a joint at or below one
        parents = np.asarray(body.parents)
        moved = np.zeros(len(parents), bool)
        moved[self.free] = True
        for j in range(1, len(parents)):
            moved[j] |= moved[parents[j]]
        ids = self.ids
        moving = moved[body.rest(track.shape).skin_indices[ids]].any(1)
        self.v0 = posed_vertices(body, track, ids, device=device)  # (T, N, 3)
        self.moving_cols = torch.as_tensor(np.flatnonzero(moving), dtype=torch.long, device=device)
        self.posing = BodyPosing(body, track, self.free, ids[moving], device=device,
                                 vertices0=self.v0[:, self.moving_cols].cpu().numpy())
        self.finger_aa0 = [matrix_to_axis_angle(self.posing.free_local0[:, sl]) for sl in self.finger_slices]
        self.coeffs0 = [torch.as_tensor(p.encode(a.cpu().numpy()), dtype=torch.float32, device=device)
                        for p, a in zip(self.priors, self.finger_aa0)]

    # --- the pieces every stage evaluates -------------------------------------------------------

    def pose(self, trans: torch.Tensor, omega: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Object (positions (T, 3), rotations (T, 3, 3)) for per-frame offsets, faded out away from the segments."""
        return self.p0 + self.reach[:, None] * trans, self.R0 @ axis_angle_to_matrix(self.reach[:, None] * omega)

    def _local(self, arm_aa, wrist_aa, coeffs) -> torch.Tensor:
        """(T, F, 3, 3) local rotations of the free joints: arm / wrist turns (T, F', 3) [rad] after
        the posed track's, fingers from the hand PCA coefficients (T, K) per hand."""
        local = [self.posing.rotations(wrist_aa, slice(self.n_arm, self.n_arm + self.n_wrist))]
        if self.n_arm:
            local.insert(0, self.posing.rotations(arm_aa, slice(0, self.n_arm)))
        for prior, aa0, c, c0 in zip(self.priors, self.finger_aa0, coeffs, self.coeffs0):
            local.append(axis_angle_to_matrix(aa0 + prior.decode(c) - prior.decode(c0)))
        return torch.cat(local, 1)

    def body_vertices(self, arm_aa, wrist_aa, coeffs) -> tuple[torch.Tensor, torch.Tensor]:
        """(vertices (T, N, 3), joints (T, J, 3)) of the vertex table (see ``_local``)."""
        moved, joints = self.posing.forward(self._local(arm_aa, wrist_aa, coeffs))
        return self.v0.index_copy(1, self.moving_cols, moved), joints

    def local_rotations(self, arm_aa, wrist_aa, coeffs) -> np.ndarray:
        """(T, F, 3, 3) final local rotations of the free joints."""
        with torch.no_grad():
            return self._local(arm_aa, wrist_aa, coeffs).cpu().numpy()

    def signed(self, v: torch.Tensor, p: torch.Tensor, R: torch.Tensor, cols: torch.Tensor | None = None,
               base: torch.Tensor | None = None) -> torch.Tensor:
        """The object's signed distance [m] of the vertex table (T, N, 3) at poses p (T, 3), R (T, 3, 3):
        (T, N). One transform and one grid query per iteration, shared by the contact,
        penetration and repulsion terms (their vertex sets together cover the table). ``cols``:
        query only these columns and take the others from ``base`` (T, N) (default 0), for
        stages in which the rest cannot change or is not used."""
        if cols is None:
            return self.sdf.query(torch.bmm(v - p[:, None], R))  # row vectors: (v - p)^T R = (R^T (v - p))^T
        d = self.sdf.query(torch.bmm(v[:, cols] - p[:, None], R))
        return (v.new_zeros(v.shape[:2]) if base is None else base).index_copy(1, cols, d)

    def contact_nn(self, v, p, R, segments=None) -> torch.Tensor:
        total = v.new_zeros(())
        for sl, cols, pts in self.segments if segments is None else segments:
            obj = _to_world(pts, p[sl], R[sl])
            total = total + losses.chamfer_contact(v[sl][:, cols], obj)
        return total

    def contact_sdf(self, d: torch.Tensor) -> torch.Tensor:
        """SDF contact of each segment's body vertices; d: ``signed`` (T, N)."""
        total = d.new_zeros(())
        for sl, cols, _ in self.segments:
            total = total + losses.sdf_contact(d[sl][:, cols])
        return total

    def coverage(self, v, p, R) -> torch.Tensor:
        total = v.new_zeros(())
        for sl, _, pts in self.segments:
            obj = _to_world(pts, p[sl], R[sl])
            total = total + losses.coverage(obj, v[sl][:, self.hand_cols])
        return total

    def penetration(self, d: torch.Tensor, rigid: bool = False) -> torch.Tensor:
        """Sum over the (frame, vertex) pairs of max(0, -sdf)^2 per frame, averaged over frames [cm^2];
        d: ``signed`` (T, N); ``rigid``: the pairs of stages 1 and 2 without ``fingers``."""
        frames, cols = (self.rigid_pen_frames, self.rigid_pen_cols) if rigid else (self.pen_frames, self.pen_cols)
        return losses.penetration(d[frames, cols][None]) * (1.0 / self.num_frames)

    def drift(self, trans: torch.Tensor, omega: torch.Tensor | None = None) -> torch.Tensor:
        """How fast the object's correction changes [cm^2 per frame^2]: its offsets (T, 3) [m] and
        turns (T, 3) [rad], the turns as the surface moves at the object's radius."""
        out = losses.drift(trans, CM)
        return out if omega is None else out + losses.drift(omega, self.radius_cm)

    def floor(self, p, R) -> torch.Tensor:
        """The object below the floor (world z = 0, where the human stage puts it) [cm^2]: tau0
        keeps it above, and contacts alone would push a pushed box or a chair into it."""
        return losses.floor(_to_world(self.hull_points, p, R)[..., 2])

    def anchor(self, p, R) -> torch.Tensor:
        x = _to_world(self.anchor_points, p, R)
        x0 = _to_world(self.anchor_points, self.p0, self.R0)
        return losses.image_plane(x - x0, self.ray)


def _adam(groups, iterations: int, closure, name: str, report: RefineReport) -> None:
    """Run Adam on ``groups`` (torch param groups) for ``iterations``; ``closure()`` -> loss."""
    t0 = time.perf_counter()
    opt = torch.optim.Adam(groups)
    # the step size decays linearly to a tenth: each frame's parameters settle instead of
    # oscillating about their optimum (Adam's steps do not shrink with the gradient)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0 - 0.9 * i / max(1, iterations))
    first = last = None
    for _ in range(iterations):
        opt.zero_grad(set_to_none=True)
        loss = closure()
        loss.backward()
        opt.step()
        sched.step()
        last = float(loss.detach())
        first = last if first is None else first
    report.losses[name] = (first, last)
    report.seconds[name] = time.perf_counter() - t0


def refine(body, traj: Trajectory, mesh, proposals: Proposals, sdf, priors, config) -> tuple[Trajectory, RefineReport]:
    """tau* from tau0 (``traj``, kind kinematic) and the proposals; ``config``: a
    ``stages.contact_config.ContactConfig``; ``sdf``: the object's ``SDFGrid``; ``priors``: the
    (left, right) ``bodies.hand_prior.HandPrior``. Returns the refined trajectory (object poses,
    arm / wrist / finger rotations; everything else as tau0's) and the report."""
    device = resolve_device(config.device)
    if config.threads:
        torch.set_num_threads(config.threads)
    report = RefineReport()
    T = traj.num_frames
    if not proposals.segments or T < 1:
        return traj, report
    sdf = sdf.to(device) if hasattr(sdf, "to") else sdf
    scene = _Scene(body, traj, mesh, proposals, sdf, priors, config, device)
    report.vertices, report.moving, report.pairs = len(scene.ids), int(len(scene.moving_cols)), int(len(scene.pen_frames))
    z = lambda *shape: torch.zeros(*shape, device=device, requires_grad=True)  # noqa: E731
    v_fixed = scene.v0
    R_fixed = scene.R0

    # 1. depth along the viewing ray.
    c = config.depth
    depth = z(T)

    def stage1():
        p = scene.p0 + (scene.reach * depth)[:, None] * scene.ray
        return (c.w_contact * scene.contact_nn(v_fixed, p, R_fixed, None if c.fingers else scene.rigid_segments)
                + c.w_penetration * scene.penetration(scene.signed(v_fixed, p, R_fixed, scene.band_cols), rigid=not c.fingers)
                + c.w_temporal * losses.temporal(p, CM) + c.w_drift * scene.drift(depth[:, None]) + c.w_floor * scene.floor(p, R_fixed))

    _adam([{"params": [depth], "lr": c.lr}], c.iterations, stage1, "depth", report)

    # 2. full object pose, the human anchored.
    c = config.object_pose
    trans = ((scene.reach * depth.detach())[:, None] * scene.ray).clone().requires_grad_(True)
    omega = z(T, 3)

    def stage2():
        p, R = scene.pose(trans, omega)
        return (c.w_contact * scene.contact_nn(v_fixed, p, R, None if c.fingers else scene.rigid_segments)
                + c.w_penetration * scene.penetration(scene.signed(v_fixed, p, R, scene.band_cols), rigid=not c.fingers)
                + c.w_temporal_trans * losses.temporal(p, CM) + c.w_temporal_rot * losses.temporal(R) + c.w_anchor * scene.anchor(p, R)
                + c.w_drift * scene.drift(trans, omega) + c.w_floor * scene.floor(p, R))

    _adam([{"params": [trans], "lr": c.lr_trans}, {"params": [omega], "lr": c.lr_rot}], c.iterations, stage2, "object_pose", report)

    # 3. object, arms and hands together.
    c = config.joint
    arm_aa, wrist_aa = z(T, scene.n_arm, 3), z(T, scene.n_wrist, 3)
    coeffs = [c0.clone().requires_grad_(True) for c0 in scene.coeffs0]
    watched = torch.as_tensor(np.concatenate([scene.arms, scene.wrists]), device=device)
    j0 = torch.as_tensor(traj.body.joint_pos, dtype=torch.float32, device=device)[:, watched]

    def stage3():
        p, R = scene.pose(trans, omega)
        v, joints = scene.body_vertices(arm_aa, wrist_aa, coeffs)
        jw = joints[:, watched]
        d = scene.signed(v, p, R)
        return (c.w_contact * scene.contact_sdf(d) + c.w_penetration * scene.penetration(d)
                + c.w_temporal_trans * losses.temporal(p, CM) + c.w_temporal_rot * losses.temporal(R) + c.w_anchor * scene.anchor(p, R)
                + c.w_drift * scene.drift(trans, omega) + c.w_floor * scene.floor(p, R) + c.w_body_anchor * losses.CM2 * ((jw - j0) ** 2).sum(-1).mean() + c.w_body_temporal * losses.temporal(jw, CM))

    _adam([{"params": [trans], "lr": c.lr_trans}, {"params": [omega], "lr": c.lr_rot},
           {"params": [arm_aa, wrist_aa], "lr": c.lr_body}, {"params": coeffs, "lr": c.lr_hand}], c.iterations, stage3, "joint", report)

    # 4. hands and wrists, the object fixed: re-posed from stage 3's body, so only the hands move.
    c = config.hands
    with torch.no_grad():
        p_fixed, R_obj = scene.pose(trans, omega)
    body3 = with_local_rotations(traj.body, body, scene.free, scene.local_rotations(arm_aa, wrist_aa, coeffs))
    scene.pose_from(body3, arms=False)
    wrist_aa = z(T, scene.n_wrist, 3)
    coeffs = [c0.clone().requires_grad_(True) for c0 in scene.coeffs0]
    stdev = [torch.as_tensor(np.asarray(pr.stdev, np.float32), device=device) for pr in priors]

    with torch.no_grad():
        d_fixed = scene.signed(scene.v0, p_fixed, R_obj)  # the vertices that do not follow the hands keep theirs

    def stage4():
        v, _ = scene.body_vertices(None, wrist_aa, coeffs)
        d = scene.signed(v, p_fixed, R_obj, scene.moving_cols, d_fixed)
        loss = (c.w_contact * scene.contact_sdf(d) + c.w_coverage * scene.coverage(v, p_fixed, R_obj)
                + c.w_penetration * scene.penetration(d)
                + c.w_temporal * (losses.temporal(wrist_aa) + sum(losses.temporal(k) for k in coeffs)))
        if len(scene.non_contact_hand_cols):
            loss = loss + c.w_repulsion * losses.repulsion(d[:, scene.non_contact_hand_cols], c.repulsion_m)
        return loss + c.w_pca * sum(losses.pca_prior(k, s) for k, s in zip(coeffs, stdev))

    _adam([{"params": [wrist_aa, *coeffs], "lr": c.lr}], c.iterations, stage4, "hands", report)

    # tau*: the refined object poses and joint rotations, everything else as tau0's.
    new_body = with_local_rotations(body3, body, scene.free, scene.local_rotations(None, wrist_aa, coeffs))
    quat = rot.normalize(rot.from_matrix(R_obj.cpu().numpy().astype(np.float64))).astype(np.float32)
    new_obj = ObjectTrack(pos=p_fixed.cpu().numpy().astype(np.float32), quat=quat, health=traj.object.health, mode=traj.object.mode)
    return replace(traj, body=new_body, object=new_obj), report
