"""Synthetic video benchmark: rendered masks, depth and cameras agree with the exact ground truth.

Small clips (96x72 px, 10 frames) are rendered once per module for each camera kind; the checks
re-derive everything from the ground truth (body vertices from ``body.forward`` of the stored
trajectory, posed object mesh, ``camera.json``) rather than from the renderer's scene. One test
renders a 100-frame 640x480 clip and reports the speed.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from hahoi_batch import schema
from hahoi_batch.dataset import open_dataset
from hahoi_batch.geometry import render as R
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.metrics import MeshSDF
from hahoi_batch.synth import cameras, video
from hahoi_batch.synth.motion import SynthSpec, generate, ground_truth_vertices
from hahoi_batch.validate import validate
from hahoi_batch.video import iter_frames, probe

REPO = Path(__file__).resolve().parents[2]
SIZE = (96, 72)
FRAMES = 10
CONTACT = 0.02  # [m]: points this close to another surface are "touching" it
CASES = {  # camera kind -> spec
    "static": {"seed": 1, "motion": "lift", "object": "box"},
    "orbit": {"seed": 2, "motion": "carry", "object": "cylinder"},
    "handheld": {"seed": 3, "motion": "sit", "object": "chair"},
}


def _spec(case: dict, frames=FRAMES, size=SIZE) -> SynthSpec:
    return SynthSpec(**case, frames=frames, width=size[0], height=size[1])


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, anny):
    """{camera kind: (source sequence, RenderedSequence)}, all rendered into one out_dir."""
    out = tmp_path_factory.mktemp("benchmark")
    rendered = {}
    for kind, case in CASES.items():
        seq = generate(_spec(case), anny)
        rendered[kind] = (seq, video.render_sequence(seq, anny, out, size=SIZE, camera=kind, seed=5, device="cpu"))
    return out, rendered


def _ground_truth(r: video.RenderedSequence):
    """(sequence as stored in the ground-truth dataset, camera as stored in camera.json)."""
    ds = open_dataset(r.ground_truth)
    return ds.load_sequence(r.sequence.sequence_id), video.load_camera(r.camera)


def _pixels(points: np.ndarray, camera, t: int):
    """Integer pixel (col, row), camera depth and in-image flag of world points (N, 3) at frame t."""
    uv, z = cameras.project(points[None], type(camera)(camera.intrinsics[t : t + 1], camera.world_to_camera[t : t + 1], camera.width, camera.height))
    col, row = np.floor(uv[0, :, 0]).astype(int), np.floor(uv[0, :, 1]).astype(int)
    inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height) & (z[0] > 0)
    return np.clip(col, 0, camera.width - 1), np.clip(row, 0, camera.height - 1), z[0], inside


def _visible_in_mask(points: np.ndarray, touching: np.ndarray, camera, depth: np.ndarray, mask: np.ndarray) -> tuple[int, float]:
    """Over frames: points (T, N, 3) that are visible (in the image, camera depth within 2 cm of
    the rendered depth at their pixel) and not ``touching`` (T, N) another surface; returns
    (count, share of them inside ``mask`` (T, H, W)).

    Points within 2 cm of another surface (a sole on the floor, a palm on the object, the object's
    base on the floor) are left out: there the 2 cm depth test cannot tell which of the two
    touching surfaces the pixel shows (at 96x72 a pixel is ~5 cm wide at 4 m)."""
    hits = total = 0
    for t in range(len(points)):
        col, row, z, inside = _pixels(points[t], camera, t)
        d = depth[t, row, col].astype(np.float64)
        visible = inside & (d > 0) & (np.abs(z - d) < 0.02) & ~touching[t]
        total += int(visible.sum())
        hits += int(mask[t, row[visible], col[visible]].sum())
    return total, hits / max(total, 1)


# --- layout, sidecar, video ----------------------------------------------------------------


def test_layout_and_sidecar(corpus):
    out, rendered = corpus
    for kind, (seq, r) in rendered.items():
        sid = seq.sequence_id
        assert r.directory == out / sid and r.video == out / sid / f"{sid}.mp4"
        for p in (r.video, r.sidecar, r.template, r.masks, r.depth, r.camera):
            assert p.is_file() and p.stat().st_size > 0, p
        assert r.sidecar.name == f"{sid}.mp4.json"
        doc = json.loads(r.sidecar.read_text())
        assert schema.json_errors("sidecar", doc) == []
        assert doc["sequence_id"] == sid
        k = video.load_camera(r.camera).intrinsics[0]
        assert [doc["intrinsics"][n] for n in ("fx", "fy", "cx", "cy")] == pytest.approx(k.tolist())
        assert doc["object"]["category"] == seq.mesh.category
        tm = trimesh.load(r.directory / doc["object"]["template"], process=False)
        np.testing.assert_allclose(tm.vertices, seq.mesh.vertices, atol=1e-6)
        x0, y0, x1, y1 = doc["prompt"]["box"]
        obj = video.load_masks(r.masks)["object"][doc["prompt"]["frame"]]
        assert obj[y0:y1, x0:x1].sum() == obj.sum() > 0
        cam_doc = json.loads(r.camera.read_text())
        assert (cam_doc["camera"], cam_doc["frames"], cam_doc["width"], cam_doc["height"]) == (kind, FRAMES, *SIZE)
        assert not list(out.rglob("*.synth.json"))  # a spec in the corpus would convert as exact truth


def test_video_decodes_to_the_rendered_frames(corpus, anny):
    for seq, r in corpus[1].values():
        info = probe(r.video)
        assert (info.frame_count, info.width, info.height, info.codec) == (FRAMES, *SIZE, "h264")
        assert info.fps == pytest.approx(seq.fps)
        decoded = [img for _, _, img in iter_frames(r.video)]
        frames = list(video.render_frames(r.sequence, anny, video.load_camera(r.camera), seed=5, device="cpu"))
        assert len(decoded) == len(frames) == FRAMES
        for img, f in zip(decoded, frames):
            assert img.shape == f.rgb.shape
            assert np.abs(img.astype(int) - f.rgb.astype(int)).mean() < 8  # H.264 crf 18, yuv420p


def test_masks_and_depth_files_match_the_render(corpus, anny):
    seq, r = corpus[1]["orbit"]
    masks, depth = video.load_masks(r.masks), video.load_depth(r.depth)
    assert masks["person"].shape == masks["object"].shape == depth.shape == (FRAMES, SIZE[1], SIZE[0])
    assert depth.dtype == np.float16 and masks["person"].dtype == bool
    for f in video.render_frames(r.sequence, anny, video.load_camera(r.camera), seed=5, device="cpu"):
        np.testing.assert_array_equal(masks["person"][f.index], f.instance == video.PERSON)
        np.testing.assert_array_equal(masks["object"][f.index], f.instance == video.OBJECT)
        np.testing.assert_array_equal(depth[f.index], f.depth.astype(np.float16))
        assert not (masks["person"][f.index] & masks["object"][f.index]).any()


def test_parallel_rendering_gives_the_same_frames(corpus, anny):
    seq, r = corpus[1]["handheld"]
    cam = video.load_camera(r.camera)
    one = list(video.render_frames(r.sequence, anny, cam, seed=5, device="cpu", workers=1, chunk=3))
    two = list(video.render_frames(r.sequence, anny, cam, seed=5, device="cpu", workers=2, chunk=3))
    assert [f.index for f in two] == list(range(FRAMES))
    for a, b in zip(one, two):
        for key in ("rgb", "depth", "instance"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


# --- masks and depth against the ground truth -------------------------------------------------


def test_visible_body_vertices_fall_in_the_person_mask(corpus, anny):
    for kind, (_, r) in corpus[1].items():
        gt, cam = _ground_truth(r)
        body_v, _ = ground_truth_vertices(gt, anny)
        o = gt.trajectories["kinematic"].object
        local = rot.rotate(rot.conjugate(o.quat[:, None]), body_v - o.pos[:, None])  # object frame
        touching = (body_v[..., 2] < CONTACT) | (MeshSDF(gt.mesh.vertices, gt.mesh.faces)(local, clamp=0.1) < CONTACT)
        total, share = _visible_in_mask(body_v, touching, cam, video.load_depth(r.depth), video.load_masks(r.masks)["person"])
        assert total > 2000, kind
        assert share >= 0.99, (kind, share)


def test_visible_object_points_fall_in_the_object_mask(corpus, anny):
    for kind, (_, r) in corpus[1].items():
        gt, cam = _ground_truth(r)
        samples, _ = trimesh.sample.sample_surface(trimesh.Trimesh(gt.mesh.vertices, gt.mesh.faces), 3000, seed=0)
        local = np.concatenate([gt.mesh.vertices, samples]).astype(np.float64)
        o = gt.trajectories["kinematic"].object
        points = rot.rotate(o.quat[:, None].astype(np.float64), local[None]) + o.pos[:, None]
        body_v, _ = ground_truth_vertices(gt, anny)
        touching = np.stack([(p[:, 2] < CONTACT) | (cKDTree(b).query(p)[0] < CONTACT) for p, b in zip(points, body_v)])
        total, share = _visible_in_mask(points, touching, cam, video.load_depth(r.depth), video.load_masks(r.masks)["object"])
        assert total > 300, kind
        assert share >= 0.99, (kind, share)


def test_ground_depth_is_the_ray_plane_intersection(corpus, anny):
    for kind, (_, r) in corpus[1].items():
        cam = video.load_camera(r.camera)
        for f in video.render_frames(r.sequence, anny, cam, seed=5, device="cpu", chunk=4):
            if f.index not in (0, FRAMES - 1):
                continue
            fx, fy, cx, cy = cam.intrinsics[f.index].astype(np.float64)
            e = cam.world_to_camera[f.index].astype(np.float64)
            rows, cols = np.nonzero(f.instance == video.GROUND)
            assert len(rows) > 500
            ray = np.stack([(cols + 0.5 - cx) / fx, (rows + 0.5 - cy) / fy, np.ones(len(rows))], -1)  # z = 1
            origin = -e[:, :3].T @ e[:, 3]
            direction = ray @ e[:, :3]  # world, camera z component 1: its length along z is the depth
            expected = -origin[2] / direction[:, 2]  # ground plane z = 0
            assert np.abs(f.depth[rows, cols] - expected).max() < 1e-3, kind


def test_body_depth_matches_the_reference_renderer(corpus, anny):
    """At a 10x10 pixel window on the person, the Warp depth equals the float64 numpy ray caster
    on the ground-truth meshes (body from the stored trajectory, posed object) to 1 mm."""
    for kind, (_, r) in corpus[1].items():
        gt, cam = _ground_truth(r)
        body_v, _ = ground_truth_vertices(gt, anny)
        o = gt.trajectories["kinematic"].object
        frames = {f.index: f for f in video.render_frames(r.sequence, anny, cam, seed=5, device="cpu") if f.index in (0, 6)}
        for t, f in frames.items():
            rows, cols = np.nonzero(f.person_mask)
            x0 = int(np.clip(np.median(cols) - 5, 0, SIZE[0] - 10))
            y0 = int(np.clip(np.median(rows) - 5, 0, SIZE[1] - 10))
            k = cam.intrinsics[t].astype(np.float64) - [0, 0, x0, y0]  # the window as its own image
            meshes = [
                R.RenderMesh(body_v[t], anny.faces, video.PERSON),
                R.RenderMesh(gt.mesh.vertices, gt.mesh.faces, video.OBJECT, pose=np.concatenate([o.pos[t], o.quat[t]])),
            ]
            ref = R.render_reference(meshes, k, cam.world_to_camera[t], 10, 10)
            warp_depth, warp_inst = f.depth[y0 : y0 + 10, x0 : x0 + 10], f.instance[y0 : y0 + 10, x0 : x0 + 10]
            person = warp_inst == video.PERSON
            both = person & (ref["instance"] == video.PERSON)
            assert person.sum() >= 20 and both.sum() >= 0.95 * person.sum(), kind
            assert np.abs(warp_depth[both] - ref["depth"][both]).max() < 1e-3, kind


# --- cameras ---------------------------------------------------------------------------------


def test_static_camera_is_the_sequences_camera(corpus):
    seq, r = corpus[1]["static"]
    cam = video.load_camera(r.camera)
    src = seq.trajectories["kinematic"].camera
    np.testing.assert_array_equal(cam.world_to_camera, src.world_to_camera)
    np.testing.assert_array_equal(cam.intrinsics, src.intrinsics)


def test_static_camera_rescales_to_another_size(anny):
    seq = generate(_spec(CASES["static"], frames=4, size=(640, 480)), anny)
    cam = cameras.make_camera("static", seq, anny, (320, 180))  # other aspect: may step back
    assert (cam.width, cam.height) == (320, 180)
    assert cam.intrinsics[0, 2:].tolist() == [160.0, 90.0]
    assert cameras.in_frame(cam, cameras.focus_points(seq, anny)).all()


@pytest.mark.parametrize("kind", ["orbit", "handheld"])
def test_moving_cameras_move_smoothly_and_keep_the_person_in_frame(corpus, anny, kind):
    seq, r = corpus[1][kind]
    cam = video.load_camera(r.camera)
    e = cam.world_to_camera.astype(np.float64)
    eye = -np.einsum("tji,tj->ti", e[:, :, :3], e[:, :, 3])
    step = np.linalg.norm(np.diff(eye, axis=0), axis=1)
    assert (np.abs(np.diff(e, axis=0)).max(axis=(1, 2)) > 1e-5).all()  # every frame differs
    assert step.max() < 0.1  # a few cm per frame at most: smooth
    assert cameras.in_frame(cam, cameras.focus_points(r.sequence, anny)).all()
    person = video.load_masks(r.masks)["person"]
    assert person.reshape(FRAMES, -1).sum(1).min() > 50
    border = person[:, 0].any() or person[:, -1].any() or person[:, :, 0].any() or person[:, :, -1].any()
    assert not border  # never cut by the image border
    # longer clips: the orbit turns about the action centre, the handheld camera stays near home
    long = generate(_spec(CASES[kind], frames=90), anny)
    cam = cameras.make_camera(kind, long, anny, SIZE, seed=5)
    e = cam.world_to_camera.astype(np.float64)
    eye = -np.einsum("tji,tj->ti", e[:, :, :3], e[:, :, 3])
    z = e[:, 2, :3]  # optical axes
    turned = np.degrees(np.arccos(np.clip(np.sum(z[0, :2] * z[-1, :2]) / np.linalg.norm(z[0, :2]) / np.linalg.norm(z[-1, :2]), -1, 1)))
    if kind == "orbit":
        assert 20 < turned < 50  # 8-15 deg/s over 3 s
        centre = cameras._centre(cameras.focus_points(long, anny))
        radius = np.linalg.norm(eye[:, :2] - centre[:2], axis=1)
        assert np.ptp(radius) < 1e-4 and np.ptp(eye[:, 2]) < 1e-5
    else:
        assert 0.3 < turned < 10  # a few degrees of shake and pan
        assert np.linalg.norm(eye - eye.mean(0), axis=1).max() < 0.1  # a few cm


def test_cameras_are_seeded(anny):
    seq = generate(_spec(CASES["orbit"], frames=6), anny)
    a = cameras.make_camera("handheld", seq, anny, SIZE, seed=1)
    b = cameras.make_camera("handheld", seq, anny, SIZE, seed=1)
    c = cameras.make_camera("handheld", seq, anny, SIZE, seed=2)
    np.testing.assert_array_equal(a.world_to_camera, b.world_to_camera)
    assert not np.array_equal(a.world_to_camera, c.world_to_camera)
    with pytest.raises(ValueError, match="unknown camera"):
        cameras.make_camera("dolly", seq, anny, SIZE)


# --- ground truth --------------------------------------------------------------------------


def test_ground_truth_dataset_validates_and_holds_the_rendered_camera(corpus):
    out, rendered = corpus
    report = validate(out / video.GROUND_TRUTH_DIR)
    assert report.ok, report.lines()
    ds = open_dataset(out / video.GROUND_TRUTH_DIR)
    assert sorted(ds.sequence_ids) == sorted(seq.sequence_id for seq, _ in rendered.values())
    for seq, r in rendered.values():
        gt, cam = _ground_truth(r)
        traj, src = gt.trajectories["kinematic"], seq.trajectories["kinematic"]
        np.testing.assert_array_equal(traj.camera.world_to_camera, cam.world_to_camera)
        np.testing.assert_array_equal(traj.camera.intrinsics, cam.intrinsics)
        assert (traj.camera.width, traj.camera.height) == SIZE
        np.testing.assert_array_equal(traj.body.root_pos, src.body.root_pos)
        np.testing.assert_array_equal(traj.object.pos, src.object.pos)
        assert gt.source_uri == str(r.video.resolve()) and len(gt.source_sha256) == 64


def test_render_sequence_refuses_bad_arguments_and_duplicates(corpus, anny):
    out, rendered = corpus
    seq, _ = rendered["static"]
    with pytest.raises(ValueError, match="even"):
        video.render_sequence(seq, anny, out / "x", size=(95, 72))
    with pytest.raises(ValueError, match="unknown camera"):
        video.render_sequence(seq, anny, out / "x", size=SIZE, camera="crane")
    with pytest.raises(ValueError, match="already holds"):
        video.render_sequence(seq, anny, out, size=SIZE)


def test_out_dir_is_a_corpus_of_videos_named_by_ground_truth_id(corpus):
    """The job's corpus enumeration finds exactly the videos, each with its sidecar and the
    ground-truth id; ingest accepts them (sidecar schema, template, decode)."""
    from hahoi_batch.atomic import sha256_file
    from hahoi_batch.config import Corpus, IngestConfig, load_job
    from hahoi_batch.corpus import enumerate_corpus
    from hahoi_batch.stages.ingest import ingest

    out, rendered = corpus
    job = load_job(REPO / "jobs" / "benchmark.yaml")
    assert job.corpus.inputs == [str((REPO / "out" / "benchmark-corpus").resolve())]
    assert job.output == str((REPO / "out" / "benchmark").resolve())
    items = enumerate_corpus(Corpus(inputs=[str(out)], include=job.corpus.include))
    assert sorted(i.sequence_id for i in items) == sorted(seq.sequence_id for seq, _ in rendered.values())
    assert {i.kind for i in items} == {"video"}
    for item in items:
        got = ingest(item.sequence_id, item.uri, item.uri, item.kind, sha256_file(item.uri)[0], item.sidecar, IngestConfig())
        assert got.video.frame_count == FRAMES and got.template is not None
    # the default include patterns (video + *.synth.json) find the same inputs: no spec leaks in
    assert len(enumerate_corpus(Corpus(inputs=[str(out)]))) == len(items)


# --- CLI and speed -------------------------------------------------------------------------


def test_cli_synth(tmp_path, capsys):
    from hahoi_batch.cli import main

    out = tmp_path / "corpus"
    assert main(["synth", str(out), "--sequences", "2", "--frames", "4", "--size", "64x48", "--camera", "orbit", "--device", "cpu"]) == 0
    captured = capsys.readouterr()
    assert "[2/2]" in captured.err and str(out / "ground_truth") in captured.out
    ds = open_dataset(out / "ground_truth")
    assert sorted(ds.sequence_ids) == ["synth-carry-box-000001", "synth-lift-box-000000"]
    for sid in ds.sequence_ids:
        assert probe(out / sid / f"{sid}.mp4").frame_count == 4
    assert validate(out / "ground_truth").ok
    for bad in (["--size", "65x48"], ["--size", "big"], ["--sequences", "0"], ["--camera", "crane"], ["--frames", "1"]):
        assert main(["synth", str(tmp_path / "other"), *bad]) == 2, bad
    assert main(["synth", str(out)]) == 2  # not empty
    assert "not an empty directory" in capsys.readouterr().err


def test_render_speed_640x480(tmp_path, anny):
    """A 100-frame 640x480 clip (static camera, shadows, H.264, masks, depth) in under a minute."""
    seq = generate(SynthSpec(seed=4, motion="carry", object="box", frames=100), anny)
    started = time.perf_counter()
    r = video.render_sequence(seq, anny, tmp_path, size=(640, 480), device="cpu", ground_truth=False)
    total = time.perf_counter() - started
    print(f"\nrender speed: 100 frames 640x480 in {r.seconds:.1f} s = {r.fps:.1f} frames/s ({total:.1f} s with the files)", file=sys.stderr)
    assert probe(r.video).frame_count == 100
    assert total < 60.0
