"""The object stage on a rendered synthetic clip, with the ground-truth human as the anchor (so the
figures are the object stage's own): default masks, precomputed masks / poses, scale estimation,
failure without an object, and tau0 with contacts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hahoi_batch.geometry.symmetry import rotation_error_deg, symmetries
from hahoi_batch.stages.human import HumanResult
from hahoi_batch.stages.ingest import read_sidecar
from hahoi_batch.stages.object import NoObjectError, ObjectConfig, assemble_kinematic, reconstruct_object
from hahoi_batch.structures import TRACKER_MODES

W, H, T = 240, 180, 36


@pytest.fixture(scope="module")
def clip(tmp_path_factory, anny):
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import render_sequence

    seq = generate(SynthSpec.from_dict({"seed": 4, "motion": "lift", "object": "box", "frames": T, "width": W, "height": H}), anny)
    r = render_sequence(seq, anny, tmp_path_factory.mktemp("objclip"), size=(W, H), camera="static", ground_truth=False)
    traj = r.sequence.trajectories["kinematic"]
    human = HumanResult(body=traj.body, camera=traj.camera, times=np.arange(T) / seq.fps,
                        observed=np.ones(T, bool), stance=np.zeros((T, 4), bool))
    return r, human, traj


def _errors(result, traj, mesh):
    terr = np.linalg.norm(result.track.pos - traj.object.pos, axis=1)
    rerr = rotation_error_deg(result.track.quat, traj.object.quat, symmetries(mesh.vertices, mesh.faces))
    return terr, rerr


def test_template_and_default_masks(clip, anny):
    r, human, traj = clip
    res = reconstruct_object(r.video, human, anny, read_sidecar(r.sidecar), ObjectConfig())
    assert res.sources["mesh"] == "template" and res.sources["masks"] == "segmenter" and res.qc["scale"] == 1.0
    assert res.track.pos.shape == (T, 3) and res.track.quat.shape == (T, 4) and res.track.mode.dtype == np.int8
    assert set(np.unique(res.track.mode)) <= set(range(len(TRACKER_MODES)))
    terr, rerr = _errors(res, traj, r.sequence.mesh)
    # a coarse bar: 240x180 px with the embedded masks; the accuracy figures (320x240, 8 cases)
    # are docs/benchmarks.md's (median 3.6 cm there)
    assert np.median(terr) < 0.25 and res.qc["visible_share"] > 0.7, (np.median(terr), res.qc)
    assert res.qc["below_floor_max_m"] < 0.05
    assert res.qc["rendered_mask_iou"] > 0.6, res.qc
    for key in ("mean_health", "reregistered_share", "interpolated_share", "visible_share", "below_floor_max_m", "rendered_mask_iou"):
        assert 0.0 <= res.qc[key] <= 1.0 or key == "below_floor_max_m"
    json.dumps(res.qc)  # plain numbers, for the job report


def test_precomputed_masks_track_within_targets(clip, anny):
    r, human, traj = clip
    sc = read_sidecar(r.sidecar)
    sc["precomputed"] = {"masks": str(r.masks)}  # the renderer's exact masks, in its npz format
    res = reconstruct_object(r.video, human, anny, sc, ObjectConfig())
    assert res.sources["masks"] == "precomputed"
    terr, rerr = _errors(res, traj, r.sequence.mesh)
    # 240x180 px: coarser than the benchmark (docs/benchmarks.md), so the bar is lower here
    assert np.median(terr) < 0.12 and np.median(rerr) < 10.0, (np.median(terr), np.median(rerr))
    assert res.qc["mean_health"] > 0.8

    tau0 = assemble_kinematic(human, res, anny)
    assert tau0.kind == "kinematic" and tau0.contacts.shape == (T, len(anny.contact_parts))
    hands = [i for i, p in enumerate(anny.contact_parts) if "hand" in p]
    gt_hands = traj.contacts[:, hands].any(1)
    ours = tau0.contacts[:, hands].any(1)
    assert (ours == gt_hands).mean() > 0.7  # hands touch the box while lifting it


def test_precomputed_poses_are_moved_into_the_world(clip, anny, tmp_path):
    from hahoi_batch.geometry import rotations as rot

    r, human, traj = clip
    E = traj.camera.world_to_camera.astype(np.float64)
    M = np.tile(np.eye(4), (T, 1, 1))
    Rw = rot.to_matrix(traj.object.quat.astype(np.float64))
    M[:, :3, :3] = E[:, :, :3] @ Rw
    M[:, :3, 3] = np.einsum("tij,tj->ti", E[:, :, :3], traj.object.pos) + E[:, :, 3]
    M[5:8] = np.nan  # frames the tool did not give: interpolated
    np.save(tmp_path / "poses.npy", M)
    sc = read_sidecar(r.sidecar)
    sc["precomputed"] = {"object_poses": str(tmp_path / "poses.npy"), "masks": str(r.masks)}
    res = reconstruct_object(r.video, human, anny, sc, ObjectConfig())
    assert res.sources["poses"] == "precomputed"
    ok = np.setdiff1d(np.arange(T), np.arange(5, 8))
    assert np.allclose(res.track.pos[ok], traj.object.pos[ok], atol=1e-4)
    assert (res.track.mode[5:8] == TRACKER_MODES.index("interpolated")).all()
    assert np.median(res.track.health[ok]) > 0.9


@pytest.mark.slow
@pytest.mark.parametrize("factor", [1.3, 0.8])
def test_scale_of_an_unscaled_mesh_is_estimated_with_relative_depth(clip, anny, tmp_path, factor):
    """An image-to-3D mesh comes at an arbitrary scale: here the true box ``factor`` times too
    large. A relative depth map (the rendered depth under an unknown affine map, as MoGe-style
    tools give) is calibrated to the human and drives the paper's estimator."""
    import trimesh

    from hahoi_batch.synth.video import load_depth

    r, human, traj = clip
    v = np.asarray(r.sequence.mesh.vertices) * factor
    trimesh.Trimesh(v, r.sequence.mesh.faces).export(tmp_path / "big.ply")
    d = load_depth(r.depth).astype(np.float32)
    np.savez(tmp_path / "relative.npz", depth=np.where(d > 0, 0.4 * d + 0.7, 0).astype(np.float32))
    sc = read_sidecar(r.sidecar)
    del sc["object"]["template"]
    sc["precomputed"] = {"object_mesh": str(tmp_path / "big.ply"), "masks": str(r.masks), "depth": str(tmp_path / "relative.npz")}
    res = reconstruct_object(r.video, human, anny, sc, ObjectConfig())
    assert res.sources["mesh"] == "precomputed" and res.sources["depth"].startswith("precomputed (affine scale 2.5")
    # the issue asks for 5%. Measured -0.4% (1.3x) and +0.4% (0.8x) until 2026-12-14. On the stack
    # pinned in tools/constraints.txt (2026-12-20: opencv-python-headless 5.1, whose warpAffine
    # crops the tracker uses; 4.14 gives -3.8%, older numpy / scipy / trimesh change nothing) the
    # 0.8x box gives -3.3%: the pose refined at 1.25 lands in a worse minimum than at 1.17 and 1.33,
    # and the next round's poses, tracked at 1.17, favour their own scale. Before each scale was
    # also scored from turned starting poses, the 0.8x box stayed tracked a third of a turn about
    # its diagonal (its larger faces shown to make up for its size) and s* stopped 6.6% short
    assert abs(res.qc["scale"] * factor - 1) <= 0.05, res.qc["scale"]
    assert np.median(np.linalg.norm(res.track.pos - traj.object.pos, axis=1)) < 0.02


def test_no_object_fails_clearly(clip, anny, tmp_path):
    r, human, _ = clip
    empty = tmp_path / "masks"
    empty.mkdir()
    import cv2

    cv2.imwrite(str(empty / "000000.png"), np.zeros((H, W), np.uint8))
    sc = read_sidecar(r.sidecar)
    sc["precomputed"] = {"masks": str(empty)}
    with pytest.raises(NoObjectError, match=r"object was found in 0 of .*\{\"prompt\": \{\"frame\": [0-9]+, \"box\": \[x0, y0, x1, y1\]\}\}.*--prompt-box X0 Y0 X1 Y1"):
        reconstruct_object(r.video, human, anny, sc, ObjectConfig())


def test_mask_occluder_keeps_an_arm_in_front_of_a_held_object():
    """Near the object seen last frame, the body is released from the "never object" pixels only
    behind the nearer hand: the torso behind a held box may be covered by it, an arm across its
    front may not; away from it the whole body stays excluded."""
    from hahoi_batch.stages.object import _mask_occluder

    depth = np.zeros((60, 80), np.float32)
    depth[:, 30:50] = 3.0  # torso
    depth[25:30, 20:60] = 2.6  # an arm across the front, at the hands' depth
    seen = np.zeros((60, 80), bool)
    seen[15:40, 25:55] = True  # the object last frame
    never = _mask_occluder(depth, seen, np.array([2.6, 2.9]), front_m=0.05)
    assert never[27, 40] and never[27, 22]  # the arm, inside and at the edge of the region
    assert not never[20, 40] and not never[35, 40]  # the torso behind the object
    assert never[55, 40] and never[2, 40]  # the torso far from the object
    assert not never[20, 10]  # no body: never excluded
    legacy = _mask_occluder(depth, seen)  # without hand depths: the whole region is released
    assert not legacy[27, 40] and legacy[55, 40]


def test_refine_masks_cuts_a_leak_to_the_tracked_silhouette():
    """A mask that crept into a shadow beside the object is cut to the tracked pose's silhouette
    (grown by the margin); the object's own pixels stay; untrusted (interpolated) frames are kept."""
    import trimesh

    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes
    from hahoi_batch.perception.object_tracker import HEALTHY, INTERPOLATED, TrackResult
    from hahoi_batch.stages.object import refine_masks
    from hahoi_batch.structures import ObjectMesh

    w, h, n = 160, 120, 3
    box = trimesh.creation.box((0.3, 0.2, 0.25))
    mesh = ObjectMesh(vertices=box.vertices.astype(np.float32), faces=box.faces.astype(np.int32))
    K = np.tile(np.array([150.0, 150.0, w / 2, h / 2]), (n, 1))
    E = np.tile(np.concatenate([np.eye(3), np.zeros((3, 1))], 1), (n, 1, 1))
    poses = np.tile(np.array([0.0, 0.0, 2.5, 0, 0, 0, 1.0]), (n, 1))
    sil = render_silhouettes(RenderMesh(vertices=mesh.vertices, faces=mesh.faces), K.astype(np.float32), E.astype(np.float32),
                             w, h, poses.astype(np.float32), device="cpu")["silhouette"]
    masks = sil.copy()
    masks[:, 70:110, 100:130] = True  # a leak beside the box (which spans x 62..97)
    masks[2] = sil[2]  # frame 2 is clean
    result = TrackResult(poses=poses, health=np.ones(n), mode=np.array([HEALTHY, INTERPOLATED, HEALTHY], np.int8),
                         iou=np.ones(n), reregistrations=0, rendered=0)
    refined, changed = refine_masks(mesh, result, masks, K, E, w, h, ObjectConfig(device="cpu"))
    assert changed.tolist() == [True, False, False]
    assert (refined[0] >= sil[0]).all() and refined[0, 90:110, 110:130].sum() == 0
    assert (refined[1] == masks[1]).all() and (refined[2] == sil[2]).all()


@pytest.mark.slow
@pytest.mark.long
@pytest.mark.parametrize("motion,obj,seed", [("lift", "box", 3), ("push", "box", 2), ("push", "chair", 2),
                                             ("pull", "box", 2), ("pull", "chair", 2), ("push", "cart", 3),
                                             ("pull", "cart", 0)])
def test_no_prompt_finds_a_lifted_pushed_or_pulled_object(tmp_path, anny, motion, obj, seed):
    """No prompt: the object is found from the hands, a box lifted, pushed or pulled with both
    hands, a dark gray chair pushed (as dark and colourless as the person's shadow, which detection
    leaves out; only a shadow keeps the texture it darkens), a chair pulled by its backrest, a
    cart pushed by its handle bar and pulled by the bar's ends (seeds 3 and 0: at seed 2 the cart
    moves almost along the view axis and the hands move 6 / 3 px in the whole clip, less than
    detection's ``min_hand_motion``). The
    human comes from the human stage (MediaPipe + fit), whose visible-person masks release the body
    pixels the object covers, and whose static camera lets detection compare frames directly."""
    from hahoi_batch.stages.human import HumanConfig, reconstruct_human
    from hahoi_batch.stages.ingest import sidecar_intrinsics
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import render_sequence

    seq = generate(SynthSpec.from_dict({"seed": seed, "motion": motion, "object": obj, "frames": 60, "width": 320, "height": 240}), anny)
    r = render_sequence(seq, anny, tmp_path, size=(320, 240), camera="static", ground_truth=False)
    doc = read_sidecar(r.sidecar)
    doc.pop("prompt")
    human = reconstruct_human(r.video, anny, HumanConfig(), intrinsics=sidecar_intrinsics(doc))
    assert human.person_masks.shape[0] == 60 and human.person_mask(30, 320, 240).any()
    assert human.qc["camera_moving"] is False
    res = reconstruct_object(r.video, human, anny, doc, ObjectConfig())
    assert res.sources["masks"] == "segmenter"
    assert res.qc["rendered_mask_iou"] > 0.6 and res.qc["visible_share"] > 0.7, res.qc
