"""Contact proposals: which body vertices touch which object points, in which frames.

A proposal is a list of interaction **segments** (frame ranges), each with the body **regions**
in contact (palms, fingers, forearms, chest, pelvis, thighs, feet: ``body_regions``), the body
vertices of those regions that face the object and the object surface points they touch
(object frame). The contact optimisation pulls exactly these together.

The embedded default (``from_evidence``) reads the evidence in tau0:

* **proximity**: a region touches the object in a frame when one of its vertices lies within
  ``near_m`` of the surface (the object's signed-distance grid);
* **image overlap**: a hand whose keypoints project onto the object's projected surface is on the
  object in the image even where tau0 placed the object at a wrong depth; it proposes a contact
  up to ``reach_m`` away;
* **motion**: a hand that moves with a moving object (speed above ``moving_m_s``, relative speed
  below half the object's plus ``moving_m_s``) holds it, also up to ``reach_m`` away; image
  overlap counts only for a hand that moves with the object too (an approaching hand does not);
* **support from below**: the pelvis and thighs propose a contact with an object they sit on
  (their nearest vertex over an upward-facing surface, within ``reach_m``, moving with it).

A region's contact vertices are its skin layer that faces the object: the vertices within
``facing_m`` of the region's nearest one (median over the segment), whatever tau0's offset.

Forearms, chest, pelvis and thighs need proximity and no sliding against the object; feet touch
the floor beside objects all the time, so a foot proposes a contact only when it moves the
object. Each group of regions (``GROUPS``: a hand with its forearm, the seat, a foot, the chest)
makes its own segments.

Runs of evidence shorter than ``min_frames`` are dropped and gaps up to ``max_gap`` frames closed.
``from_precomputed`` reads the same structure from an InteractVLM-style contact file
(``perception.precomputed_contacts``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hahoi_batch.contact.posed import posed_vertices, to_object_frame as posed_to_object_frame
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.camera import project
from hahoi_batch.structures import ObjectMesh, Trajectory

HAND_REGIONS = ("left_palm", "left_fingers", "right_palm", "right_fingers")
SUPPORT_REGIONS = ("pelvis", "left_thigh", "right_thigh")
REGIONS = HAND_REGIONS + ("left_forearm", "right_forearm", "chest") + SUPPORT_REGIONS + ("left_foot", "right_foot")
"""Body regions a contact can be proposed on, from the body model's part segmentation."""

_FINGER_WORDS = ("finger", "thumb", "index", "middle", "ring", "pinky")
_PART_OF_REGION = {"left_forearm": "left_forearm", "right_forearm": "right_forearm", "chest": "torso", "pelvis": "pelvis",
                   "left_thigh": "left_thigh", "right_thigh": "right_thigh", "left_foot": "left_foot", "right_foot": "right_foot"}


@dataclass
class Segment:
    """One interaction segment.

    start, end: frames [start, end); regions: body regions in contact; body_vertices: (N,) int
    body vertex indices in contact (the regions' vertices that face the object); object_points:
    (M, 3) float32 object-frame surface points they touch [m]; evidence: share of the segment's
    frames each cue was seen in (``proximity``, ``overlap``, ``motion``, ``support``).
    """

    start: int
    end: int
    regions: tuple[str, ...]
    body_vertices: np.ndarray
    object_points: np.ndarray
    evidence: dict = field(default_factory=dict)


@dataclass
class Proposals:
    """segments: in frame order, non-overlapping; source: ``evidence`` or the contact file's path."""

    segments: list[Segment]
    source: str = "evidence"

    def frames(self, num_frames: int) -> np.ndarray:
        """(T,) bool: the frame lies in a segment."""
        out = np.zeros(num_frames, bool)
        for s in self.segments:
            out[s.start:s.end] = True
        return out


def body_regions(body) -> dict[str, np.ndarray]:
    """Region name -> (N,) int vertex indices, from the model's contact parts (a vertex's part is
    that of its strongest skinning bone) and, for the hands, the bone names (finger bones make
    the fingers, the wrist and metacarpals the palm). Regions the model lacks are left out."""
    parts = list(body.contact_parts)
    part = np.asarray(body.part_of_vertex())
    rest = body.rest(body.default_shape())
    bone = rest.skin_indices[np.arange(len(part)), np.argmax(rest.skin_weights, axis=1)]
    finger_bone = np.array([any(w in n.lower() for w in _FINGER_WORDS) for n in body.joint_names])
    out = {}
    for side in ("left", "right"):
        if f"{side}_hand" in parts:
            hand = part == parts.index(f"{side}_hand")
            out[f"{side}_palm"] = np.flatnonzero(hand & ~finger_bone[bone])
            out[f"{side}_fingers"] = np.flatnonzero(hand & finger_bone[bone])
    for region, name in _PART_OF_REGION.items():
        if name in parts:
            out[region] = np.flatnonzero(part == parts.index(name))
    return {k: v for k, v in out.items() if len(v)}


def _runs(active: np.ndarray, min_frames: int, max_gap: int) -> list[tuple[int, int]]:
    """[start, end) runs of ``active`` after closing gaps <= max_gap and dropping runs < min_frames."""
    a = np.asarray(active, bool).copy()
    idx = np.flatnonzero(a)
    for i, j in zip(idx[:-1], idx[1:]):
        if 1 < j - i <= max_gap + 1:
            a[i:j] = True
    edges = np.flatnonzero(np.diff(np.concatenate([[0], a.astype(np.int8), [0]])))
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2]) if e - s >= min_frames]


def to_object_frame(points: np.ndarray, traj: Trajectory, frames=slice(None)) -> np.ndarray:
    """World points (T', N, 3) of ``frames`` -> object frame: R^T (x - p)."""
    q = traj.object.quat[frames].astype(np.float64)
    p = traj.object.pos[frames].astype(np.float64)
    return rot.rotate(rot.conjugate(q)[:, None], np.asarray(points, np.float64) - p[:, None])


def object_distances_reference(vertices: np.ndarray, traj: Trajectory, sdf) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (T, N, 3) of every frame -> (object-frame positions (T, N, 3) float64 [m],
    the grid's signed distances there (T, N) float64 [m]), in numpy."""
    local = to_object_frame(vertices, traj)
    return local, sdf.query_reference(local)


def object_distances(vertices: torch.Tensor, traj: Trajectory, sdf) -> tuple[np.ndarray, np.ndarray]:
    """``object_distances_reference`` on the vertices' torch device (float64, one batch)."""
    local = posed_to_object_frame(vertices, traj.object.pos, traj.object.quat)
    return local.cpu().numpy(), sdf.query(local).cpu().numpy()


def _project(points: np.ndarray, traj: Trajectory) -> np.ndarray:
    """World points (T, N, 3) -> pixels (T, N, 2) of the trajectory's camera (behind it: nan)."""
    uv, z = project(points, traj.camera)
    return np.where((z > 1e-6)[..., None], uv, np.nan)


class Evidence:
    """The per-frame distances, overlaps and motions ``from_evidence`` and the contact file's
    reader share. sdf: ``geometry.sdf_grid.SDFGrid`` of the object; samples: (M, 3) object-frame
    surface points."""

    def __init__(self, body, traj: Trajectory, mesh: ObjectMesh, sdf, samples: np.ndarray, regions: dict[str, np.ndarray],
                 per_region: int = 200, device="cpu"):
        """``body`` may be a ``contact.posed.DeviceBody``; ``device``: where the per-frame work runs."""
        self.traj, self.samples, self.regions = traj, samples, regions
        self.device = torch.device(device)
        self.sub = {r: v[:: max(1, len(v) // per_region)] for r, v in regions.items()}
        ids = np.unique(np.concatenate(list(self.sub.values())))
        self._col = {int(v): k for k, v in enumerate(ids)}
        v = posed_vertices(body, traj.body, ids, device=self.device)
        self.vertices = v.cpu().numpy()  # (T, n, 3) float32 world [m]
        # (T, n, 3) float64 object frame [m], (T, n) signed distance [m]
        self.local, self.distance = (object_distances_reference(self.vertices, traj, sdf) if self.device.type == "cpu"  # numpy is faster there
                                     else object_distances(v, traj, sdf))

    def segment_pose(self, body, start: int, end: int) -> np.ndarray:
        """(F, V, 3) object-frame positions of every body vertex on up to 8 frames spread over
        [start, end), the frames the contact sets of a segment are chosen on."""
        traj = self.traj
        frames = np.unique(np.linspace(start, end - 1, min(8, end - start)).round().astype(int))
        b = traj.body
        v = body.forward(b.shape, b.root_pos[frames], b.joint_rot[frames], with_vertices=True).vertices
        return to_object_frame(v, traj, frames)

    def columns(self, region: str) -> np.ndarray:
        return np.array([self._col[int(v)] for v in self.sub[region]])

    def region_distance(self, region: str) -> np.ndarray:
        """(T,) nearest signed distance of the region's (subsampled) vertices [m]."""
        return self.distance[:, self.columns(region)].min(1)

    def overlap(self, side: int, overlap_px: float) -> np.ndarray:
        """(T,) bool: a keypoint of hand ``side`` (0 left, 1 right) projects onto the object."""
        traj = self.traj
        q, p = traj.object.quat.astype(np.float64), traj.object.pos.astype(np.float64)
        pts = rot.rotate(q[:, None], self.samples[None].astype(np.float64)) + p[:, None]
        uv_o = _project(pts, traj)
        uv_h = _project(traj.body.hand_pos[:, side].astype(np.float64), traj)
        tol = overlap_px * float(np.hypot(traj.camera.width, traj.camera.height))
        return overlap_frames(uv_h, uv_o, tol, self.device)

    def object_speed(self, fps: float) -> np.ndarray:
        """(T,) object speed [m/s]."""
        if self.traj.num_frames < 2:
            return np.zeros(self.traj.num_frames)
        return np.linalg.norm(np.gradient(self.traj.object.pos.astype(np.float64), axis=0) * fps, axis=1)

    def together(self, track: np.ndarray, fps: float, moving_m_s: float) -> np.ndarray:
        """(T,) bool: the point track (T, 3) moves with the object (relative speed below half the
        object's speed plus ``moving_m_s``), as a hand on it or a seat under it does."""
        if self.traj.num_frames < 2:
            return np.ones(self.traj.num_frames, bool)
        vo = np.gradient(self.traj.object.pos.astype(np.float64), axis=0) * fps
        vh = np.gradient(np.asarray(track, np.float64), axis=0) * fps
        return np.linalg.norm(vh - vo, axis=1) < 0.5 * self.object_speed(fps) + moving_m_s


def overlap_frames_reference(uv_h: np.ndarray, uv_o: np.ndarray, tol: float) -> np.ndarray:
    """(T,) bool: some finite hand pixel (uv_h (T, H, 2)) lies within ``tol`` [px] of some finite
    object pixel (uv_o (T, M, 2)) of the same frame; the plain per-frame loop ``overlap_frames``
    replaces."""
    out = np.zeros(len(uv_h), bool)
    for t in range(len(uv_h)):
        o, h = uv_o[t][np.isfinite(uv_o[t]).all(1)], uv_h[t][np.isfinite(uv_h[t]).all(1)]
        if len(o) and len(h):
            out[t] = (np.linalg.norm(h[:, None] - o[None], axis=-1).min() < tol)
    return out


def overlap_frames(uv_h: np.ndarray, uv_o: np.ndarray, tol: float, device="cpu", chunk: int = 128) -> np.ndarray:
    """``overlap_frames_reference`` batched over frames on ``device`` (float64): a pair counts when
    both pixels are finite and their distance is below ``tol``."""
    h = torch.as_tensor(np.asarray(uv_h, np.float64), device=device)
    o = torch.as_tensor(np.asarray(uv_o, np.float64), device=device)
    out = torch.zeros(len(h), dtype=torch.bool, device=device)
    for s in range(0, len(h), chunk):
        hs, os_ = h[s:s + chunk], o[s:s + chunk]
        d = torch.linalg.vector_norm(hs[:, :, None] - os_[:, None], dim=-1)  # (t, H, M) [px]; nan where a pixel is
        out[s:s + chunk] = (d < tol).flatten(1).any(1)  # nan compares False, as the reference's finite filter
    return out.cpu().numpy()


def _normal(sdf, points: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """(N, 3) unit outward normals of the SDF at object-frame points (central differences)."""
    g = np.stack([sdf.query_reference(points + h * e) - sdf.query_reference(points - h * e) for e in np.eye(3)], -1)
    return g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-12)


def _facing(local: np.ndarray, region_vertices: np.ndarray, layer: float, cap: int, sdf) -> np.ndarray:
    """The vertices of a region that face the object over a segment (``local``: the segment's
    ``Evidence.segment_pose``): those whose median signed distance lies within ``layer`` [m] of the
    region's nearest (the skin layer that touches, whatever tau0's offset of the whole region); at
    most ``cap``, evenly subsampled."""
    d = np.median(sdf.query_reference(local[:, region_vertices]), axis=0)
    keep = np.sort(region_vertices[d <= d.min() + layer])
    return keep[np.linspace(0, len(keep) - 1, min(cap, len(keep))).round().astype(int)] if len(keep) > cap else keep


def _object_points(local: np.ndarray, vertices: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """The object surface ``samples`` nearest to the body contact ``vertices`` over a segment
    (``local`` as in ``_facing``)."""
    pts = local[:, vertices].reshape(-1, 3)
    s = samples.astype(np.float64)
    nearest = np.concatenate([np.argmin(((pts[i:i + 512, None] - s[None]) ** 2).sum(-1), axis=1) for i in range(0, len(pts), 512)])
    return samples[np.unique(nearest)].astype(np.float32)


GROUPS = (("left_palm", "left_fingers", "left_forearm"), ("right_palm", "right_fingers", "right_forearm"), ("chest",),
          SUPPORT_REGIONS, ("left_foot",), ("right_foot",))
"""Regions whose contacts form one segment together (a hand with its forearm, the seat, ...):
each group's evidence makes its own segments, so a hand's grasp and a seat contact need not
start and end together."""


def _segments(active: dict[str, np.ndarray], cues: dict[str, dict[str, np.ndarray]], evidence: Evidence, body, sdf, config,
              regions: dict[str, np.ndarray]) -> list[Segment]:
    out = []
    for group in GROUPS:
        names_in = [r for r in group if r in active]
        if not names_in:
            continue
        any_active = np.any([active[r] for r in names_in], axis=0)
        for start, end in _runs(any_active, config.min_frames, config.max_gap):
            names = tuple(r for r in names_in if active[r][start:end].sum() >= min(config.min_frames, end - start))
            if not names:
                continue
            local = evidence.segment_pose(body, start, end)
            verts = np.concatenate([_facing(local, regions[r], config.facing_m, config.max_body_vertices, sdf) for r in names])
            ev = {cue: float(np.mean(np.any([c[r][start:end] for r in names if r in c], axis=0))) if any(r in c for r in names) else 0.0
                  for cue, c in cues.items()}
            pts = _object_points(local, verts, evidence.samples)
            if len(pts) > config.max_object_points:
                pts = pts[np.linspace(0, len(pts) - 1, config.max_object_points).round().astype(int)]
            out.append(Segment(start, end, names, verts.astype(np.int64), pts, ev))
    return sorted(out, key=lambda seg: (seg.start, seg.end))


def from_evidence(body, traj: Trajectory, mesh: ObjectMesh, sdf, fps: float, config, seed: int = 0, device="cpu") -> Proposals:
    """Proposals from tau0 (``config``: ``stages.contact_config.ProposalConfig``; ``sdf``: the
    object's ``SDFGrid``; ``device``: the torch device of the per-frame evidence)."""
    from hahoi_batch.geometry.metrics import sample_surface

    regions = body_regions(body)
    samples = sample_surface(mesh.vertices, mesh.faces, config.object_points, seed=seed).astype(np.float32)
    ev = Evidence(body, traj, mesh, sdf, samples, regions, device=device)
    rig = body.fit_rig()
    moving = ev.object_speed(fps) > config.moving_m_s
    cues: dict[str, dict[str, np.ndarray]] = {"proximity": {}, "overlap": {}, "motion": {}, "support": {}}
    active = {}
    overlap: dict[int, np.ndarray] = {}  # per hand side, shared by its palm and fingers
    for r in regions:
        d = ev.region_distance(r)
        near, reach = d < config.near_m, d < config.reach_m
        cols = ev.columns(r)
        cues["proximity"][r] = near
        if r in HAND_REGIONS:
            side = 0 if r.startswith("left") else 1
            together = ev.together(traj.body.joint_pos[:, rig.hand_joints[side, 0]], fps, config.moving_m_s)  # the wrist
            if side not in overlap:
                overlap[side] = ev.overlap(side, config.overlap_px)
            over = overlap[side] & reach & together
            holds = moving & together & reach
            cues["overlap"][r], cues["motion"][r] = over, holds
            active[r] = near | over | holds
            continue
        together = ev.together(ev.vertices[:, cols].mean(1), fps, config.moving_m_s)  # no sliding against the object
        if r in SUPPORT_REGIONS:
            # sitting on it (or carrying it on the lap): the region's nearest vertex lies over an
            # upward-facing surface (the world-z part of the SDF's normal there)
            nearest = ev.local[np.arange(traj.num_frames), cols[np.argmin(ev.distance[:, cols], axis=1)]]
            up = rot.rotate(traj.object.quat.astype(np.float64), _normal(sdf, nearest))[:, 2] > 0.7
            support = reach & up & together
            cues["support"][r] = support
            active[r] = (near & together) | support
        elif r.endswith("_foot"):  # feet touch the floor beside objects all the time: only a foot that moves the object
            active[r] = near & together & moving
        else:
            active[r] = near & together
    return Proposals(_segments(active, cues, ev, body, sdf, config, regions), "evidence")


def from_precomputed(contacts, body, traj: Trajectory, mesh: ObjectMesh, sdf, config, seed: int = 0, device="cpu") -> Proposals:
    """Proposals from a contact file read by ``perception.precomputed_contacts.load_contacts``:
    its segments and body vertices (or parts, whose facing vertices are taken as for the evidence)
    and its object points, vertices of the template, or the nearest samples to the body vertices."""
    from hahoi_batch.geometry.metrics import sample_surface

    regions = body_regions(body)
    samples = sample_surface(mesh.vertices, mesh.faces, config.object_points, seed=seed).astype(np.float32)
    ev = Evidence(body, traj, mesh, sdf, samples, regions, device=device)
    parts = list(body.contact_parts)
    part_of_vertex = np.asarray(body.part_of_vertex())
    out = []
    for k, (start, end) in enumerate(np.asarray(contacts.segments, np.int64)):
        start, end = int(start), int(end)
        local = None  # the segment's pose, posed only where a part list or missing object points need it
        names: tuple[str, ...] = ()
        if contacts.body_parts is not None and contacts.body_parts[k] is not None:
            names = tuple(contacts.body_parts[k])
            local = ev.segment_pose(body, start, end)
            verts = np.concatenate([_facing(local, np.flatnonzero(part_of_vertex == parts.index(p)), config.facing_m,
                                            config.max_body_vertices, sdf) for p in names])
        else:
            verts = np.asarray(contacts.body_vertices[k], np.int64)
            if len(verts) > config.max_body_vertices * 4:
                verts = verts[np.linspace(0, len(verts) - 1, config.max_body_vertices * 4).round().astype(int)]
            names = tuple(sorted({parts[i] for i in part_of_vertex[verts] if i >= 0}))
        if len(verts) == 0:
            continue
        if contacts.object_points is not None and contacts.object_points[k] is not None and len(contacts.object_points[k]):
            obj = np.asarray(contacts.object_points[k], np.float32)
        elif contacts.object_vertices is not None and contacts.object_vertices[k] is not None and len(contacts.object_vertices[k]):
            obj = np.asarray(mesh.vertices, np.float32)[np.asarray(contacts.object_vertices[k], np.int64)]
        else:
            obj = _object_points(ev.segment_pose(body, start, end) if local is None else local, verts, ev.samples)
        out.append(Segment(start, end, names, np.unique(verts), obj, {"precomputed": 1.0}))
    return Proposals(out, str(contacts.source))
