"""Benchmarks (not tests): write/validate throughput, runner overhead, stage timings.

    python tools/bench.py contract --sequences 100 --frames 300     # shard writer + validator
    python tools/bench.py runner --sequences 500 --frames 4         # runner overhead per sequence
    python tools/bench.py physics --worlds 512 4096 16384 --device cuda:0   # simulation + PPO to success
    python tools/bench.py physics --prepare-only --problems P.npz    # CPU: write the inputs for a GPU run
    python tools/bench.py physics-cpu --frames 300                   # CPU controller (mpc) on the synthetic set + engine steps/s
    python tools/bench.py contact --frames 90                        # contact stage on perturbed ground truth: Pen, contact distance, CD-o, s
    python tools/bench.py contact --frames 300 --motions lift/box --stages # 300 frames through the four stages, seconds per stage
    python tools/bench.py human --frames 90                          # human stage: synthetic accuracy, real-video QC, speed
    python tools/bench.py object --frames 60 --size 320x240          # object stage: pose / ADD-S / CD-o / mask IoU, fps
    python tools/bench.py human-fit --prepare-only --inputs .relay5/human_fit.npz --frames 1500   # CPU: keypoints for a GPU run
    python tools/bench.py human-fit --inputs .relay5/human_fit.npz --device cuda                  # issue #6: fit time
    python tools/bench.py object-track --prepare-only --inputs .relay5/object --size 640x480      # CPU: rendered cases
    python tools/bench.py object-track --inputs .relay5/object --device cuda:0                    # issue #7: tracker fps
    python tools/bench.py scale --table                              # rendered corpus on a loopback multi-node Ray cluster (--full: 64 x 300 frames)

Each prints one JSON line of results (medians where repeated) and the machine it ran on; copy the
figures into docs/benchmarks.md with the date and command.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
REPO = Path(__file__).resolve().parents[1]


def machine() -> dict:
    return {"host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine()}


def bench_contract(args) -> dict:
    """Write a sequences x frames dataset with the shard writer, then validate it in a child
    process (peak RSS of the validator = its ru_maxrss)."""
    from hahoi_batch.bodies import load_body
    from hahoi_batch.export.shard import DatasetWriter
    from hahoi_batch.synth.motion import SynthSpec, generate

    body = load_body("anny")
    distinct = min(args.sequences, args.distinct)
    motions = ["lift", "carry", "push", "sit"]
    t0 = time.perf_counter()
    base = [generate(SynthSpec.from_dict({"seed": i, "motion": motions[i % 4], "object": "chair" if i % 4 == 3 else "box",
                                          "frames": args.frames}), body) for i in range(distinct)]
    gen_s = time.perf_counter() - t0
    root = Path(tempfile.mkdtemp(prefix="hahoi-bench-")) / "ds"
    writer = DatasetWriter.create(root, body, shard_size=args.shard_size)
    seqs = []
    for i in range(args.sequences):
        s = copy.copy(base[i % distinct])
        s.sequence_id = f"bench-{i:06d}"
        seqs.append(s)
    t0 = time.perf_counter()
    for start in range(0, len(seqs), args.shard_size):
        with writer.shard(start // args.shard_size) as shard:
            for s in seqs[start:start + args.shard_size]:
                shard.add(s)
    write_s = time.perf_counter() - t0
    frames = args.sequences * args.frames
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    # peak RSS from VmHWM: ru_maxrss survives execve on Linux, so it would report this (parent) process's
    # footprint at fork time instead of the validator's
    code = ("import re,sys,time;from hahoi_batch.validate import validate;t=time.perf_counter();"
            "r=validate(sys.argv[1]);d=time.perf_counter()-t;"
            "print(r.ok, d, re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))")
    out = subprocess.run([sys.executable, "-c", code, str(root)], capture_output=True, text=True, check=True).stdout.split()
    ok, validate_s, rss_kb = out[0] == "True", float(out[1]), int(out[2])
    return {
        "bench": "contract", "sequences": args.sequences, "frames_per_sequence": args.frames, "frames": frames,
        "dataset_mb": round(size / 2**20, 1), "generate_s": round(gen_s, 2),
        "write_s": round(write_s, 2), "write_frames_per_s": round(frames / write_s, 1),
        "validate_ok": ok, "validate_s": round(validate_s, 2), "validate_frames_per_s": round(frames / validate_s, 1),
        "validate_peak_rss_mb": round(rss_kb / 1024, 1), "root": str(root),
    }


def bench_runner(args) -> dict:
    """Convert a corpus of tiny synthetic sequences; report runner overhead per sequence."""
    import yaml

    tmp = Path(tempfile.mkdtemp(prefix="hahoi-bench-runner-"))
    corpus = tmp / "corpus"
    corpus.mkdir()
    motions = ["lift", "carry", "push", "sit"]
    for i in range(args.sequences):
        m = motions[i % 4]
        (corpus / f"s{i:06d}.synth.json").write_text(json.dumps({"seed": i, "motion": m, "object": "chair" if m == "sit" else "box", "frames": args.frames}))
    # the runner's own work (ingest, synth, shards): physics with the paper's defaults (512 worlds,
    # 2000 PPO updates) would be the whole measurement on a CPU
    job = {"name": "bench", "corpus": {"inputs": [str(corpus)]}, "output": str(tmp / "out"), "shard_size": args.shard_size,
           "progress_interval_s": 30, "stages": {"physics": {"enabled": False}}}
    (tmp / "job.yaml").write_text(yaml.safe_dump(job))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(tmp / "job.yaml"), "--no-validate"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    report = json.loads((tmp / "out" / "job_report.json").read_text())
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {
        "bench": "runner", "sequences": args.sequences, "frames_per_sequence": args.frames,
        "process_wall_s": round(wall, 2), "job_wall_s": report["wall_seconds"],
        "stage_seconds": report["runner"]["stage_seconds"], "parallelism": report["runner"]["parallelism"],
        "overhead_s_per_sequence": report["runner"]["overhead_seconds_per_sequence"],
        "stages": report["stages"], "driver_peak_rss_mb": round(rss, 1),
    }


# --- physics --------------------------------------------------------------------------------------


def _save_problems(path: Path, problems) -> None:
    """Physics problems (``stages.physics.stage.Problem``) -> one .npz (arrays + JSON, no pickle),
    so a machine without the body model (the GPU box) can rebuild them."""
    import dataclasses

    import numpy as np

    arrays, meta = {}, []
    for i, p in enumerate(problems):
        spec_meta = {}
        for f in dataclasses.fields(p.spec):
            v = getattr(p.spec, f.name)
            if isinstance(v, np.ndarray):
                arrays[f"{i}.spec.{f.name}"] = v
            else:
                spec_meta[f.name] = v
        for f in dataclasses.fields(p.reference):
            arrays[f"{i}.ref.{f.name}"] = getattr(p.reference, f.name)
        for k, (v, fc) in enumerate(p.mesh.hulls):
            arrays[f"{i}.hull{k}.v"], arrays[f"{i}.hull{k}.f"] = np.asarray(v), np.asarray(fc)
        arrays[f"{i}.mesh.v"], arrays[f"{i}.mesh.f"] = np.asarray(p.mesh.vertices), np.asarray(p.mesh.faces)
        arrays[f"{i}.control_times"], arrays[f"{i}.frame_times"] = p.control_times, p.frame_times
        meta.append({"sequence_id": p.sequence_id, "spec": spec_meta, "hulls": len(p.mesh.hulls),
                     "mass": p.mesh.mass, "category": p.mesh.category})
    arrays["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _load_problems(path: Path):
    import numpy as np

    from hahoi_batch.stages.physics.env import Reference
    from hahoi_batch.stages.physics.mjcf import HumanoidSpec
    from hahoi_batch.stages.physics.stage import Problem
    from hahoi_batch.structures import ObjectMesh

    z = np.load(path, allow_pickle=False)
    meta = json.loads(str(z["meta"]))
    problems = []
    for i, m in enumerate(meta):
        spec_kw = {k[len(f"{i}.spec."):]: z[k] for k in z.files if k.startswith(f"{i}.spec.")}
        for k, v in m["spec"].items():
            spec_kw[k] = tuple(tuple(x) for x in v) if k in ("link_members", "link_anchors") else (tuple(v) if isinstance(v, list) else v)
        ref_kw = {k[len(f"{i}.ref."):]: z[k] for k in z.files if k.startswith(f"{i}.ref.")}
        hulls = [(z[f"{i}.hull{k}.v"], z[f"{i}.hull{k}.f"]) for k in range(m["hulls"])]
        mesh = ObjectMesh(z[f"{i}.mesh.v"], z[f"{i}.mesh.f"], category=m["category"], mass=m["mass"], hulls=hulls)
        problems.append(Problem(m["sequence_id"], HumanoidSpec(**spec_kw), mesh, Reference(**ref_kw),
                                z[f"{i}.control_times"], z[f"{i}.frame_times"]))
    return problems


def bench_human(args) -> dict:
    """Human stage on rendered synthetic videos (static and hand-held cameras: world MPJPE after
    first-frame alignment, PA-MPJPE, root error, Acc-h against ground truth, with the rendered
    intrinsics) and on the real sample videos when ``../shared/samples`` exists (QC figures).
    ``--landmarks exact`` fits the ground truth's exact landmarks as well (``synth.landmarks``), so
    that the detector's share of the error shows. Speed: keypoints and fit milliseconds per frame
    (medians, embedded detector only)."""
    import statistics

    import numpy as np

    from hahoi_batch.bodies import load_body
    from hahoi_batch.fitting.metrics import human_metrics, main_joint_indices
    from hahoi_batch.stages.human import reconstruct_human
    from hahoi_batch.synth.landmarks import ExactKeypoints
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import load_masks, render_sequence

    body = load_body("anny")
    main = main_joint_indices(body)
    result = {"bench": "human", "synthetic": [], "real": []}
    kp_ms, fit_ms = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for camera in args.cameras:
            for k, (motion, obj) in enumerate(m.split("/") for m in args.motions):
                spec = SynthSpec.from_dict({"seed": 100 + k, "motion": motion, "object": obj, "frames": args.frames})
                seq = generate(spec, body)
                rendered = render_sequence(seq, body, Path(tmp) / camera, size=(640, 480), camera=camera, ground_truth=False)
                gt = rendered.sequence.trajectories["kinematic"]
                K = np.asarray(gt.camera.intrinsics[0], np.float64)
                for source in args.landmarks:
                    detector = None if source == "mediapipe" else ExactKeypoints(body, gt, load_masks(rendered.masks)["person"])
                    res = reconstruct_human(rendered.video, body, intrinsics=K, detector=detector)
                    row = {"sequence": seq.sequence_id, "camera": camera, "landmarks": source, "frames": len(res.times),
                           **{k2: round(v, 1) for k2, v in human_metrics(res.body.joint_pos[:, main], gt.body.joint_pos[:, main], seq.fps).items()},
                           "reproj_frac": round(res.qc["reproj_median_frac"], 4), "below_ground_m": round(res.qc["below_ground_max_m"], 3),
                           "keypoints_ms": round(res.timings["keypoints_ms_per_frame"], 1), "fit_ms": round(res.timings["fit_ms_per_frame"], 1)}
                    print("partial " + json.dumps(row), flush=True)
                    result["synthetic"].append(row)
                    if source == "mediapipe":
                        kp_ms.append(res.timings["keypoints_ms_per_frame"])
                        fit_ms.append(res.timings["fit_ms_per_frame"])
    samples = Path(__file__).resolve().parents[1].parent / "shared" / "samples"
    for video in sorted(samples.glob("*.mp4")) if samples.is_dir() else []:
        res = reconstruct_human(video, body)
        row = {"video": video.name, "frames": len(res.times), **res.qc,
               "keypoints_ms": round(res.timings["keypoints_ms_per_frame"], 1), "fit_ms": round(res.timings["fit_ms_per_frame"], 1)}
        print("partial " + json.dumps(row), flush=True)
        result["real"].append(row)
        kp_ms.append(res.timings["keypoints_ms_per_frame"])
        fit_ms.append(res.timings["fit_ms_per_frame"])
    for camera in args.cameras:
        for source in args.landmarks:
            rows = [r for r in result["synthetic"] if r["camera"] == camera and r["landmarks"] == source]
            if rows:
                key = f"median_{camera}" if source == "mediapipe" else f"median_{camera}_{source}"
                result[key] = {k: statistics.median(r[k] for r in rows) for k in ("w_mpjpe_mm", "pa_mpjpe_mm", "root_error_mm", "accel_mm_s2")}
    if kp_ms:
        total = [a + b for a, b in zip(kp_ms, fit_ms)]
        result["speed"] = {"keypoints_ms_median": round(statistics.median(kp_ms), 1), "fit_ms_median": round(statistics.median(fit_ms), 1),
                           "frames_per_s_median": round(1000 / statistics.median(total), 1), "torch_threads": __import__("torch").get_num_threads()}
    return result


def bench_object(args) -> dict:
    """Object stage on rendered synthetic videos, with the ground-truth human as the anchor (the
    object stage's own error): per case and mesh source (the template with the default masks, the
    template with exact masks, a fitted primitive, the template at a wrong scale with relative
    depth), median translation error, symmetry-aware rotation error, ADD-S and CD-o [cm] per
    frame, scale error [%] (unscaled), the default masks' IoU against the rendered ones, QC, and
    tracker frames per second."""
    import statistics

    import numpy as np
    import trimesh

    from hahoi_batch.bodies import load_body
    from hahoi_batch.geometry import rotations as rot
    from hahoi_batch.geometry.metrics import chamfer_distance, sample_surface
    from hahoi_batch.geometry.symmetry import rotation_error_deg, symmetries
    from hahoi_batch.stages.human import HumanResult
    from hahoi_batch.stages.ingest import read_sidecar
    from hahoi_batch.stages.object import ObjectConfig, reconstruct_object
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import load_depth, load_masks, render_sequence

    body = load_body("anny")
    W, H = (int(v) for v in args.size.split("x"))
    config = ObjectConfig.model_validate(json.loads(args.config) if args.config else {})
    result = {"bench": "object", "size": args.size, "config": args.config, "rows": []}
    with tempfile.TemporaryDirectory() as tmp:
        for camera in args.cameras:
            for k, (motion, obj) in enumerate(m.split("/") for m in args.motions):
                seq = generate(SynthSpec.from_dict({"seed": 200 + k, "motion": motion, "object": obj, "frames": args.frames,
                                                    "width": W, "height": H}), body)
                r = render_sequence(seq, body, Path(tmp) / camera, size=(W, H), camera=camera, ground_truth=False)
                gt = r.sequence.trajectories["kinematic"]
                T = gt.num_frames
                human = HumanResult(body=gt.body, camera=gt.camera, times=np.arange(T) / seq.fps,
                                    observed=np.ones(T, bool), stance=np.zeros((T, 4), bool))
                gt_masks = load_masks(r.masks)["object"]
                sym = symmetries(seq.mesh.vertices, seq.mesh.faces)
                pts_gt = sample_surface(seq.mesh.vertices, seq.mesh.faces, 500, seed=0)
                for mode in args.modes:
                    sc = read_sidecar(r.sidecar)
                    if mode == "exact-masks":
                        sc["precomputed"] = {"masks": str(r.masks)}
                    if mode in ("primitive", "unscaled"):
                        sc["object"].pop("template")
                        sc["object"].pop("template_unit", None)
                    factor = 1.0
                    if mode == "unscaled":  # image-to-3D output at a wrong scale, with MoGe-style relative depth
                        factor = args.unscaled_factors[k % len(args.unscaled_factors)]
                        mesh_path, depth_path = Path(tmp) / camera / f"unscaled_{k}.ply", Path(tmp) / camera / f"relative_{k}.npz"
                        trimesh.Trimesh(np.asarray(seq.mesh.vertices) * factor, seq.mesh.faces).export(mesh_path)
                        d = load_depth(r.depth)
                        np.savez(depth_path, depth=np.where(d > 0, 0.4 * d + 0.7, 0).astype(np.float32))
                        sc["precomputed"] = {"object_mesh": str(mesh_path), "depth": str(depth_path)}
                    t0 = time.perf_counter()
                    res = reconstruct_object(r.video, human, body, sc, config, keep_masks=True)
                    wall = time.perf_counter() - t0
                    pts = sample_surface(res.mesh.vertices, res.mesh.faces, 500, seed=0)
                    pw = rot.rotate(res.track.quat[:, None].astype(np.float64), pts[None]) + res.track.pos[:, None]
                    gw = rot.rotate(gt.object.quat[:, None].astype(np.float64), pts_gt[None]) + gt.object.pos[:, None]
                    cd = [100 * float(chamfer_distance(pw[t], gw[t])) for t in range(T)]
                    add_s = [100 * float(np.mean(np.min(np.linalg.norm(pw[t][:, None] - gw[t][None], axis=-1), axis=1))) for t in range(T)]
                    terr = np.linalg.norm(res.track.pos - gt.object.pos, axis=1)
                    rerr = rotation_error_deg(res.track.quat, gt.object.quat, sym)
                    seen = gt_masks.reshape(T, -1).any(1)
                    found = np.asarray(res.masks)
                    inter = (found & gt_masks).reshape(T, -1).sum(1)
                    union = (found | gt_masks).reshape(T, -1).sum(1)
                    row = {"sequence": seq.sequence_id, "camera": camera, "mode": mode, "frames": T,
                           "trans_cm": round(100 * float(np.median(terr)), 1),
                           "rot_deg": None if mode == "primitive" else round(float(np.median(rerr)), 1),
                           "scale_err_pct": round(100 * (res.qc["scale"] * factor - 1), 2) if mode == "unscaled" else None,
                           "add_s_cm": round(statistics.median(add_s), 1), "cd_o_cm": round(statistics.median(cd), 1),
                           "mask_iou": round(float(np.median(inter[seen] / np.maximum(union[seen], 1))), 3) if seen.any() else None,
                           "mean_health": round(res.qc["mean_health"], 3), "reregistered": round(res.qc["reregistered_share"], 3),
                           "interpolated": round(res.qc["interpolated_share"], 3),
                           "below_floor_cm": round(100 * res.qc["below_floor_max_m"], 2),
                           "masks_fps": round(T / res.timings["masks_s"], 1), "track_fps": round(res.timings["track_fps"], 2),
                           "wall_s": round(wall, 1)}
                    print("partial " + json.dumps(row), flush=True)
                    result["rows"].append(row)
    for mode in args.modes:
        rows = [r for r in result["rows"] if r["mode"] == mode]
        result[f"median_{mode}"] = {k: statistics.median(r[k] for r in rows) for k in ("trans_cm", "add_s_cm", "cd_o_cm", "mask_iou", "track_fps")
                                    if all(r[k] is not None for r in rows)}
        if mode == "unscaled":
            result[f"median_{mode}"]["abs_scale_err_pct"] = statistics.median(abs(r["scale_err_pct"]) for r in rows)
        if mode != "primitive":
            result[f"median_{mode}"]["rot_deg"] = statistics.median(r["rot_deg"] for r in rows)
    return result


# --- device stage benchmarks (GPU machine: no body-model cache, detector or video decoder) ---------


def _device_body(skinning: str = "auto"):
    """Anny for the device benchmarks. ``skinning``: ``auto`` keeps Anny's default (Warp LBS) where
    Warp can compile CPU kernels, else torch LBS (``lbs``): the GPU machine carries only Warp's CUDA
    build (no ``warp-clang``), and the body model lives on the CPU. The fit never skins the mesh; the
    object stage's occluder does (chunks of 32 frames)."""
    import anny

    from hahoi_batch.bodies.anny import AnnyBody

    if skinning == "auto":
        try:
            import warp

            cpu_ok = (Path(warp.__file__).parent / "bin" / "warp-clang.so").exists()
        except ImportError:
            cpu_ok = False
        skinning = "default" if cpu_ok else "lbs"
    model = anny.Anny(skinning_method=None if skinning == "default" else skinning)
    return AnnyBody(model), skinning


def _npz_meta(path: Path, arrays: dict, meta: dict) -> None:
    import numpy as np

    arrays = dict(arrays)
    arrays["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _git_state() -> dict:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.split("\n")
        return {"head": head or None, "modified": sorted(l[3:] for l in dirty if l.strip())}
    except OSError:
        return {"head": None, "modified": []}


def _cuda_sync(device: str) -> None:
    import torch

    if str(device).startswith("cuda") and torch.cuda.is_available():
        torch.cuda.synchronize()


def bench_human_fit(args) -> dict:
    """Issue #6: the human stage's fit (``stages.human.fit_world``: camera-frame fit, world frame,
    world-frame refinement, forward kinematics) on a long keypoint sequence, on ``--device``.

    ``--prepare-only`` (needs the keypoint models, so run it here): MediaPipe keypoints and camera
    rotations of ``--video`` (default ``../shared/samples/dumbbell_squat.mp4``), played forwards
    and backwards until ``--frames`` frames, written to ``--inputs`` (.npz, no pickle). Without it:
    read ``--inputs`` and time the fit; ``fit_s`` is what ``reconstruct_human`` reports as
    ``timings['fit_s']`` (both fits), ``fit_world_s`` the whole call (skeleton linearisation and
    the final forward kinematics too). ``--warmup-frames`` first runs an untimed fit of that many
    frames (CUDA context, kernels, allocator)."""
    import dataclasses

    import numpy as np

    from hahoi_batch.perception.mediapipe import SequenceKeypoints

    inputs = Path(args.inputs)
    if args.prepare_only:
        from hahoi_batch.perception.camera_motion import CameraMotion, rotation_angles_deg
        from hahoi_batch.perception.mediapipe import MediaPipeKeypoints
        from hahoi_batch.stages.human import intrinsics_prior
        from hahoi_batch.stages.human_config import HumanConfig
        from hahoi_batch.video import iter_frames, probe

        video = Path(args.video) if args.video else Path(__file__).resolve().parents[1].parent / "shared" / "samples" / "dumbbell_squat.mp4"
        cfg = HumanConfig()
        info = probe(video)
        K = intrinsics_prior(info.width, info.height, cfg.hfov_deg)
        motion = CameraMotion(K, cfg.camera_motion)
        det = MediaPipeKeypoints(cfg.keypoints.models_dir, num_threads=cfg.keypoints.threads, hands=cfg.keypoints.hands)
        det.reset()
        frames = []
        t0 = time.perf_counter()
        for _, _, rgb in iter_frames(video):
            fk = det.process(rgb)
            motion.update(rgb, fk.mask)
            fk.mask = None
            frames.append(fk)
        kp_s = time.perf_counter() - t0
        kp = SequenceKeypoints.stack(frames, info.times[: len(frames)], keep_masks=False)
        n = len(kp)
        times = np.asarray(info.times[:n], np.float64)
        fps = (n - 1) / (times[-1] - times[0]) if n > 1 and times[-1] > times[0] else info.fps
        estimate = motion.rotations()[:n]
        turned = float(rotation_angles_deg(estimate).max())
        rotations = estimate if turned > cfg.camera_motion.static_below_deg else np.tile(np.eye(3), (n, 1, 1))
        cycle = np.concatenate([np.arange(n), np.arange(n - 2, 0, -1)]) if n > 2 else np.arange(n)
        idx = np.resize(cycle, args.frames)
        arrays = {f"kp.{f.name}": getattr(kp, f.name)[idx] for f in dataclasses.fields(kp)
                  if f.name not in ("width", "height", "times", "masks")}
        arrays.update({"kp.times": np.arange(args.frames) / fps, "K": K, "rotations": rotations[idx], "source_index": idx})
        meta = {"video": video.name, "width": kp.width, "height": kp.height, "fps": fps, "source_frames": n,
                "frames": args.frames, "camera_rotation_max_deg": turned, "present_fraction": float(kp.present[idx].mean())}
        inputs.parent.mkdir(parents=True, exist_ok=True)
        _npz_meta(inputs, arrays, meta)
        return {"bench": "human-fit-prepare", "inputs": str(inputs), "bytes": inputs.stat().st_size,
                "keypoints_s": round(kp_s, 1), "keypoints_ms_per_frame": round(1000 * kp_s / n, 1), **meta}

    import torch

    from hahoi_batch.stages.human import fit_world
    from hahoi_batch.stages.human_config import HumanConfig

    z = np.load(inputs, allow_pickle=False)
    meta = json.loads(str(z["meta"]))
    kw = {k[3:]: z[k] for k in z.files if k.startswith("kp.")}
    kp_all = SequenceKeypoints(width=int(meta["width"]), height=int(meta["height"]), masks=None, **kw)
    T = min(args.frames, len(kp_all)) if args.frames else len(kp_all)
    K, rotations, fps = z["K"], z["rotations"], float(meta["fps"])

    def head(n):
        return SequenceKeypoints(width=kp_all.width, height=kp_all.height, masks=None,
                                 **{k: v[:n] for k, v in kw.items()})

    t0 = time.perf_counter()
    body, skinning = _device_body(args.skinning)
    load_s = time.perf_counter() - t0
    config = HumanConfig.model_validate({"fit": {"device": args.device, **({"threads": args.threads} if args.threads else {})}})
    result = {"bench": "human-fit", "device": args.device, "frames": T, "video": meta["video"], "source_frames": meta["source_frames"],
              "size": f"{kp_all.width}x{kp_all.height}", "iterations": {"stages": list(config.fit.iterations), "ik": config.fit.ik_iterations,
                                                                         "world": config.fit.world_iterations},
              "skinning": skinning, "body_load_s": round(load_s, 1), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
              "git": _git_state()}
    if args.device.startswith("cuda") and torch.cuda.is_available():
        result["device_name"] = torch.cuda.get_device_name(0)
    if args.warmup_frames:
        t0 = time.perf_counter()
        n = min(args.warmup_frames, T)
        fit_world(head(n), K, fps, body, config, camera_rotations=rotations[:n])
        _cuda_sync(args.device)
        result["warmup"] = {"frames": n, "s": round(time.perf_counter() - t0, 2)}
        print("partial " + json.dumps(result["warmup"]), flush=True)
    runs = []
    for _ in range(args.repeats):
        lines = []
        t0 = time.perf_counter()
        fit, frame, track = fit_world(head(T), K, fps, body, config, log=lines.append, camera_rotations=rotations[:T])
        _cuda_sync(args.device)
        wall = time.perf_counter() - t0
        reproj = float(np.nanmedian(fit.reproj_px)) if np.isfinite(fit.reproj_px).any() else None
        run = {"fit_s": round(fit.seconds, 2), "fit_world_s": round(wall, 2), "fit_ms_per_frame": round(1000 * fit.seconds / T, 2),
               "reproj_median_px": None if reproj is None else round(reproj, 2),
               "reproj_median_frac": None if reproj is None else round(reproj / kp_all.height, 4),
               "present_fraction": round(float(fit.observed.mean()), 3), "up_source": frame.up_source,
               "finite": bool(np.isfinite(track.joint_pos).all()), "shape": [round(float(v), 3) for v in fit.shape], "log": lines}
        if str(args.device).startswith("cuda") and torch.cuda.is_available():
            run["cuda_max_mem_mb"] = round(torch.cuda.max_memory_allocated() / 2**20)
        print("partial " + json.dumps(run), flush=True)
        runs.append(run)
    result["runs"] = runs
    result["torch_threads"] = torch.get_num_threads()
    result["fit_s"] = min(r["fit_s"] for r in runs)
    result["fit_world_s"] = min(r["fit_world_s"] for r in runs)
    result["target_s"] = 30.0
    return result


class _TrackerHostTime:
    """``--host-time``: per tracked frame, the time of ``ObjectTracker.update`` and the part of it
    inside ``wp.launch``. On Warp's CPU device a launch returns when its kernel is done, so the
    difference is the host work that a GPU cannot hide (a GPU frame takes at least that long).
    ``kernel_overlap``: count IoU pixels by the Warp kernel as the tracker does on a GPU (on the
    CPU it would use numpy), so that the host work is the GPU path's. Patches the class while active."""

    def __init__(self, kernel_overlap: bool):
        self.kernel_overlap = kernel_overlap
        self.update_s = self.launch_s = 0.0
        self.frames = 0
        self.inside = False

    def __enter__(self):
        import warp as wp

        from hahoi_batch.perception import object_tracker as ot

        self._wp, self._cls = wp, ot.ObjectTracker
        launch, update, init = wp.launch, ot.ObjectTracker.update, ot.ObjectTracker.__init__
        self._originals = (launch, update, init)  # put back by __exit__
        timer = self

        def timed_launch(*a, **k):
            if not timer.inside:  # e.g. the body occluder's renders
                return launch(*a, **k)
            t0 = time.perf_counter()
            try:
                return launch(*a, **k)
            finally:
                timer.launch_s += time.perf_counter() - t0

        def timed_update(tracker, *a, **k):
            t0 = time.perf_counter()
            timer.inside = True
            try:
                return update(tracker, *a, **k)
            finally:
                timer.inside = False
                timer.update_s += time.perf_counter() - t0
                timer.frames += 1

        def patched_init(tracker, *a, **k):
            init(tracker, *a, **k)
            if timer.kernel_overlap:
                tracker.overlap_on_device = True

        wp.launch, self._cls.update, self._cls.__init__ = timed_launch, timed_update, patched_init
        return self

    def __exit__(self, *exc):
        self._wp.launch, self._cls.update, self._cls.__init__ = self._originals

    def summary(self) -> dict:
        n = max(self.frames, 1)
        return {"frames": self.frames, "kernel_overlap": self.kernel_overlap, "update_ms": round(1000 * self.update_s / n, 2),
                "launch_ms": round(1000 * self.launch_s / n, 2), "host_ms": round(1000 * (self.update_s - self.launch_s) / n, 2)}


def bench_object_track(args) -> dict:
    """Issue #7: the object stage's tracker on rendered synthetic videos at ``--size`` with the
    ground-truth human as the anchor and the renderer's masks as precomputed masks (the
    ``exact-masks`` case of ``bench object``), through ``stages.object.reconstruct_object`` with
    ``ObjectConfig.device = --device`` (Warp renderer of the occluder and of the tracker's
    hypotheses). ``track_fps`` is the stage's own ``timings['track_fps']`` (frames / tracking
    seconds); ``occluder_fps`` the body occluder's rendering, which precedes it.

    ``--prepare-only`` (needs the body model and the video renderer, so run it here): renders the
    cases into ``--inputs`` (a folder: per case ``inputs.npz`` with the human, camera, sidecar and
    ground-truth object poses, plus the renderer's ``masks.npz`` and the ``object.ply`` template).
    ``--warmup`` untimed frames of the first case run first (Warp kernel compilation)."""
    import shutil
    import statistics

    import numpy as np

    root = Path(args.inputs)
    W, H = (int(v) for v in args.size.split("x"))
    if args.prepare_only:
        from hahoi_batch.bodies import load_body
        from hahoi_batch.stages.ingest import read_sidecar
        from hahoi_batch.synth.motion import SynthSpec, generate
        from hahoi_batch.synth.video import render_sequence

        body = load_body("anny")
        cases = []
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            for k, (spec_s, camera) in enumerate(zip(args.motions, args.cameras * len(args.motions))):
                motion, obj = spec_s.split("/")
                seq = generate(SynthSpec.from_dict({"seed": 200 + k, "motion": motion, "object": obj, "frames": args.frames,
                                                    "width": W, "height": H}), body)
                t0 = time.perf_counter()
                r = render_sequence(seq, body, Path(tmp) / camera, size=(W, H), camera=camera, ground_truth=False)
                render_s = time.perf_counter() - t0
                gt = r.sequence.trajectories["kinematic"]
                name = f"{k:02d}_{motion}_{obj}_{camera}"
                d = root / name
                d.mkdir(exist_ok=True)
                shutil.copy(r.masks, d / "masks.npz")
                sc = read_sidecar(r.sidecar)
                shutil.copy(sc["object"]["template"], d / "object.ply")
                sc["object"]["template"] = "object.ply"
                sc.pop("precomputed", None)
                arrays = {f"body.{f}": getattr(gt.body, f) for f in ("shape", "root_pos", "root_quat", "joint_rot", "joint_pos", "hand_pos")}
                arrays.update({"camera.intrinsics": gt.camera.intrinsics, "camera.world_to_camera": gt.camera.world_to_camera,
                               "gt.pos": gt.object.pos, "gt.quat": gt.object.quat,
                               "mesh.vertices": np.asarray(seq.mesh.vertices), "mesh.faces": np.asarray(seq.mesh.faces)})
                meta = {"case": name, "sequence": seq.sequence_id, "motion": motion, "object": obj, "camera": camera,
                        "frames": gt.num_frames, "fps": seq.fps, "width": gt.camera.width, "height": gt.camera.height, "sidecar": sc}
                _npz_meta(d / "inputs.npz", arrays, meta)
                size = sum(p.stat().st_size for p in d.iterdir())
                cases.append({"case": name, "frames": gt.num_frames, "render_s": round(render_s, 1), "bytes": size})
                print("partial " + json.dumps(cases[-1]), flush=True)
        return {"bench": "object-track-prepare", "inputs": str(root), "size": args.size, "cases": cases}

    from hahoi_batch.geometry.symmetry import rotation_error_deg, symmetries
    from hahoi_batch.stages.human import HumanResult
    from hahoi_batch.stages.object import ObjectConfig, reconstruct_object
    from hahoi_batch.structures import BodyTrack, Camera

    t0 = time.perf_counter()
    body, skinning = _device_body(args.skinning)
    load_s = time.perf_counter() - t0
    overrides = json.loads(args.config) if args.config else {}
    config = ObjectConfig.model_validate({**overrides, "device": args.device})

    def load_case(d: Path):
        z = np.load(d / "inputs.npz", allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        T = int(meta["frames"])
        bt = BodyTrack(**{k[5:]: z[k] for k in z.files if k.startswith("body.")})
        cam = Camera(intrinsics=z["camera.intrinsics"], world_to_camera=z["camera.world_to_camera"],
                     width=int(meta["width"]), height=int(meta["height"]))
        human = HumanResult(body=bt, camera=cam, times=np.arange(T) / float(meta["fps"]), observed=np.ones(T, bool),
                            stance=np.zeros((T, 4), bool))
        sc = json.loads(json.dumps(meta["sidecar"]))
        sc["object"]["template"] = str(d / sc["object"]["template"])
        sc["precomputed"] = {"masks": str(d / "masks.npz")}
        return z, meta, human, sc

    import warp as wp

    wp.config.quiet = True
    dev = wp.get_device(args.device)
    result = {"bench": "object-track", "device": args.device, "device_name": dev.name if dev.is_cuda else "cpu", "size": args.size,
              "skinning": skinning, "body_load_s": round(load_s, 1), "warp": wp.__version__,
              "tracker": {k: getattr(config.tracker, k) for k in ("hypotheses", "rounds", "elites", "render_size", "register_yaws", "register_keep")},
              "occluder_max_side": config.occluder_max_side, "git": _git_state(), "rows": []}
    dirs = sorted(p for p in root.iterdir() if (p / "inputs.npz").exists())
    if args.cases:
        dirs = dirs[: args.cases]
    if args.warmup and dirs:
        from hahoi_batch.perception.object_tracker import ObjectTracker
        from hahoi_batch.perception.precomputed_object import load_object_masks
        from hahoi_batch.stages.object import BodyOccluder, canonical_mesh

        t0 = time.perf_counter()
        z, meta, human, sc = load_case(dirs[0])
        n = min(args.warmup, len(human.times))
        masks = load_object_masks(sc["precomputed"]["masks"], len(human.times), human.camera.width, human.camera.height)
        occ = BodyOccluder(body, human.body, human.camera, config.occluder_max_side, device=config.device)
        mesh, _ = canonical_mesh(sc, config)
        tr = ObjectTracker(mesh, config.tracker, device=config.device)
        K, E = human.camera.intrinsics.astype(np.float64), human.camera.world_to_camera.astype(np.float64)
        for t in range(n):
            occ.render(t)
            hint = float(np.linalg.norm(E[t][:, :3] @ human.body.root_pos[t].astype(np.float64) + E[t][:, 3]))
            tr.update(masks[t], K[t], E[t], occ.full(t), None, hint, hands=human.body.hand_pos[t].astype(np.float64))
        wp.synchronize_device(args.device)
        result["warmup"] = {"frames": n, "s": round(time.perf_counter() - t0, 2)}
        print("partial " + json.dumps(result["warmup"]), flush=True)
    host = _TrackerHostTime(kernel_overlap=not dev.is_cuda) if args.host_time else None
    for d in dirs:
        z, meta, human, sc = load_case(d)
        T = len(human.times)
        t0 = time.perf_counter()
        with host or contextlib.nullcontext():
            res = reconstruct_object(d / "video.mp4", human, body, sc, config)
        wp.synchronize_device(args.device)
        wall = time.perf_counter() - t0
        gt_pos, gt_quat = z["gt.pos"].astype(np.float64), z["gt.quat"].astype(np.float64)
        sym = symmetries(z["mesh.vertices"], z["mesh.faces"])
        terr = np.linalg.norm(res.track.pos - gt_pos, axis=1)
        rerr = rotation_error_deg(res.track.quat, gt_quat, sym)
        row = {"case": meta["case"], "frames": T, "size": f"{meta['width']}x{meta['height']}",
               "track_fps": round(res.timings["track_fps"], 2), "track_s": round(res.timings["track_s"], 2),
               "occluder_fps": round(T / res.timings["masks_s"], 1), "wall_s": round(wall, 2),
               "trans_cm": round(100 * float(np.median(terr)), 1), "rot_deg": round(float(np.median(rerr)), 1),
               "mean_health": round(res.qc["mean_health"], 3), "reregistrations": int(res.qc["reregistrations"]),
               "interpolated": round(res.qc["interpolated_share"], 3)}
        print("partial " + json.dumps(row), flush=True)
        result["rows"].append(row)
    if host:
        result["host_time"] = host.summary()
    if result["rows"]:
        result["track_fps_median"] = statistics.median(r["track_fps"] for r in result["rows"])
        frames = sum(r["frames"] for r in result["rows"])
        result["track_fps_overall"] = round(frames / sum(r["track_s"] for r in result["rows"]), 2)
    if args.profile and dirs:
        # after the timed runs, so that the profiler's overhead stays out of track_fps
        import cProfile
        import io
        import pstats

        z, meta, human, sc = load_case(dirs[-1])
        prof = cProfile.Profile()
        prof.enable()
        reconstruct_object(dirs[-1] / "video.mp4", human, body, sc, config)
        wp.synchronize_device(args.device)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(args.profile)
        print(f"profile of {meta['case']} ({len(human.times)} frames), by own time:\n" + buf.getvalue(), flush=True)
    result["target_fps"] = 30.0
    return result


def bench_physics(args) -> dict:
    """Simulation throughput of ``HOIEnv`` (CUDA graph step loop on CUDA devices) for each world
    count, then PPO with the paper's defaults (``ppo.num_envs`` worlds per sequence) on synthetic
    lift / carry sequences until the deterministic rollout succeeds (or ``--train-seconds``).

    Throughput counts world-steps: worlds x control steps per second (policy rate, 30 Hz of
    simulated time each) and worlds x physics steps per second (control x ``sim.substeps``); the
    timed loop steps every world with zero residual (PD replay) and resets finished worlds to random
    reference frames, as training does. With ``--problems`` the inputs come from a file written by
    ``--prepare-only`` (the GPU machine has no body model); else they are built here."""
    import torch
    import warp as wp

    wp.config.quiet = True
    from hahoi_batch.stages.physics.config import PhysicsConfig
    from hahoi_batch.stages.physics.env import HOIEnv
    from hahoi_batch.stages.physics.ppo import Budget, PPOTrainer
    from hahoi_batch.stages.physics.stage import build_env, prepare

    overrides = json.loads(args.config) if args.config else {}
    config = PhysicsConfig.model_validate(overrides)
    problems_path = Path(args.problems) if args.problems else None
    if problems_path is None or args.prepare_only:
        from hahoi_batch.bodies import load_body
        from hahoi_batch.synth.motion import SynthSpec, generate

        body = load_body("anny")
        t0 = time.perf_counter()
        problems = []
        for i, motion in enumerate(args.motions):
            seq = generate(SynthSpec.from_dict({"seed": i, "motion": motion, "object": "box", "frames": args.frames}), body)
            problems.append(prepare(seq, body, config))
        prep_s = time.perf_counter() - t0
        if args.prepare_only:
            _save_problems(problems_path, problems)
            return {"bench": "physics-prepare", "problems": str(problems_path), "sequences": [p.sequence_id for p in problems],
                    "frames": args.frames, "prepare_s": round(prep_s, 1), "bytes": problems_path.stat().st_size}
    else:
        problems = _load_problems(problems_path)
    device = args.device
    dev = wp.get_device(device)
    result = {"bench": "physics", "device": device, "device_name": dev.name if dev.is_cuda else "cpu",
              "substeps": config.sim.substeps, "control_fps": config.sim.control_fps, "throughput": [], "training": []}

    def sync():
        wp.synchronize_device(device)

    def emit(part):
        print(f"partial t={time.perf_counter() - t_start:.0f}s " + json.dumps(part), flush=True)

    def make_env(N):
        """N worlds cycling over the problems; falls back to eager stepping (and keeps it for the
        rest of the run) when the CUDA graph capture fails."""
        nonlocal config
        refs = [problems[i % len(problems)] for i in range(N)]
        try:
            return HOIEnv([p.spec for p in refs], [p.mesh for p in refs], [p.reference for p in refs], config, device=device)
        except Exception as e:
            if not (config.sim.use_cuda_graph and wp.get_device(device).is_cuda):
                raise
            print(f"CUDA graph capture failed ({type(e).__name__}: {e}); continuing without graphs", flush=True)
            result["graph_error"] = f"{type(e).__name__}: {e}"
            config = config.model_copy(update={"sim": config.sim.model_copy(update={"use_cuda_graph": False})})
            return HOIEnv([p.spec for p in refs], [p.mesh for p in refs], [p.reference for p in refs], config, device=device)

    t_start = time.perf_counter()
    for N in args.worlds:
        print(f"building {N} worlds (t={time.perf_counter() - t_start:.0f}s)", flush=True)
        try:
            t0 = time.perf_counter()
            env = make_env(N)
            build_s = time.perf_counter() - t0
            gen = torch.Generator(device=env.torch_device).manual_seed(0)

            def reset(ids):
                frames = (torch.rand(ids.shape[0], generator=gen, device=env.torch_device) * (env.ref_len[ids] - 1).float()).long()
                env.reset(ids, frames)

            reset(torch.arange(N, device=env.torch_device))
            zero = torch.zeros(N, env.num_actions, device=env.torch_device)
            t0 = time.perf_counter()
            env.step(zero)
            sync()
            first_s = time.perf_counter() - t0
            for _ in range(args.warmup):
                env.step(zero)
            sync()
            resets = 0
            t0 = time.perf_counter()
            for _ in range(args.steps):
                _, _, term, trunc = env.step(zero)
                ids = (term | trunc).nonzero().squeeze(1)
                if ids.numel():
                    resets += int(ids.numel())
                    reset(ids)
            sync()
            dt = time.perf_counter() - t0
            part = {"worlds": N, "build_s": round(build_s, 1), "first_step_s": round(first_s, 2), "cuda_graph": env.graph is not None,
                    "control_steps_per_s": round(args.steps / dt, 1),
                    "world_control_steps_per_s": round(args.steps * N / dt),
                    "world_physics_steps_per_s": round(args.steps * N * config.sim.substeps / dt),
                    "realtime_factor_per_world": round(args.steps / config.sim.control_fps / dt, 2),
                    "resets_per_step": round(resets / args.steps, 1), "finite": bool(torch.isfinite(env.humanoid_q).all())}
            del env
        except Exception as e:  # report and go on with the next size
            part = {"worlds": N, "error": f"{type(e).__name__}: {e}"}
        emit(part)
        result["throughput"].append(part)

    for p in problems[: args.train_sequences]:
        try:
            t0 = time.perf_counter()
            env = build_env([p], config, device)
            build_s = time.perf_counter() - t0
            print(f"training {p.sequence_id}: {env.num_envs} worlds, built in {build_s:.1f} s", flush=True)
            trainer = PPOTrainer(env, config, config.ppo.num_envs, tag=p.sequence_id)
            res = trainer.train(Budget(wall_seconds=args.train_seconds))
            t0 = time.perf_counter()
            roll = trainer.rollout(with_penetration=False)
            sync()
            rollout_s = time.perf_counter() - t0
            L = int(roll.length[0])
            last = res.history[-1] if res.history else {}
            part = {"sequence": p.sequence_id, "control_frames": L, "worlds": env.num_envs, "build_s": round(build_s, 1),
                    "solved": res.solved, "stop_reason": res.stop_reason, "train_s": round(res.wall_seconds, 1),
                    "iterations": res.iterations, "env_steps": res.env_steps,
                    "iteration_s": round(res.wall_seconds / max(res.iterations, 1), 3),
                    "rollout_success": bool(roll.success[0]), "terminated_at": int(roll.terminated_at[0]),
                    "body_error_m": round(float(roll.body_error[:L, 0].mean()), 4),
                    "object_error_m": round(float(roll.object_error[:L, 0].mean()), 4), "rollout_s": round(rollout_s, 1),
                    "time_to_success_s": round(build_s + res.wall_seconds, 1) if res.solved else None,
                    "last_iteration": {k: round(float(v), 4) for k, v in last.items()}}
            del env, trainer
        except Exception as e:
            part = {"sequence": p.sequence_id, "error": f"{type(e).__name__}: {e}"}
        emit(part)
        result["training"].append(part)
    return result


def bench_contact(args) -> dict:
    """The contact stage on perturbed synthetic ground truth (``synth.perturb``: the object offset by
    2-5 cm and 5-15 degrees, the fingers opened): per sequence, Pen / CD-h / CD-o of tau0 and tau*
    against the ground truth, the mean distance of the ground truth's contact vertices (within 5 mm
    of the object there) to the object in tau0 and tau*, and the stage's seconds (proposals +
    four optimisation stages + QC; ``--stages``: each stage's seconds and ms per iteration too)."""
    import numpy as np
    import torch

    from hahoi_batch.bodies import load_body
    from hahoi_batch.contact.metrics import contact_distance_cm, ground_truth_contacts
    from hahoi_batch.evaluate import evaluate_sequences
    from hahoi_batch.stages.contact import refine_sequence
    from hahoi_batch.stages.contact_config import ContactConfig
    from hahoi_batch.stages.qc import kinematic_qc
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.perturb import perturb

    config = ContactConfig.model_validate({"threads": args.threads, **(json.loads(args.config) if args.config else {})})
    body = load_body("anny")
    result = {"bench": "contact", "frames": args.frames, "threads": torch.get_num_threads() if args.threads is None else args.threads,
              "sequences": []}
    for pair in args.motions:
        motion, obj = pair.split("/")
        for seed in args.seeds:
            gt = generate(SynthSpec.from_dict({"seed": seed, "motion": motion, "object": obj, "frames": args.frames}), body)
            tau0 = perturb(gt, body, seed=seed + 1)
            tau0.qc.update(kinematic_qc(tau0.trajectories["kinematic"], tau0.mesh, body, tau0.fps))
            t0 = time.perf_counter()
            report = {}
            seq = refine_sequence(tau0, body, config, report=report)
            seconds = time.perf_counter() - t0
            contacts = ground_truth_contacts(body, gt.trajectories["kinematic"], gt.mesh)
            row = {"sequence": gt.sequence_id, "seconds": round(seconds, 1), "segments": report.get("segments"),
                   "perturb_cm": round(tau0.qc["perturb_translation_cm"], 2), "perturb_deg": round(tau0.qc["perturb_rotation_deg"], 1)}
            for kind in ("coarse", "kinematic"):
                s = evaluate_sequences(seq, gt, body, kind=kind)
                row[kind] = {"pen_cm": round(s.pen, 4), "cd_h_cm": round(s.cd_h, 3), "cd_o_cm": round(s.cd_o, 3),
                             "acc_o": round(s.acc_o, 3), "gt_contact_cm": round(contact_distance_cm(body, seq.trajectories[kind], seq.mesh, contacts) or float("nan"), 3)}
            if args.stages:
                row["stage_seconds"] = {k: round(v, 1) for k, v in report.get("seconds", {}).items()}
            print("partial " + json.dumps(row), flush=True)
            result["sequences"].append(row)
    rows = result["sequences"]
    med = lambda kind, key: float(np.median([r[kind][key] for r in rows]))  # noqa: E731
    result["summary"] = {
        **{f"{key}_{kind}": med(kind, key) for kind in ("coarse", "kinematic") for key in ("pen_cm", "cd_o_cm", "gt_contact_cm")},
        "pen_ratio_median": float(np.median([r["coarse"]["pen_cm"] / max(r["kinematic"]["pen_cm"], 1e-9) for r in rows])),
        "cd_o_no_worse_5pct": sum(r["kinematic"]["cd_o_cm"] <= 1.05 * r["coarse"]["cd_o_cm"] for r in rows),
        "gt_contact_below_1cm": sum(r["kinematic"]["gt_contact_cm"] < 1.0 for r in rows),
        "pen_5x": sum(r["kinematic"]["pen_cm"] * 5 <= r["coarse"]["pen_cm"] for r in rows),
        "count": len(rows),
        "median_seconds": float(np.median([r["seconds"] for r in rows])),
    }
    return result


def bench_plan(args) -> dict:
    """Planning a corpus of ``--entries`` inputs listed in a ``.txt`` manifest (``runner.driver.plan``:
    enumeration with sidecar lookup, sequence ids, shard assignment, manifest checks): seconds and
    peak RSS of a fresh process doing only that. With ``--files`` the entries exist (empty files,
    every 10th with a sidecar naming its sequence id), so the sidecar lookups hit the file system."""
    tmp = Path(tempfile.mkdtemp(prefix="hahoi-bench-plan-"))
    corpus = tmp / "corpus"
    lines = []
    t0 = time.perf_counter()
    for i in range(args.entries):
        rel = f"v{i // 1000:03d}/clip-{i:06d}.mp4"
        lines.append(rel)
        if args.files:
            f = corpus / rel
            f.parent.mkdir(parents=True, exist_ok=True)
            f.touch()
            if i % 10 == 0:
                f.with_suffix(".json").write_text(json.dumps({"sequence_id": f"named-{i:06d}"}))
    corpus.mkdir(parents=True, exist_ok=True)
    (corpus / "corpus.txt").write_text("\n".join(lines) + "\n")
    make_s = time.perf_counter() - t0
    code = ("import json,re,sys,time;from hahoi_batch.config import Job;from hahoi_batch.runner.driver import plan;"
            "job=Job.model_validate(json.loads(sys.argv[1]));st=lambda k: re.search(k+r':\\s+(\\d+)', open('/proc/self/status').read()).group(1);"
            "r0=st('VmRSS');t=time.perf_counter();p=plan(job);d=time.perf_counter()-t;"
            "print(len(p.items), len(p.shards), len(p.todo), d, st('VmHWM'), r0)")
    job = {"name": "plan", "corpus": {"inputs": [str(corpus / "corpus.txt")]}, "output": str(tmp / "out"), "shard_size": args.shard_size}
    out = subprocess.run([sys.executable, "-c", code, json.dumps(job)], capture_output=True, text=True, check=True).stdout.split()
    items, shards, todo, plan_s, rss_kb, base_kb = int(out[0]), int(out[1]), int(out[2]), float(out[3]), int(out[4]), int(out[5])
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    return {"bench": "plan", "entries": args.entries, "files": args.files, "shard_size": args.shard_size,
            "items": items, "shards": shards, "todo_shards": todo, "plan_s": round(plan_s, 2),
            "peak_rss_mb": round(rss_kb / 1024, 1), "rss_after_imports_mb": round(base_kb / 1024, 1), "make_corpus_s": round(make_s, 1)}


def bench_bad_inputs(args) -> dict:
    """The generated bad-input corpus (``synth.bad_inputs``) through ``jobs/bad_inputs.yaml`` in
    one job: each case's outcome, whether it is the expected one, and the peak RSS of its stage
    tasks; the job's wall time. ``--table`` prints the markdown table of docs/benchmarks.md."""
    import shutil

    import yaml

    from hahoi_batch.runner.outcomes import outcomes
    from hahoi_batch.synth.bad_inputs import CORPUS_DIR, write_bad_inputs

    tmp = Path(args.out or tempfile.mkdtemp(prefix="hahoi-bench-bad-"))
    cases = write_bad_inputs(tmp)
    job = yaml.safe_load((REPO / "jobs" / "bad_inputs.yaml").read_text())
    job.update(corpus={"inputs": [str(tmp / CORPUS_DIR)]}, output=str(tmp / "dataset"), work_dir=str(tmp / "work"))
    if args.no_contact:
        job["stages"]["contact"] = {"enabled": False}
    job_path = tmp / "job.yaml"
    job_path.write_text(yaml.safe_dump(job, allow_unicode=True))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    rows = outcomes(cases, tmp / "dataset", tmp / "work") if (tmp / "dataset" / "job_report.json").is_file() else []
    if args.table:
        print("| case | group | expected | outcome | peak RSS [MiB] |\n|---|---|---|---|---|", file=sys.stderr)
        for o in rows:
            what = "converted" if o.status == "converted" else f"{o.status} in {o.stage}: {o.error}: " + o.message.split(": ", 1)[-1][:110]
            mark = "" if o.as_expected else " **(unexpected)**"
            print(f"| `{o.case.name}` | {o.case.group} | {o.case.expect}{(' (' + o.case.reason + ')') if o.case.reason else ''} | "
                  f"{what.replace('|', '/')}{mark} | {o.peak_rss_mb if o.peak_rss_mb is not None else '-'} |", file=sys.stderr)
    result = {"bench": "bad-inputs", "cases": len(cases), "returncode": r.returncode, "wall_s": round(wall, 1),
              "converted": sum(o.status == "converted" for o in rows), "failed": sum(o.status == "failed" for o in rows),
              "missing": sum(o.status == "missing" for o in rows), "as_expected": sum(o.as_expected for o in rows),
              "peak_rss_mb": max((o.peak_rss_mb for o in rows if o.peak_rss_mb is not None), default=None),
              "contact": not args.no_contact, "traceback_in_log": "Traceback" in r.stderr}
    if not args.out:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def bench_preview(args) -> dict:
    """Previews of rendered synthetic videos (``review.preview.write_preview``): seconds per preview
    frame (three panels, MP4 + sheet + thumbnail), median over the sequences, after one untimed
    warm-up preview (Warp kernel load)."""
    import tempfile

    import numpy as np

    from hahoi_batch.bodies import load_body
    from hahoi_batch.review.config import PreviewConfig
    from hahoi_batch.review.preview import write_preview
    from hahoi_batch.synth import video

    w, h = (int(x) for x in args.size.split("x"))
    body = load_body("anny")
    cfg = PreviewConfig(max_frames=args.frames, height=args.height, device=args.device)
    motions = ["lift/box", "carry/cylinder", "push/box", "sit/chair"]
    specs = [{"seed": i, "motion": m.split("/")[0], "object": m.split("/")[1], "frames": args.frames}
             for i, m in enumerate(motions[: args.sequences])]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rendered = video.render_corpus(Path(tmp) / "corpus", specs, size=(w, h), device=args.device)
        write_preview(rendered[0].sequence, body, Path(tmp) / "warm", cfg, rendered[0].video)
        for r in rendered:
            t0 = time.perf_counter()
            files = write_preview(r.sequence, body, Path(tmp) / "out", cfg, r.video)
            dt = time.perf_counter() - t0
            rows.append({"sequence": r.sequence.sequence_id, "frames": files.frames, "seconds": round(dt, 2),
                         "s_per_frame": round(dt / files.frames, 4)})
            print("partial " + json.dumps(rows[-1]), flush=True)
    return {"bench": "preview", "video": args.size, "panel_height": args.height, "device": args.device, "sequences": rows,
            "median_s_per_frame": float(np.median([r["s_per_frame"] for r in rows]))}


def bench_physics_cpu(args) -> dict:
    """The CPU physics method (controller ``mpc``: inverse-dynamics feed-forward + predictive
    sampling on MuJoCo's C engine) on the synthetic set: one sequence per motion/object pair and
    seed, ``--frames`` frames each. Per sequence: success, body / object error [m], wall seconds
    (prepare + feed-forward + control). Then the engines' raw throughput on the first sequence's
    world, side by side in this run: MuJoCo's C engine (``mujoco.rollout``, ``--threads``) and
    Newton + MuJoCo Warp on Warp's cpu device (``HOIEnv``, PD replay), physics steps per second."""
    import mujoco
    import mujoco.rollout
    import numpy as np
    import torch

    from hahoi_batch.bodies import load_body
    from hahoi_batch.stages.physics.config import PhysicsConfig
    from hahoi_batch.stages.physics.env import HOIEnv
    from hahoi_batch.stages.physics.mjc import MjcWorld, reset_data
    from hahoi_batch.stages.physics.stage import prepare, project_with_reports
    from hahoi_batch.synth.motion import SynthSpec, generate

    overrides = json.loads(args.config) if args.config else {}
    config = PhysicsConfig.model_validate({"controller": "mpc", **overrides})
    body = load_body("anny")
    result = {"bench": "physics-cpu", "frames": args.frames, "config": overrides, "sequences": []}
    first = None
    for pair in args.motions:
        motion, obj = pair.split("/")
        for seed in args.seeds:
            seq = generate(SynthSpec.from_dict({"seed": seed, "motion": motion, "object": obj, "frames": args.frames}), body)
            first = first or seq
            t0 = time.perf_counter()
            (res,), (rep,) = project_with_reports([seq], body, config)
            part = {"sequence": seq.sequence_id, "success": bool(rep["physics_success"]), "seconds": round(time.perf_counter() - t0, 1),
                    "body_error_m": rep.get("physics_body_error"), "object_error_m": rep.get("physics_object_error"),
                    "terminated_at": rep.get("terminated_at"), "rewinds": rep.get("rewinds"), "failure": rep.get("failure")}
            print("partial " + json.dumps(part), flush=True)
            result["sequences"].append(part)
    rows = result["sequences"]
    ok = [r for r in rows if r["success"]]
    result["summary"] = {
        "success": f"{len(ok)}/{len(rows)}",
        "median_body_error_m_successes": float(np.median([r["body_error_m"] for r in ok])) if ok else None,
        "median_object_error_m_successes": float(np.median([r["object_error_m"] for r in ok])) if ok else None,
        "median_seconds": float(np.median([r["seconds"] for r in rows])) if rows else None,
        "median_seconds_successes": float(np.median([r["seconds"] for r in ok])) if ok else None,
    }
    if args.engine_steps and first is not None:
        problem = prepare(first, body, config)
        world = MjcWorld.build(problem.spec, problem.mesh, config)
        m, ref, S = world.model, problem.reference, config.sim.substeps
        n = args.engine_worlds
        d = reset_data(world, ref, 0)
        spec_ = mujoco.mjtState.mjSTATE_FULLPHYSICS
        x0 = np.empty(mujoco.mj_stateSize(m, spec_))
        mujoco.mj_getState(m, d, x0, spec_)
        steps = min(args.engine_steps, ref.num_frames - 1)
        ctrl = np.repeat(ref.qpos[1 : steps + 1, 7:], S, axis=0)[None].repeat(n, axis=0)
        datas = [mujoco.MjData(m) for _ in range(args.threads)]
        with mujoco.rollout.Rollout(nthread=args.threads) as r:
            r.rollout(m, datas, np.tile(x0, (n, 1)), ctrl[:, :S])  # warm-up
            t0 = time.perf_counter()
            r.rollout(m, datas, np.tile(x0, (n, 1)), ctrl)
            c_s = time.perf_counter() - t0
        env = HOIEnv([problem.spec] * args.newton_worlds, [problem.mesh] * args.newton_worlds, [ref] * args.newton_worlds, config, device="cpu")
        env.reset()
        zero = torch.zeros(args.newton_worlds, problem.spec.num_dofs)
        env.step(zero)
        t0 = time.perf_counter()
        for _ in range(args.newton_steps):
            env.step(zero)
        w_s = time.perf_counter() - t0
        result["engines"] = {
            "mujoco_c_rollout": {"worlds": n, "threads": args.threads, "physics_steps_per_s": round(n * steps * S / c_s)},
            "newton_mujoco_warp_cpu": {"worlds": args.newton_worlds, "physics_steps_per_s": round(args.newton_worlds * args.newton_steps * S / w_s)},
        }
        result["engines"]["ratio_c_over_warp"] = round(result["engines"]["mujoco_c_rollout"]["physics_steps_per_s"]
                                                       / max(result["engines"]["newton_mujoco_warp_cpu"]["physics_steps_per_s"], 1), 1)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="bench", required=True)
    c = sub.add_parser("contract")
    c.add_argument("--sequences", type=int, default=100)
    c.add_argument("--frames", type=int, default=300)
    c.add_argument("--distinct", type=int, default=8, help="distinct generated sequences (cloned to --sequences ids)")
    c.add_argument("--shard-size", type=int, default=25)
    r = sub.add_parser("runner")
    r.add_argument("--sequences", type=int, default=500)
    r.add_argument("--frames", type=int, default=4)
    r.add_argument("--shard-size", type=int, default=50)
    ph = sub.add_parser("physics")
    ph.add_argument("--worlds", type=int, nargs="*", default=[512, 4096, 16384], help="world counts of the throughput runs")
    ph.add_argument("--device", default="cuda:0", help="Warp device")
    ph.add_argument("--steps", type=int, default=100, help="timed control steps per world count")
    ph.add_argument("--warmup", type=int, default=10, help="untimed control steps before timing")
    ph.add_argument("--frames", type=int, default=300, help="frames of each synthetic sequence")
    ph.add_argument("--motions", nargs="+", default=["lift", "carry"], help="synthetic motions (box), one sequence each")
    ph.add_argument("--train-sequences", type=int, default=2, help="sequences trained to success (0: throughput only)")
    ph.add_argument("--train-seconds", type=float, default=240.0, help="training wall-time cap per sequence [s]")
    ph.add_argument("--config", help="PhysicsConfig overrides as JSON (default: the paper's numbers)")
    ph.add_argument("--problems", help="inputs file: read it (GPU machine) or, with --prepare-only, write it")
    ph.add_argument("--prepare-only", action="store_true", help="only build the inputs (needs the body model) into --problems")
    pc = sub.add_parser("physics-cpu", help="the mpc controller on the synthetic set, and C engine vs MuJoCo Warp steps/s on the CPU")
    pc.add_argument("--frames", type=int, default=300)
    pc.add_argument("--motions", nargs="+", default=["lift/box", "lift/cylinder", "carry/box", "carry/cylinder", "push/box", "push/chair", "sit/chair"],
                    help="synthetic motion/object pairs")
    pc.add_argument("--seeds", nargs="+", type=int, default=[0])
    pc.add_argument("--config", help="PhysicsConfig overrides as JSON, e.g. '{\"mpc\": {\"samples\": 32}}'")
    pc.add_argument("--threads", type=int, default=2, help="threads of the C engine's rollouts (engine throughput)")
    pc.add_argument("--engine-worlds", type=int, default=64, help="parallel rollouts of the C engine (engine throughput)")
    pc.add_argument("--engine-steps", type=int, default=60, help="control steps per rollout (0: skip the engine comparison)")
    pc.add_argument("--newton-worlds", type=int, default=8)
    pc.add_argument("--newton-steps", type=int, default=20)
    co = sub.add_parser("contact", help="the contact stage on perturbed synthetic ground truth (Pen, contact distance, CD-o, seconds)")
    co.add_argument("--frames", type=int, default=90)
    co.add_argument("--motions", nargs="+", default=["lift/box", "lift/cylinder", "carry/box", "carry/cylinder", "push/box", "push/chair", "sit/chair"],
                    help="synthetic motion/object pairs")
    co.add_argument("--seeds", nargs="+", type=int, default=[0])
    co.add_argument("--threads", type=int, default=None, help="torch threads (ContactConfig.threads; default torch's)")
    co.add_argument("--config", help="ContactConfig overrides as JSON, e.g. '{\"device\": \"cuda:0\"}'")
    co.add_argument("--stages", action="store_true", help="also each optimisation stage's seconds")
    pl = sub.add_parser("plan", help="plan a corpus of N manifest entries (enumeration, ids, sidecars, shards): seconds and peak RSS")
    pl.add_argument("--entries", type=int, default=100_000)
    pl.add_argument("--shard-size", type=int, default=64)
    pl.add_argument("--files", action="store_true", help="create the entries (empty files, every 10th with a sidecar)")
    bi = sub.add_parser("bad-inputs", help="the generated bad-input corpus in one job: outcomes per case, peak RSS, wall time")
    bi.add_argument("--out", help="keep the corpus and the job's output here (default: a temporary directory)")
    bi.add_argument("--no-contact", action="store_true", help="contact refinement off (as the test runs it)")
    bi.add_argument("--table", action="store_true", help="print the markdown table of outcomes to stderr")
    pv = sub.add_parser("preview", help="seconds per preview frame (overlay, 3D, physics panels; MP4 + sheet) on rendered synthetic videos")
    pv.add_argument("--sequences", type=int, default=4)
    pv.add_argument("--frames", type=int, default=120)
    pv.add_argument("--size", default="640x480", help="rendered video WIDTHxHEIGHT")
    pv.add_argument("--height", type=int, default=240, help="preview panel height [px]")
    pv.add_argument("--device", default="cpu", help="Warp device")
    hu = sub.add_parser("human")
    hu.add_argument("--frames", type=int, default=90, help="frames of each synthetic sequence")
    hu.add_argument("--motions", nargs="+", default=["lift/box", "carry/box", "push/box", "sit/chair"], help="synthetic motion/object pairs")
    hu.add_argument("--cameras", nargs="+", default=["static", "handheld"], help="synthetic camera kinds")
    hu.add_argument("--landmarks", nargs="+", default=["mediapipe"], choices=["mediapipe", "exact"],
                    help="keypoint sources fitted: the embedded detector and/or the exact landmarks of the ground truth "
                         "(synth.landmarks: the fit's own error, without the detector's)")
    ob = sub.add_parser("object")
    ob.add_argument("--frames", type=int, default=60, help="frames of each synthetic sequence")
    ob.add_argument("--size", default="320x240", help="rendered video size WxH")
    ob.add_argument("--motions", nargs="+", default=["lift/box", "carry/box", "push/box", "lift/cylinder"], help="synthetic motion/object pairs")
    ob.add_argument("--cameras", nargs="+", default=["static", "handheld"], help="synthetic camera kinds")
    ob.add_argument("--modes", nargs="+", default=["template", "exact-masks", "primitive"],
                    help="template (default masks), exact-masks, primitive, unscaled (the template times a factor as precomputed "
                         "image-to-3D output, with a relative depth map: the scale estimator)")
    ob.add_argument("--unscaled-factors", nargs="+", type=float, default=[0.8, 1.3],
                    help="unscaled mode: the template's wrong scale, one per case in turn")
    ob.add_argument("--config", help="ObjectConfig overrides as JSON, e.g. '{\"tracker\": {\"render_size\": 128}}'")
    hf = sub.add_parser("human-fit", help="issue #6: the fit of a long keypoint sequence (GPU machine: --device cuda)")
    hf.add_argument("--inputs", required=True, help="keypoints .npz: read it or, with --prepare-only, write it")
    hf.add_argument("--prepare-only", action="store_true", help="detect keypoints of --video (needs the models) into --inputs")
    hf.add_argument("--video", help="source video of --prepare-only (default ../shared/samples/dumbbell_squat.mp4)")
    hf.add_argument("--frames", type=int, default=1500, help="frames (prepare: played forwards and backwards up to this; run: at most this)")
    hf.add_argument("--device", default="cuda", help="torch device of the fit (FitConfig.device)")
    hf.add_argument("--threads", type=int, default=None, help="torch threads (FitConfig.threads; default torch's)")
    hf.add_argument("--warmup-frames", type=int, default=0, help="untimed fit of this many frames first (0: none)")
    hf.add_argument("--repeats", type=int, default=1)
    hf.add_argument("--skinning", default="auto", choices=["auto", "default", "lbs"], help="Anny skinning (auto: torch LBS where Warp has no CPU compiler)")
    ot = sub.add_parser("object-track", help="issue #7: tracker frames/s on rendered clips (GPU machine: --device cuda:0)")
    ot.add_argument("--inputs", required=True, help="folder of rendered cases: read it or, with --prepare-only, write it")
    ot.add_argument("--prepare-only", action="store_true", help="render the cases (needs the body model) into --inputs")
    ot.add_argument("--frames", type=int, default=90, help="frames of each synthetic sequence (prepare)")
    ot.add_argument("--size", default="640x480", help="rendered video size WxH (prepare)")
    ot.add_argument("--motions", nargs="+", default=["lift/box", "carry/box"], help="synthetic motion/object pairs (prepare)")
    ot.add_argument("--cameras", nargs="+", default=["static", "handheld"], help="camera of each case, cycled (prepare)")
    ot.add_argument("--device", default="cuda:0", help="Warp device (ObjectConfig.device)")
    ot.add_argument("--cases", type=int, default=0, help="only the first N cases (0: all)")
    ot.add_argument("--warmup", type=int, default=0, help="untimed tracked frames of the first case first (kernel compilation)")
    ot.add_argument("--config", help="ObjectConfig overrides as JSON")
    ot.add_argument("--profile", type=int, default=0, help="after timing, profile the last case once and print its N costliest functions (0: no)")
    ot.add_argument("--skinning", default="auto", choices=["auto", "default", "lbs"], help="Anny skinning (auto: torch LBS where Warp has no CPU compiler)")
    ot.add_argument("--host-time", action="store_true", help="per frame: tracker update vs time inside wp.launch (on --device cpu "
                    "the rest is the host work a GPU cannot hide; IoU counts by kernel, as on a GPU)")
    import bench_scale  # tools/bench_scale.py: the scale-out benchmark

    bench_scale.add_parser(sub)
    args = p.parse_args()
    if args.bench == "physics" and args.prepare_only and not args.problems:
        p.error("--prepare-only needs --problems FILE")
    benches = {"bench_contract": bench_contract, "bench_runner": bench_runner, "bench_physics": bench_physics, "bench_physics-cpu": bench_physics_cpu, "bench_contact": bench_contact, "bench_preview": bench_preview, "bench_plan": bench_plan, "bench_bad-inputs": bench_bad_inputs, "bench_human": bench_human, "bench_object": bench_object,
               "bench_human-fit": bench_human_fit, "bench_object-track": bench_object_track}
    benches["bench_scale"] = bench_scale.bench_scale
    result = benches[f"bench_{args.bench}"](args)
    result["machine"] = machine()
    result["date"] = time.strftime("%Y-%m-%d")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
