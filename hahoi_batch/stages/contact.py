"""Contact stage: tau0 -> tau*, the contact-refined reconstruction that physics tracks.

For a video's kinematic sequence (tau0, ``stages.kinematic``):

1. the object's signed-distance grid in its canonical frame (``geometry.sdf_grid``);
2. contact proposals per interaction segment: the sidecar's ``precomputed.contacts`` file
   (InteractVLM-style, ``perception.precomputed_contacts``) when it names one, else the evidence
   in tau0 (``contact.proposals``: proximity, image overlap, motion, support);
3. the four-stage optimisation (``contact.optimize``) with the hand-pose prior
   (``bodies.hand_prior``: MANO's components for SMPL-X / SMPL-H files that hold them, else
   components fitted to the project's grasp taxonomy);
4. the sequence's ``kinematic`` trajectory becomes tau*, with contact flags by proximity; tau0
   stays in the sequence as the ``coarse`` trajectory, so ``hahoi-batch evaluate`` can score
   both.

QC: penetration of tau* and of tau0 (``penetration_cm``, ``coarse_penetration_cm``), the mean
distance of the proposed contact vertices to the surface over their segments
(``contact_distance_cm``), contact persistence, and the change from tau0 (joints, object position
and rotation). Synthetic inputs carry exact ground truth and skip the stage.

On a GPU (``device`` of the config) every step that poses the whole clip (proposals, the
optimisation's setup, QC) skins the body there (``contact.posed.DeviceBody``); exact mesh
distances of QC stay on the CPU.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.stages.base import SEQUENCE, Stage, StageInput
from hahoi_batch.stages.contact_config import ContactConfig
from hahoi_batch.structures import ObjectMesh, Sequence, Trajectory, replace

log = logging.getLogger(__name__)


def contact_distance_cm(body, traj: Trajectory, mesh: ObjectMesh, proposals, device="cpu") -> float | None:
    """Mean over the segments' frames of the mean unsigned distance of their body contact vertices
    to the object's surface [cm] (exact signed distance, ``geometry.metrics.MeshSDF``); None
    without segments. The vertices are posed and moved into the object frame on ``device``
    (``body`` may be a ``contact.posed.DeviceBody``), the distances are the CPU's."""
    from hahoi_batch.contact.posed import posed_vertices, to_object_frame
    from hahoi_batch.geometry.metrics import MeshSDF

    if not proposals.segments:
        return None
    sdf = MeshSDF(mesh.vertices, mesh.faces)
    per_frame = []
    for seg in proposals.segments:
        frames = np.arange(seg.start, seg.end)
        v = posed_vertices(body, traj.body, seg.body_vertices, frames, device=device)
        local = to_object_frame(v, traj.object.pos[frames], traj.object.quat[frames]).cpu().numpy()
        per_frame.extend(np.abs(sdf(local)).mean(1))
    return float(np.mean(per_frame) * 100.0)


def contact_distance_cm_reference(body, traj: Trajectory, mesh: ObjectMesh, proposals) -> float | None:
    """``contact_distance_cm`` through ``contact.metrics.signed_distances`` (the body model's
    vertices, 16 frames at a time), the plain version it replaces."""
    from hahoi_batch.contact.metrics import signed_distances
    from hahoi_batch.geometry.metrics import MeshSDF

    if not proposals.segments:
        return None
    sdf = MeshSDF(mesh.vertices, mesh.faces)
    per_frame = []
    for seg in proposals.segments:
        d = signed_distances(body, traj, sdf, np.arange(seg.start, seg.end), seg.body_vertices)
        per_frame.extend(np.abs(d).mean(1))
    return float(np.mean(per_frame) * 100.0)


def change_qc(tau0: Trajectory, tau: Trajectory) -> dict:
    """How far refinement moved the reconstruction: mean joint displacement and object position
    change [cm], mean object rotation change [deg]."""
    joints = np.linalg.norm(tau.body.joint_pos - tau0.body.joint_pos, axis=-1).mean()
    pos = np.linalg.norm(tau.object.pos - tau0.object.pos, axis=-1).mean()
    ang = rot.angle_between(tau.object.quat.astype(np.float64), tau0.object.quat.astype(np.float64)).mean()
    return {"refine_body_change_cm": float(joints * 100.0), "refine_object_change_cm": float(pos * 100.0),
            "refine_object_rotation_deg": float(np.degrees(ang))}


def propose(body, tau0: Trajectory, mesh: ObjectMesh, sdf, fps: float, config: ContactConfig, contacts_file: str | None = None,
            template: bool = False, device="cpu"):
    """The contact proposals of ``config.source`` (auto: the contact file when given, else the
    evidence). ``template``: the mesh is the sidecar's template, so per-vertex object
    probabilities of the file may index it. ``device``: where the per-frame evidence is computed."""
    from hahoi_batch.contact import proposals as prop

    if config.source == "precomputed" and not contacts_file:
        from hahoi_batch.video import InputError

        raise InputError("contact.source is 'precomputed' but the sidecar names no precomputed.contacts file")
    if contacts_file and config.source != "evidence":
        from hahoi_batch.perception.precomputed_contacts import load_contacts

        contacts = load_contacts(contacts_file, tau0.num_frames, body.rest(tau0.body.shape).vertices.shape[0], tuple(body.contact_parts),
                                 num_object_vertices=len(mesh.vertices) if template else None)
        return prop.from_precomputed(contacts, body, tau0, mesh, sdf, config.proposals, device=device)
    return prop.from_evidence(body, tau0, mesh, sdf, fps, config.proposals, device=device)


def refine_sequence(seq: Sequence, body, config: ContactConfig, contacts_file: str | None = None, report: dict | None = None,
                    template: bool = False) -> Sequence:
    """The sequence with tau* as its kinematic trajectory and tau0 as its coarse one (see the module
    docstring; ``contacts_file`` and ``template`` as in ``propose``). ``report``, when given, receives the proposals' segments and source and the
    seconds of each step (``sdf``, ``proposals``, the four stages, ``qc``)."""
    from hahoi_batch.bodies.hand_prior import hand_priors
    from hahoi_batch.contact.optimize import refine, resolve_device
    from hahoi_batch.contact.posed import on_device
    from hahoi_batch.geometry.sdf_grid import SDFGrid
    from hahoi_batch.stages.object import proximity_contacts
    from hahoi_batch.stages.qc import kinematic_qc

    report = {} if report is None else report
    seconds = report.setdefault("seconds", {})
    t0 = start = time.perf_counter()
    device = resolve_device(config.device)
    # on a GPU the body's vertices are skinned there: every step below poses the whole clip
    gpu_body = on_device(body, device)
    tau0, mesh = seq.trajectories["kinematic"], seq.mesh
    sdf = SDFGrid.from_mesh(mesh.vertices, mesh.faces, max_cells=config.sdf_cells, margin=config.sdf_margin_m)
    seconds["sdf"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    proposals = propose(gpu_body, tau0, mesh, sdf, seq.fps, config, contacts_file, template, device)
    seconds["proposals"] = time.perf_counter() - t0
    report.update(segments=[(s.start, s.end, list(s.regions)) for s in proposals.segments], source=proposals.source)
    t0 = time.perf_counter()
    tau, refined = refine(gpu_body, tau0, mesh, proposals, sdf, hand_priors(body, config.hands.pca_components), config)
    seconds["setup"] = time.perf_counter() - t0 - sum(refined.seconds.values())
    seconds.update(refined.seconds)
    t0 = time.perf_counter()
    tau = replace(tau, contacts=proximity_contacts(gpu_body, tau.body, mesh, tau.object))
    qc = dict(seq.qc)
    qc["coarse_penetration_cm"] = seq.qc.get("penetration_cm")
    qc.update(kinematic_qc(tau, mesh, gpu_body, seq.fps))
    qc["tracking_error"] = seq.qc.get("tracking_error")
    qc["contact_distance_cm"] = contact_distance_cm(gpu_body, tau, mesh, proposals, device)
    qc.update(change_qc(tau0, tau))
    seconds["qc"] = time.perf_counter() - t0
    log.info("%s: contact refinement of %d frames, %d segments (%s), %.1f s; penetration %.3f -> %.3f cm",
             seq.sequence_id, tau0.num_frames, len(proposals.segments), proposals.source, time.perf_counter() - start,
             qc["coarse_penetration_cm"] if qc["coarse_penetration_cm"] is not None else float("nan"), qc["penetration_cm"])
    trajectories = {**seq.trajectories, "kinematic": tau, "coarse": replace(tau0, kind="coarse")}
    return replace(seq, trajectories=trajectories, qc=qc)


def _run(inp: StageInput) -> Sequence:
    """The stage's run (``stages.base.Stage``): the sequence so far and its sidecar's contact file."""
    from hahoi_batch.stages.sidecar import precomputed_inputs

    ingested = inp.load("ingest")
    sidecar = ingested.sidecar or {}
    files = precomputed_inputs(sidecar, "contact")
    template = bool((sidecar.get("object") or {}).get("template"))
    return refine_sequence(inp.load(SEQUENCE), inp.body, inp.config, files.get("contacts_file"), template=template)


STAGE = Stage("contact", Sequence, _run, needs=("ingest", SEQUENCE), applies=lambda kind: kind == "video", config=ContactConfig,
              gives_sequence=True)
"""Contact refinement of a video's tau0 (synthetic inputs are exact and skip it)."""
