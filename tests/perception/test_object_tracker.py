"""The object tracker: its health gate on scripted health values, interpolation of frozen
stretches, and render-and-compare tracking of a rendered box, including recovery after the object
is fully hidden for 20 frames."""

from __future__ import annotations

import numpy as np
import pytest

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.render import box_mesh
from hahoi_batch.geometry.symmetry import rotation_error_deg, symmetries
from hahoi_batch.perception.object_tracker import (
    DEGRADED, HEALTHY, INTERPOLATED, REREGISTER, ModeMachine, ObjectTracker, TrackerConfig, interpolate_frozen,
    _perturb, rotation_grid, track,
)
from hahoi_batch.structures import ObjectMesh

# --- the mode machine ---------------------------------------------------------------------------


def _run(machine: ModeMachine, healths, more=None, rereg=None):
    """Feed scripted healths; more/rereg: healths the callbacks return (default: unchanged)."""
    out = []
    for i, h in enumerate(healths):
        calls = []
        mode, hf, frozen = machine.step(
            h,
            lambda: calls.append("more") or (more[i] if more else h),
            lambda: calls.append("rereg") or (rereg[i] if rereg else h),
        )
        out.append((mode, round(hf, 3), frozen, tuple(calls)))
    return out


def test_thresholds_pick_healthy_degraded_and_reregistration():
    m = ModeMachine(TrackerConfig())
    out = _run(m, [0.9, 0.201, 0.20, 0.151, 0.15], rereg=[0, 0, 0, 0, 0.8])
    assert [o[0] for o in out] == [HEALTHY, HEALTHY, DEGRADED, DEGRADED, REREGISTER]
    assert out[2][3] == ("more",) and out[3][3] == ("more",) and out[4][3] == ("rereg",)
    assert out[4][1] == 0.8 and not out[4][2]  # the re-registration helped: not frozen
    assert m.reregistrations == 1


def test_cooldown_blocks_reregistration_for_ten_frames():
    m = ModeMachine(TrackerConfig())
    out = _run(m, [0.1] * 13)  # never gets better
    calls = [o[3] for o in out]
    assert calls[0] == ("rereg",)
    assert all(c == ("more",) for c in calls[1:11])  # 10 frames of cooldown: more refinement only
    assert calls[11] == ("rereg",) and calls[12] == ("more",)
    assert all(o[2] for o in out)  # still bad after everything: frozen
    assert m.reregistrations == 2


def test_unobserved_frames_freeze_without_reregistering():
    m = ModeMachine(TrackerConfig())
    mode, h, frozen = m.step(0.0, lambda: pytest.fail("no refinement"), lambda: pytest.fail("no re-registration"), observed=False)
    assert frozen and h == 0.0 and mode == DEGRADED and m.reregistrations == 0


def test_interpolate_frozen_stretches_between_healthy_neighbours():
    T = 7
    poses = np.zeros((T, 7))
    poses[:, 6] = 1.0
    poses[:, 0] = np.arange(T, dtype=float)
    q90 = rot.from_axis_angle(np.array([0.0, 0.0, np.pi / 2]))
    poses[5:, 3:] = q90
    frozen = np.array([True, False, False, True, True, False, True])
    poses[frozen, 0] = 99.0  # held garbage
    out = interpolate_frozen(poses, frozen)
    assert out[0, 0] == 1.0 and out[6, 0] == 5.0  # held at the clip's ends
    assert np.allclose(out[3:5, 0], [3.0, 4.0])  # linear between frames 2 and 5
    half = rotation_error_deg(out[4:5, 3:], q90[None])[0]
    assert half == pytest.approx(90.0 / 3, abs=0.5)  # slerp: 2/3 of the way from identity to 90 deg
    assert np.array_equal(out[~frozen], poses[~frozen])


def test_rotation_grid_covers_the_six_faces_up():
    q = rotation_grid(4)
    assert q.shape == (24, 4) and np.allclose(np.linalg.norm(q, axis=1), 1.0)
    ups = rot.rotate(rot.conjugate(q), np.broadcast_to([0.0, 0.0, 1.0], (24, 3)))  # world up in the object frame
    faces = {tuple(np.round(u).astype(int)) for u in ups}
    assert len(faces) == 6


def test_perturb_batches_like_one_pose_at_a_time():
    """The batched perturbation equals perturbing each pose alone from the same random stream
    (the reference: the per-pose formula written out), so batching changes no pose."""
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.normal(0, 1, (3, 3)), rot.normalize(rng.normal(0, 1, (3, 4)))])
    rays = rng.normal(0, 1, (3, 3))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    got = _perturb(poses, 5, 0.02, 0.1, rays, np.random.default_rng(7))
    ref, r = [], np.random.default_rng(7)
    for p, ray in zip(poses, rays):
        dt = r.normal(0.0, 0.02, (5, 3)) + r.normal(0.0, 0.04, (5, 1)) * ray
        dq = rot.from_axis_angle(r.normal(0.0, 0.1, (5, 3)))
        ref.append(np.column_stack([p[:3] + dt, rot.normalize(rot.multiply(dq, np.broadcast_to(p[3:], (5, 4))))]))
    assert got.shape == (15, 7)
    np.testing.assert_array_equal(got, np.vstack(ref))
    assert np.allclose(np.linalg.norm(got[:, 3:], axis=1), 1.0) and (got[:, 6] >= 0).all()

# --- rendered tracking --------------------------------------------------------------------------

W, H = 160, 120
K = np.array([150.0, 150.0, W / 2, H / 2])


def _camera() -> np.ndarray:
    """world_to_camera (3, 4): 2.5 m in front of the origin (-y), 1 m up, looking at (0, 0, 0.3)."""
    eye, target = np.array([0.0, -2.5, 1.0]), np.array([0.0, 0.0, 0.3])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return np.column_stack([R, -R @ eye])


def _box() -> ObjectMesh:
    v, f = box_mesh([0.20, 0.15, 0.10])  # half extents [m]
    return ObjectMesh(vertices=v, faces=f, category="box")


def _path(T: int) -> np.ndarray:
    """(T, 7) a box lifted off the floor and turned while it rises."""
    s = np.linspace(0, 1, T)
    pos = np.stack([0.3 * s - 0.15, 0.1 * s, 0.10 + 0.6 * s], 1)
    quat = rot.from_axis_angle(np.outer(0.8 * s, [0.0, 0.0, 1.0]) + np.outer(0.3 * s, [1.0, 0.0, 0.0]))
    return np.column_stack([pos, quat])


def _masks(mesh, poses, E):
    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes

    r = render_silhouettes(RenderMesh(vertices=mesh.vertices, faces=mesh.faces), K, E, W, H, poses, device="cpu")
    return r["silhouette"]


@pytest.fixture(scope="module")
def scene():
    mesh, E = _box(), _camera()
    T = 50
    gt = _path(T)
    return mesh, E, gt, _masks(mesh, gt, E)


def _errors(res, gt, mesh):
    terr = np.linalg.norm(res.poses[:, :3] - gt[:, :3], axis=1)
    rerr = rotation_error_deg(res.poses[:, 3:], gt[:, 3:], symmetries(mesh.vertices, mesh.faces))
    return terr, rerr


def test_tracks_a_rendered_box(scene):
    mesh, E, gt, masks = scene
    T = len(gt)
    res = track(mesh, masks, np.tile(K, (T, 1)), np.tile(E, (T, 1, 1)), config=TrackerConfig(seed=1))
    terr, rerr = _errors(res, gt, mesh)
    assert res.mode[0] == REREGISTER  # the first frame is found by the global search
    assert np.median(terr) < 0.03 and np.median(rerr) < 5.0, (np.median(terr), np.median(rerr))
    assert np.median(res.health) > 0.85 and (res.mode[1:] == HEALTHY).mean() > 0.9
    assert res.poses.shape == (T, 7) and np.allclose(np.linalg.norm(res.poses[:, 3:], axis=1), 1.0)


def test_recovers_within_15_frames_after_being_hidden_for_20(scene):
    mesh, E, gt, masks = scene
    T = len(gt)
    hidden = masks.copy()
    hidden[10:30] = False  # fully hidden while it keeps moving
    res = track(mesh, hidden, np.tile(K, (T, 1)), np.tile(E, (T, 1, 1)), config=TrackerConfig(seed=2))
    terr, rerr = _errors(res, gt, mesh)
    assert (res.mode[10:30] == INTERPOLATED).all()  # frozen, then filled in from the neighbours
    back = np.flatnonzero((terr[30:] < 0.05) & (rerr[30:] < 10.0))
    assert len(back) and back[0] <= 15, (terr[30:], rerr[30:])
    assert np.median(terr[30 + 15:]) < 0.05
    assert np.median(terr[10:30]) < 0.15  # interpolation across the gap follows the real path roughly


@pytest.mark.parametrize("kind", ["depth", "bool"])
def test_occluder_excuses_hidden_pixels(scene, kind):
    """A person 1.5 m from the camera hides the lower half of the object (2.5 m away). Given as
    depth, the hidden half is excused only for poses behind the person, and the pose is found;
    a bool occluder excuses any pose there (weaker: only the health is checked)."""
    mesh, E, gt, masks = scene
    t = 40
    occ = np.zeros((H, W), bool)
    ys, xs = np.nonzero(masks[t])
    occ[int(np.median(ys)):, :] = True
    occluder = np.where(occ, np.float32(1.5), np.float32(0.0)) if kind == "depth" else occ
    tracker = ObjectTracker(mesh, TrackerConfig(seed=3))
    pose, h, _ = tracker.register(masks[t] & ~occ, K, E, occluder=occluder, prior=gt[t - 5])
    assert h > 0.6
    if kind == "depth":
        assert np.linalg.norm(pose[:3] - gt[t, :3]) < 0.06


def test_register_rejects_an_empty_mask(scene):
    mesh, E, _, _ = scene
    with pytest.raises(ValueError, match="cannot register"):
        ObjectTracker(mesh).register(np.zeros((H, W), bool), K, E)


def test_grasp_prior_holds_a_carried_box_along_the_viewing_ray(scene):
    """From frame 5 on, masks one pixel too small (a cautious segmenter) say "farther away"; the
    support prior lets the box slide along a hand on its side. A hand that holds it (points on its
    +x face, moving with it) pins it where the exact first frames found it."""
    import cv2

    mesh, E, gt, masks = scene
    T = 30
    eroded = masks[:T].copy()
    eroded[5:] = [cv2.erode(m.view(np.uint8), np.ones((3, 3), np.uint8)) > 0 for m in masks[5:T]]
    rng = np.random.default_rng(0)
    palm = np.array([0.205, 0.0, 0.0]) + rng.normal(0, 0.02, (21, 3)) * [0.1, 1.0, 1.0]  # on the +x face
    hands = np.full((T, 2, 21, 3), np.nan)
    hands[:, 0] = rot.rotate(gt[:T, None, 3:], palm[None]) + gt[:T, None, :3]
    run = {}
    for name, penalty in (("grasp", 0.02), ("none", 0.0)):
        res = track(mesh, eroded, np.tile(K, (T, 1)), np.tile(E, (T, 1, 1)), hands=hands,
                    config=TrackerConfig(seed=1, grasp_penalty=penalty))
        run[name] = np.linalg.norm(res.poses[:, :3] - gt[:T, :3], axis=1)
    assert np.median(run["grasp"][:5]) < 0.03, run["grasp"]
    assert np.median(run["grasp"][10:]) < 0.04, run["grasp"]
    assert np.median(run["grasp"][10:]) < 0.7 * np.median(run["none"][10:]), (run["grasp"], run["none"])


@pytest.mark.parametrize("occluder", [None, "depth", "bool"])
def test_device_overlap_scores_like_numpy(scene, occluder):
    """The GPU path of the score (IoU counted by a Warp kernel, forced here on the CPU device)
    gives the numpy path's health for the same hypotheses, with and without an occluder."""
    mesh, E, gt, masks = scene
    t = 25
    occ = None
    if occluder is not None:
        hide = np.zeros((H, W), bool)
        hide[int(np.median(np.nonzero(masks[t])[0])):, :] = True
        occ = np.where(hide, np.float32(1.5), np.float32(0.0)) if occluder == "depth" else hide
    tracker = ObjectTracker(mesh, TrackerConfig(seed=4))
    rng = np.random.default_rng(0)
    hyps = gt[t] + np.column_stack([rng.normal(0, 0.03, (16, 3)), rng.normal(0, 0.05, (16, 4))])
    hyps[:, 3:] /= np.linalg.norm(hyps[:, 3:], axis=1, keepdims=True)
    obs = tracker._crop(masks[t], K, E, hyps, occ, None)
    tracker.overlap_on_device = False
    h_np, iou_np, _ = tracker._score(hyps, K, E, obs)
    tracker.overlap_on_device = True
    h_dev, iou_dev, _ = tracker._score(hyps, K, E, obs)
    np.testing.assert_array_equal(iou_dev, iou_np)
    np.testing.assert_array_equal(h_dev, h_np)
    assert iou_np.max() > 0.5 and np.ptp(iou_np) > 0.05


def test_register_with_a_depth_map_finds_the_face(scene):
    """With a depth map the global search ranks its coarse placements on the mask alone: depth
    agreement at a guessed distance along the ray says little about the rotation, and ranking on it
    had kept a box lying on the wrong face."""
    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes

    mesh, E, gt, masks = scene
    sym = symmetries(mesh.vertices, mesh.faces)
    errs = []
    for t in (0, 20, 40):
        depth = render_silhouettes(RenderMesh(vertices=mesh.vertices, faces=mesh.faces), K, E, W, H, gt[t][None], device="cpu")["depth"][0]
        pose, h, _ = ObjectTracker(mesh, TrackerConfig(seed=5)).register(masks[t], K, E, depth=depth, depth_hint=2.5)
        errs.append(float(rotation_error_deg(pose[3:][None], gt[t][3:][None], sym)[0]))
        assert h > 0.8
    assert max(errs) < 10.0, errs


def test_refine_takes_a_better_extra_start_moved_to_the_depth_map(scene):
    """A pose turned a third about the box's diagonal (a face swap a local search cannot undo)
    is refined from the extra starts too: the turned-back copy, placed 5 cm off along the ray and
    moved to meet the depth map first, wins."""
    from hahoi_batch.geometry.render import RenderMesh
    from hahoi_batch.geometry.render import render_silhouettes as render

    mesh, E, gt, masks = scene
    t = 10
    depth = render(RenderMesh(vertices=mesh.vertices, faces=mesh.faces), K, E, W, H, gt[t][None], device="cpu")["depth"][0]
    third = rot.from_axis_angle(np.full((1, 3), 2 * np.pi / 3 / np.sqrt(3)))[0]
    wrong = np.concatenate([gt[t][:3], rot.multiply(gt[t][3:], third)])
    cam = -E[:, :3].T @ E[:, 3]
    ray = (gt[t][:3] - cam) / np.linalg.norm(gt[t][:3] - cam)
    back = np.concatenate([gt[t][:3] + 0.05 * ray, gt[t][3:]])
    sym = symmetries(mesh.vertices, mesh.faces)
    tracker = ObjectTracker(mesh, TrackerConfig(seed=1))
    alone, h_alone, _ = tracker.refine(wrong, masks[t], K, E, depth=depth, rounds=3)
    pose, h, _ = tracker.refine(wrong, masks[t], K, E, depth=depth, rounds=3, extra=back[None])
    assert rotation_error_deg(alone[3:][None], gt[t][3:][None], sym)[0] > 30  # the local search alone stays turned
    assert rotation_error_deg(pose[3:][None], gt[t][3:][None], sym)[0] < 5 and h > h_alone
    assert np.linalg.norm(pose[:3] - gt[t][:3]) < 0.015


def test_body_term_costs_the_depth_of_the_body_inside_the_object():
    """A box of half extents 0.20 x 0.15 x 0.10 m, 1 m up (clear of the floor and its support
    prior off), the term on at 0.05 per cm: a body point at its centre lies 0.10 m deep and costs body_penalty x (10 - 2) cm;
    one 3 cm off its top face costs nothing, and so does no body at all."""
    config = TrackerConfig(support_penalty=0.0, body_penalty=0.05)
    tracker = ObjectTracker(_box(), config)
    pose = np.array([[0.5, -0.2, 1.0, *rot.from_axis_angle(np.array([0.0, 0.0, 0.4]))]])
    assert tracker.support_cost(pose)[0] == 0.0
    tracker.set_body(np.array([[0.5, -0.2, 1.0]]))
    assert tracker.support_cost(pose)[0] == pytest.approx(config.body_penalty * (10.0 - 100 * config.body_tolerance), abs=0.02)
    tracker.set_body(np.array([[0.5, -0.2, 1.13], [3.0, 0.0, 1.0]]))
    assert tracker.support_cost(pose)[0] == 0.0
    tracker.set_body(None)
    assert tracker.support_cost(pose)[0] == 0.0
    off = ObjectTracker(_box(), TrackerConfig(support_penalty=0.0, body_penalty=0.0))
    off.set_body(np.array([[0.5, -0.2, 1.0]]))
    assert off.support_cost(pose)[0] == 0.0
