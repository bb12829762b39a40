"""``hahoi-batch`` command line. Exit codes: 0 success, 1 failure/invalid data, 2 usage error."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


class UsageError(Exception):
    pass


def _cmd_convert(args) -> int:
    from hahoi_batch.config import JobFileError, describe_defaults, dump_job, load_job
    from hahoi_batch.corpus import CorpusError

    overrides = {}
    if args.output:
        from hahoi_batch.storage import is_uri

        overrides["output"] = args.output if is_uri(args.output) else str(Path(args.output).resolve())
    if args.address:
        overrides["ray.address"] = args.address
    if args.job is None:
        if args.print_config:
            print("\n".join(describe_defaults()))
            return 0
        raise UsageError("convert needs a job file (JOB.yaml)")
    try:
        job = load_job(args.job, overrides)
    except JobFileError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(dump_job(job), end="")
        return 0
    from hahoi_batch.runner import demo, driver

    try:
        if job.corpus.generate is not None:
            demo.ensure_demo_corpus(job, log=lambda m: print(m, file=sys.stderr))
        report = driver.convert(job, job_file=str(args.job))
    except CorpusError as e:
        print(f"error: {args.job}: corpus: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished stages are kept; run the same command again to resume", file=sys.stderr)
        return 130
    finally:  # the embedded Ray instance would outlive the job (and miss heartbeats while we validate)
        ray = sys.modules.get("ray")
        if ray is not None and ray.is_initialized():
            ray.shutdown()
    print(driver.summary(report))
    if not args.no_validate:
        from hahoi_batch.validate import validate

        result = validate(job.output)
        if result.ok:
            print(f"validated: {job.output} is a valid hahoi dataset ({result.checked['shards']} shards, {result.checked['frames']} frames)")
        else:
            print(f"validation FAILED for {job.output}:", file=sys.stderr)
            for line in result.lines():
                print(f"  {line}", file=sys.stderr)
            return 1
    if job.evaluate_against:
        from hahoi_batch.evaluate import main_evaluate

        print(f"evaluation against {job.evaluate_against}:")
        main_evaluate(job.output, job.evaluate_against)
        from hahoi_batch.evaluate import compare_refinement, format_refinement

        refinement = compare_refinement(job.output, job.evaluate_against)
        if refinement["with_coarse"]:  # some sequences kept tau0 beside the contact-refined tau*
            print(format_refinement(refinement))
        if job.stages.physics.enabled:
            from hahoi_batch.evaluate import compare_physics, format_physics

            print(format_physics(compare_physics(job.output, job.evaluate_against)))
    if report["shards"].get("failed"):
        return 1  # the summary said which shards and why; the rest of the dataset is valid
    return 0 if report["counts"]["ok"] > 0 or report["counts"]["total"] == 0 else 1


def _cmd_validate(args) -> int:
    from hahoi_batch.validate import validate

    from hahoi_batch.storage import is_uri

    if not is_uri(args.path) and not Path(args.path).exists():
        raise UsageError(f"{args.path}: no such file or directory")
    report = validate(args.path)
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    else:
        for line in report.lines():
            print(line)
        if report.ok:
            c = report.checked
            print(f"{args.path}: valid ({c['shards']} shards, {c['sequences']} sequences, {c['frames']} frames, {c['files']} files)")
    return 0 if report.ok else 1


def _body(name: str, model_dir: str | None, gender: str = "neutral"):
    """The body model ``name`` (SMPL-X / SMPL-H from ``model_dir``), or a usage error saying why not."""
    from hahoi_batch.bodies import load_body

    try:
        return load_body(name, model_dir, gender)
    except (FileNotFoundError, ValueError) as e:
        hint = "; give --body-model-dir" if name != "anny" and not model_dir else ""
        raise UsageError(f"body model {name}: {e}{hint}") from e


def _add_body_args(p, choose: bool) -> None:
    if choose:
        p.add_argument("--body-model", default="anny", choices=["anny", "smplx", "smplh"], help="body model (default anny)")
    p.add_argument("--body-model-dir", help="SMPL-X / SMPL-H model folder (SMPLX_NEUTRAL.npz ...), for smplx / smplh")
    p.add_argument("--body-gender", default="neutral", choices=["neutral", "male", "female"], help="SMPL-X / SMPL-H model file (default neutral)")


def _cmd_inspect(args) -> int:
    from hahoi_batch.inspect import inspect_dataset

    print(inspect_dataset(args.path))
    return 0


def _cmd_submit(args) -> int:
    from hahoi_batch.config import JobFileError
    from hahoi_batch.runner import submit as S

    overrides = {"output": args.output} if args.output else {}
    try:
        sid = S.submit(args.job, args.address, overrides)
    except JobFileError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ConnectionError, RuntimeError) as e:
        print(f"hahoi-batch submit: error: {e}", file=sys.stderr)
        return 1
    print(sid)
    if not args.wait:
        print(f"follow it with: hahoi-batch logs {sid} --address {args.address}", file=sys.stderr)
        return 0
    st = S.wait(sid, args.address)
    print(S.logs(sid, args.address), end="")
    print(f"{sid}: {st['status']}", file=sys.stderr)
    return 0 if st["status"] == "SUCCEEDED" else 1


def _cmd_job(args) -> int:
    from hahoi_batch.runner import submit as S

    try:
        if args.command == "status":
            st = S.status(args.id, args.address)
            print(json.dumps(st) if args.json else f"{st['id']}: {st['status']}" + (f" ({st['message']})" if st["message"] else ""))
        elif args.command == "logs":
            text = S.logs(args.id, args.address)
            print(text, end="" if text.endswith("\n") else "\n")
        else:
            print(f"{args.id}: {'stop requested' if S.stop(args.id, args.address) else 'already ended'}")
    except ConnectionError as e:
        print(f"hahoi-batch {args.command}: error: {e}", file=sys.stderr)
        return 1
    except RuntimeError as e:  # Ray's client: unknown id, server errors
        print(f"hahoi-batch {args.command}: error: {e}", file=sys.stderr)
        return 1
    return 0


def _cmd_preview(args) -> int:
    from hahoi_batch.review.config import PreviewConfig
    from hahoi_batch.review.preview import preview_dataset

    overrides = {k: v for k, v in (("max_frames", args.max_frames), ("height", args.height), ("device", args.device)) if v is not None}
    files = preview_dataset(args.path, args.sequence, args.out, PreviewConfig(**overrides),
                            body_loader=lambda name: _body(name, args.body_model_dir, args.body_gender), log=print)
    print(f"{len(files)} previews written")
    return 0


def _cmd_report(args) -> int:
    from hahoi_batch.review.report import write_report

    print(f"report: {write_report(args.output)}")
    return 0


def _cmd_export(args) -> int:
    from hahoi_batch.dataset import open_dataset
    from hahoi_batch.export.formats import FORMATS, export_sequence

    if args.format not in FORMATS:
        raise UsageError(f"unknown format {args.format!r}; choose from {sorted(FORMATS)}")
    ds = open_dataset(args.path)
    body = _body(ds.body_model.name, args.body_model_dir, args.body_gender)
    out = Path(args.out)
    n = skipped = 0
    for sid, failure in zip(ds.sequence_ids, ds.sequences["physics_failure"].to_pylist()):
        if failure and not args.include_failed:
            skipped += 1
            print(f"skipped {sid}: not simulation-ready ({failure})", file=sys.stderr)
            continue
        seq = ds.load_sequence(sid)
        kinds = [args.kind] if args.kind else ["kinematic", "physics"]  # coarse (tau0) only when asked for
        for kind in kinds:
            if kind in seq.trajectories:
                path = export_sequence(seq, body, args.format, out, kind=kind)
                n += 1
                print(path)
    note = f"; skipped {skipped} sequences that are not simulation-ready (--include-failed exports them)" if skipped else ""
    print(f"exported {n} files to {out} ({args.format}){note}", file=sys.stderr)
    return 0


def _cmd_evaluate(args) -> int:
    from hahoi_batch.dataset import open_dataset
    from hahoi_batch.evaluate import main_evaluate

    body = None
    if args.body_model_dir:  # SMPL-X / SMPL-H datasets: the model files are the user's
        body = _body(open_dataset(args.gt).body_model.name, args.body_model_dir, args.body_gender)
    if args.physics:
        from hahoi_batch.evaluate import compare_physics, format_physics

        cmp = compare_physics(args.pred, args.gt, body=body, protocol=args.protocol, window=args.window)
        print(json.dumps(cmp, indent=1) if args.json else format_physics(cmp))
        return 0 if cmp["within_tolerance"] else 1
    if args.refinement:
        from hahoi_batch.evaluate import compare_refinement, format_refinement

        cmp = compare_refinement(args.pred, args.gt, body=body, protocol=args.protocol, window=args.window)
        print(json.dumps(cmp, indent=1) if args.json else format_refinement(cmp))
        return 0 if cmp["compared"] and not cmp["errors"] else 1
    return main_evaluate(args.pred, args.gt, protocol=args.protocol, window=args.window, as_json=args.json,
                         kind=args.kind, body=body)


def _cmd_synth(args) -> int:
    from hahoi_batch.runner.demo import demo_specs
    from hahoi_batch.synth.cameras import CAMERAS

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT (e.g. 640x480), got {args.size!r}") from None
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise UsageError(f"--size must be even and at least 16x16 (yuv420p video), got {width}x{height}")
    if args.sequences < 1:
        raise UsageError(f"--sequences must be >= 1, got {args.sequences}")
    if not 2 <= args.frames <= 100_000:
        raise UsageError(f"--frames must be in 2..100000, got {args.frames}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if not 0 < args.fps <= 1000:
        raise UsageError(f"--fps must be in (0, 1000], got {args.fps}")
    if args.camera not in CAMERAS:
        raise UsageError(f"--camera must be one of {', '.join(CAMERAS)}, got {args.camera!r}")
    out = Path(args.out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out}: exists and is not an empty directory; choose a new OUT_DIR")
    device = args.device
    if device is not None:
        import warp as wp

        wp.init()
        try:
            wp.get_device(device)
        except (RuntimeError, ValueError):
            raise UsageError(f"--device {device!r} is not available (devices here: {', '.join(d.alias for d in wp.get_devices())})") from None

    from hahoi_batch.synth.video import GROUND_TRUTH_DIR, render_corpus

    specs = demo_specs(args.sequences, args.frames, args.fps, args.seed)
    render_corpus(out, specs, (width, height), args.camera, args.seed, device, log=lambda m: print(m, file=sys.stderr))
    print(f"corpus: {out} ({len(specs)} videos, <id>/<id>.mp4 with sidecars, masks.npz, depth.npz, camera.json)")
    print(f"ground truth: {out / GROUND_TRUTH_DIR} (score a conversion with: hahoi-batch evaluate PRED --gt {out / GROUND_TRUTH_DIR})")
    return 0


def _cmd_models(args) -> int:
    from hahoi_batch.perception import models

    if args.models_command == "pull":
        try:
            paths = models.pull(args.cache_dir, log=lambda msg: print(msg, file=sys.stderr))
        except models.PullError as e:
            print(f"hahoi-batch models pull: error: {e}", file=sys.stderr)
            return 1
        for path in paths.values():
            print(path)
        root = next(iter(paths.values())).parent
        print(f"{len(paths)} model files ({models.LICENSE}, from mediapipe=={models.MEDIAPIPE_VERSION}) verified in {root}", file=sys.stderr)
        return 0
    rows = models.list_models(args.cache_dir)
    print(f"model cache: {rows[0].path.parent}  (mediapipe=={models.MEDIAPIPE_VERSION} model files, licence {models.LICENSE})")
    for r in rows:
        print(f"  {r.status:8s} {r.filename:40s} {r.size:>9d} B  sha256 {r.sha256[:16]}  {r.io}")
    bad = [r for r in rows if r.status != "ok"]
    if bad:
        hint = models.PULL_COMMAND + (f" --cache-dir {args.cache_dir}" if args.cache_dir else "")
        print(f"{len(bad)} of {len(rows)} model files missing or corrupt: run `{hint}`", file=sys.stderr)
        return 1
    return 0


def _cmd_physics(args) -> int:
    """Project every sequence of a dataset (root or one shard) through physics into a new dataset
    with both trajectory kinds, in the same shard layout. Exit 0 when every sequence succeeded,
    1 when some failed (those are written without a physics trajectory, marked not simulation-ready)."""
    from hahoi_batch.dataset import open_dataset
    from hahoi_batch.export.shard import DatasetWriter
    from hahoi_batch.layout import SHARD_RE
    from hahoi_batch.stages.physics.config import PhysicsConfig
    from hahoi_batch.stages.physics.ppo import Budget
    from hahoi_batch.stages.physics.stage import project_with_reports

    src = Path(args.path)
    if not src.exists():
        raise UsageError(f"{args.path}: no such file or directory")
    only_shard = None
    if SHARD_RE.match(src.name) and src.parent.name == "shards":  # one shard of a dataset
        only_shard, root = src.name, src.parent.parent
    else:
        root = src
    ds = open_dataset(root)
    if only_shard is not None and only_shard not in ds.shards:
        raise UsageError(f"{src}: not a complete shard of {root}")
    out = Path(args.out) if args.out else Path(str(root).rstrip("/") + "-physics")  # a shard: its dataset's root
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out}: exists and is not empty; choose another --out")
    body = _body(ds.body_model.name, args.body_model_dir, args.body_gender)
    controller = args.controller or ("mpc" if str(args.device).startswith("cpu") else "ppo")
    config = PhysicsConfig(controller=controller)
    if args.worlds is not None:
        config = config.model_copy(update={"ppo": config.ppo.model_copy(update={"num_envs": args.worlds})})
    budget = Budget(iterations=args.iterations, wall_seconds=args.seconds)
    writer = DatasetWriter.create(out, body, shard_size=ds.meta.shard_size)
    shard_of = dict(zip(ds.sequence_ids, ds.sequences["shard"].to_pylist()))
    failed = 0
    for shard in ds.shards if only_shard is None else [only_shard]:
        seqs = [ds.load_sequence(sid) for sid in sorted(s for s, sh in shard_of.items() if sh == shard)]
        ckpt = Path(args.checkpoints) / shard if args.checkpoints else None
        projected, reports = project_with_reports(seqs, body, config, device=args.device, checkpoint_dir=ckpt, budget=budget)
        with writer.shard(int(SHARD_RE.match(shard).group(1))) as w:
            for seq, rep in zip(projected, reports):
                w.add(seq)
                failed += not rep["physics_success"]
                print(f"{seq.sequence_id}: {_physics_line(rep)}")
    print(f"wrote {out}: {writer.finalize().counts.sequences} sequences, {failed} failed physics")
    return 0 if failed == 0 else 1


def _physics_line(rep: dict) -> str:
    """One line of a physics report: outcome, errors and the controller's effort."""
    if rep.get("physics_body_error") is None:
        return f"NOT SIMULATED: {rep.get('failure')}"
    text = (f"{'success' if rep['physics_success'] else 'FAILED'}, body error {rep['physics_body_error']:.3f} m, "
            f"object error {rep['physics_object_error']:.3f} m")
    if rep.get("controller") == "ppo":
        text += (f", {rep['iterations']} PPO iterations ({rep['env_steps']} env steps, {rep['train_seconds']:.0f} s)")
    else:
        text += f", {rep.get('rollout_seconds', 0.0):.0f} s"
    return text + ("" if rep["physics_success"] else f": {rep.get('failure')}")


def _cmd_human(args) -> int:
    """Run the human stage on one video: fitted body in a gravity-aligned world frame, camera,
    QC figures. Writes a typed ``.npz`` (``stages.human.HumanResult``) and prints the QC as JSON."""
    import json

    from hahoi_batch import npz
    from hahoi_batch.perception.models import ModelsMissing
    from hahoi_batch.stages.human import HumanConfig, reconstruct_human
    from hahoi_batch.stages.ingest import InputError, read_sidecar, sidecar_intrinsics
    from hahoi_batch.stages.sidecar import precomputed_inputs

    video = Path(args.video)
    if not video.is_file():
        raise UsageError(f"{args.video}: no such file")
    sidecar = Path(args.sidecar) if args.sidecar else Path(str(video) + ".json")  # the corpus convention
    doc = {}
    if args.sidecar or sidecar.is_file():
        try:
            doc = read_sidecar(sidecar)
        except InputError as e:
            raise UsageError(str(e)) from e
    intrinsics = args.intrinsics or sidecar_intrinsics(doc)
    given = {"keypoints_file": args.keypoints, "hands_file": args.hands, "params_file": args.smplx_params}
    inputs = {**precomputed_inputs(doc, "human"), **{k: v for k, v in given.items() if v}}  # the options win
    config = HumanConfig()
    if args.no_hands:
        config = config.model_copy(update={"keypoints": config.keypoints.model_copy(update={"hands": False})})
    out = Path(args.out) if args.out else Path(video.stem + ".human.npz")
    log = (lambda line: print(line, file=sys.stderr)) if args.verbose else None
    try:
        result = reconstruct_human(video, _body(args.body_model, args.body_model_dir, args.body_gender), config, intrinsics=intrinsics,
                                   log=log, **inputs)
    except ModelsMissing as e:
        raise UsageError(str(e)) from e
    npz.save(out, result)
    print(json.dumps({"video": str(video), "out": str(out), "frames": len(result.times), **result.qc,
                      **{k: round(v, 3) for k, v in result.timings.items() if k != "frames"}}))
    return 0


def _cmd_object(args) -> int:
    """Run the object stage on one video, after the human stage (given as its ``.npz`` from
    ``hahoi-batch human``, or run here): metric mesh, world poses with health and mode per frame,
    QC figures. Writes a typed ``.npz`` (``stages.object.ObjectResult``) and prints the QC as JSON."""
    import json

    from hahoi_batch import npz
    from hahoi_batch.perception.models import ModelsMissing
    from hahoi_batch.stages.human import HumanConfig, HumanResult, reconstruct_human
    from hahoi_batch.stages.ingest import InputError, read_sidecar, sidecar_intrinsics
    from hahoi_batch.stages.object import ObjectConfig, reconstruct_object
    from hahoi_batch.stages.sidecar import precomputed_inputs

    video = Path(args.video)
    if not video.is_file():
        raise UsageError(f"{args.video}: no such file")
    sidecar = Path(args.sidecar) if args.sidecar else Path(str(video) + ".json")
    doc = {}
    try:
        if args.sidecar or sidecar.is_file():
            doc = read_sidecar(sidecar)
        body = _body(args.body_model, args.body_model_dir, args.body_gender)
        if args.human:
            human = npz.load(args.human, HumanResult)
        else:
            human = reconstruct_human(video, body, HumanConfig(), intrinsics=sidecar_intrinsics(doc),
                                      **precomputed_inputs(doc, "human"))
        if args.prompt_box:
            doc["prompt"] = {"frame": args.prompt_frame, "box": args.prompt_box}
        log = (lambda line: print(line, file=sys.stderr)) if args.verbose else None
        config = ObjectConfig(device=args.device)
        result = reconstruct_object(video, human, body, doc, config, log=log)
    except (InputError, ModelsMissing, OSError, ValueError) as e:
        raise UsageError(str(e)) from e
    out = Path(args.out) if args.out else Path(video.stem + ".object.npz")
    npz.save(out, result)
    print(json.dumps({"video": str(video), "out": str(out), "frames": len(result.visible), **result.qc,
                      **{k: round(v, 3) for k, v in result.timings.items() if k != "frames"}}, default=str))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hahoi-batch", description="Convert videos of people handling objects into simulation-ready humanoid-object datasets.")
    from hahoi_batch import __version__
    from hahoi_batch.layout import TRAJECTORY_KINDS

    p.add_argument("--version", action="version", version=f"hahoi-batch {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("convert", help="run a corpus conversion job (embedded Ray, or a cluster with --address)")
    c.add_argument("job", nargs="?", help="job file (jobs/*.yaml)")
    c.add_argument("--output", help="dataset root (overrides the job's output)")
    c.add_argument("--address", help="Ray cluster address ('auto' on a head node, ray://host:10001)")
    c.add_argument("--print-config", action="store_true", help="print the resolved job with every default and exit (without JOB: list all settings)")
    c.add_argument("--no-validate", action="store_true", help="skip validating the dataset at the end")
    c.set_defaults(func=_cmd_convert)

    sb = sub.add_parser("submit", help="submit a job to a running Ray cluster (job submission API); prints its id")
    sb.add_argument("job", help="job file (validated here; sent resolved, with absolute paths)")
    sb.add_argument("--address", help="the cluster's job server, http://HEAD:8265 (default: $RAY_ADDRESS)")
    sb.add_argument("--output", help="dataset root (overrides the job's output; must be valid on the cluster)")
    sb.add_argument("--wait", action="store_true", help="wait for the job to end and print its log (exit 0 when it succeeded)")
    sb.set_defaults(func=_cmd_submit)
    for name, text in (("status", "status of a submitted job"), ("logs", "output of a submitted job so far"),
                       ("stop", "stop a submitted job")):
        jp = sub.add_parser(name, help=text)
        jp.add_argument("id", help="the id 'submit' printed")
        jp.add_argument("--address", help="the cluster's job server, http://HEAD:8265 (default: $RAY_ADDRESS)")
        if name == "status":
            jp.add_argument("--json", action="store_true")
        jp.set_defaults(func=_cmd_job)

    v = sub.add_parser("validate", help="check a dataset root or one shard against schemas/hahoi-v1")
    v.add_argument("path")
    v.add_argument("--json", action="store_true", help="machine-readable report")
    v.set_defaults(func=_cmd_validate)

    i = sub.add_parser("inspect", help="summarise a dataset: counts, durations, QC distribution")
    i.add_argument("path")
    i.set_defaults(func=_cmd_inspect)

    pv = sub.add_parser("preview", help="render each sequence's preview: MP4 + contact sheet (overlay on the video, 3D view, kinematic vs physics)")
    _add_body_args(pv, choose=False)
    pv.add_argument("path", help="dataset root or one shard directory (shards/shard-NNNNN)")
    pv.add_argument("--sequence", nargs="+", metavar="ID", help="only these sequences (default: all)")
    pv.add_argument("--out", help="output directory (default: ROOT/previews, where the report looks)")
    pv.add_argument("--max-frames", type=int, help="at most this many frames per preview (default 120)")
    pv.add_argument("--height", type=int, help="panel height in pixels (default 240)")
    pv.add_argument("--device", help="Warp device of the renderer: cpu | cuda:0 (default: Warp's)")
    pv.set_defaults(func=_cmd_preview)

    rp = sub.add_parser("report", help="write OUTPUT/report.html: status, stage timing, QC histograms, failures, preview thumbnails")
    rp.add_argument("output", help="a job's output (dataset root)")
    rp.set_defaults(func=_cmd_report)

    e = sub.add_parser("export", help="export a dataset to motion-imitation formats")
    _add_body_args(e, choose=False)
    e.add_argument("path", help="dataset root")
    e.add_argument("--format", required=True, help="protomotions | isaaclab-amp")
    e.add_argument("--out", required=True, help="output directory")
    e.add_argument("--kind", choices=list(TRAJECTORY_KINDS), help="trajectory kind (default: kinematic and physics, where present)")
    e.add_argument("--include-failed", action="store_true", help="also export sequences whose physics projection failed (their kinematic trajectory)")
    e.set_defaults(func=_cmd_export)

    ev = sub.add_parser("evaluate", help="score a converted dataset against ground truth (CD-h/o/c, Acc-h/o, Pen)")
    ev.add_argument("pred", help="predicted dataset root")
    ev.add_argument("--gt", required=True, help="ground-truth dataset root")
    ev.add_argument("--protocol", choices=["first-frame", "window"], default="first-frame")
    ev.add_argument("--window", type=int, default=300, help="frames per alignment window (protocol window)")
    ev.add_argument("--kind", choices=list(TRAJECTORY_KINDS), default="kinematic", help="predicted trajectory kind (coarse: tau0, before contact refinement)")
    side = ev.add_mutually_exclusive_group()
    side.add_argument("--physics", action="store_true", help="tau_phys beside its kinematic reference on the simulation-ready sequences (CD-h / CD-o; exit 1 unless within it + 2 cm)")
    side.add_argument("--refinement", action="store_true", help="without (coarse) and with (kinematic) contact refinement, on the sequences that have both (every metric; exit 1 when none was compared)")
    ev.add_argument("--json", action="store_true")
    _add_body_args(ev, choose=False)
    ev.set_defaults(func=_cmd_evaluate)

    sy = sub.add_parser("synth", help="render a synthetic video benchmark (Anny + object videos, masks, depth, cameras) with its ground-truth dataset")
    sy.add_argument("out_dir", help="new (or empty) output directory: the video corpus, ground truth in OUT_DIR/ground_truth")
    sy.add_argument("--sequences", type=int, default=8, help="number of videos (motions lift/carry/push/sit cycle, objects alternate)")
    sy.add_argument("--frames", type=int, default=90, help="frames per video")
    sy.add_argument("--seed", type=int, default=0, help="seed of the first sequence (then seed+1, ...), cameras and appearance")
    sy.add_argument("--fps", type=float, default=30.0, help="frame rate of the videos")
    sy.add_argument("--size", default="640x480", help="WIDTHxHEIGHT in pixels (even)")
    sy.add_argument("--camera", default="static", help="static | orbit | handheld")
    sy.add_argument("--device", help="Warp device: cpu | cuda:0 (default: CUDA when present)")
    sy.set_defaults(func=_cmd_synth)

    m = sub.add_parser("models", help="embedded keypoint models (MediaPipe .tflite files, Apache-2.0): pull, list")
    msub = m.add_subparsers(dest="models_command", required=True)
    for name, text in (("pull", "fetch the mediapipe wheel with pip, extract and verify the model files (idempotent)"),
                       ("list", "show each model file and whether it is present and verified (exit 1 if not)")):
        mp = msub.add_parser(name, help=text)
        mp.add_argument("--cache-dir", help="model cache (default: $HAHOI_MODELS or ~/.cache/hahoi-batch/models/mediapipe-0.10.21)")
        mp.set_defaults(func=_cmd_models)

    hu = sub.add_parser("human", help="run the human stage on one video: body fit over time, world frame, camera, QC")
    _add_body_args(hu, choose=True)
    hu.add_argument("video", help="video file")
    hu.add_argument("--out", help="output .npz (default: ./VIDEO_STEM.human.npz)")
    hu.add_argument("--smplx-params", help="precomputed world-grounded SMPL-X parameters (GVHMR hmr4d_results.pt or .npz; default: the sidecar's precomputed.smplx_params): the body is taken from them, nothing is fitted (needs --body-model smplx)")
    hu.add_argument("--sidecar", help="sidecar JSON (default: VIDEO.json, when present) for the intrinsics")
    hu.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"), help="pinhole intrinsics [px] of the upright frame (default: sidecar, else a 55-degree field of view)")
    hu.add_argument("--keypoints", help="precomputed COCO-WholeBody keypoints JSON (default: the sidecar's precomputed.keypoints; else the embedded MediaPipe models)")
    hu.add_argument("--hands", help="precomputed HaMeR-style hands JSON (default: the sidecar's precomputed.mano), in place of the keypoint source's hands where given")
    hu.add_argument("--no-hands", action="store_true", help="skip the hand models (faster; fingers stay at rest)")
    hu.add_argument("--verbose", action="store_true", help="print the fit's stage losses to stderr")
    hu.set_defaults(func=_cmd_human)

    ob = sub.add_parser("object", help="run the object stage on one video: masks, metric mesh, health-gated 6-DoF tracking, QC")
    _add_body_args(ob, choose=True)
    ob.add_argument("video", help="video file")
    ob.add_argument("--human", help="the human stage's result (.npz from 'hahoi-batch human'); default: run it here")
    ob.add_argument("--out", help="output .npz (default: ./VIDEO_STEM.object.npz)")
    ob.add_argument("--sidecar", help="sidecar JSON (default: VIDEO.json, when present): template, prompt, precomputed files")
    ob.add_argument("--prompt-box", type=float, nargs=4, metavar=("X0", "Y0", "X1", "Y1"), help="the object's box [px] on --prompt-frame (overrides the sidecar's prompt)")
    ob.add_argument("--prompt-frame", type=int, default=0, help="frame of --prompt-box (default 0)")
    ob.add_argument("--device", help="Warp device of the renderer (default: CUDA when present, else cpu)")
    ob.add_argument("--verbose", action="store_true", help="print progress to stderr")
    ob.set_defaults(func=_cmd_object)

    ph = sub.add_parser("physics", help="project a dataset's kinematic trajectories through physics (residual PD controller: mpc on the CPU, ppo on a GPU)")
    _add_body_args(ph, choose=False)
    ph.add_argument("path", help="dataset root or one shard directory (shards/shard-NNNNN)")
    ph.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0 (default cpu)")
    ph.add_argument("--out", help="new dataset root (default: ROOT-physics, ROOT = PATH or the shard's dataset root)")
    ph.add_argument("--iterations", type=int, help="PPO updates per shard (default: the config's ppo.max_iterations)")
    ph.add_argument("--seconds", type=float, help="training wall-time cap per shard [s]")
    ph.add_argument("--worlds", type=int, help="parallel worlds per sequence (default: the config's ppo.num_envs, 512)")
    ph.add_argument("--checkpoints", help="PPO checkpoint directory (one subdirectory per shard; resumes from it)")
    ph.add_argument("--controller", choices=["mpc", "ppo"], help="mpc: feed-forward + predictive sampling on MuJoCo's C engine (CPU); "
                    "ppo: the paper's PPO policy on Newton worlds (GPU). Default: mpc on the cpu device, ppo on cuda")
    ph.set_defaults(func=_cmd_physics)
    return p


def _quiet_warp() -> None:
    """Warp prints a banner at init; a CLI's output should be its own."""
    try:
        import logging

        import warp

        warp.config.log_level = logging.WARNING
    except ImportError:
        pass


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    _quiet_warp()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"hahoi-batch {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"hahoi-batch {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
