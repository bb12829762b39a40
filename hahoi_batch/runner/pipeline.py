"""The per-sequence stage graph, as plain functions (no Ray here).

Each stage step takes the upstream step's result record, runs the stage (or finds its output in
the content-addressed store), and returns a small record: status, output key, timings, attempts.
The Ray driver turns every step into a task with the stage's resources; tests call them directly.

Error classes: ``InputError`` (the input is unusable) fails the sequence at once; any other
exception is retried up to ``retries.max_attempts`` times, then fails the sequence.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import traceback
from pathlib import Path

from hahoi_batch import __version__
from hahoi_batch.atomic import sha256_file
from hahoi_batch.config import Job
from hahoi_batch.corpus import CorpusItem, _is_remote
from hahoi_batch.runner.store import Store, stage_key
from hahoi_batch.stages.ingest import Ingested, InputError, ingest, sidecar_intrinsics
from hahoi_batch.structures import Sequence

STAGES = ("ingest", "synth", "human", "object", "kinematic", "physics")
"""Stage steps in order. ``kinematic`` is the step that yields the kinematic sequence: the synth
output for synthetic inputs; for videos tau0, assembled from the human (``human``) and object
(``object``) stages with contacts by proximity (the contact-refinement stage is not in this
version). ``physics`` adds tau_phys when enabled. A record's ``final`` names the stage whose
stored Sequence goes into the dataset."""

OK, FAILED = "ok", "failed"


class UnsupportedInput(InputError):
    """This version has no stage that can handle the input."""


class SetupError(InputError):
    """A stage cannot run on this machine (e.g. model files not pulled): retrying will not help."""


def body_model(config=None):
    """The job's body model (a ``config.BodyModelConfig``; default Anny), loaded once per process.
    A missing SMPL-X / SMPL-H model file is a setup error: no sequence can run without it."""
    from hahoi_batch.config import BodyModelConfig

    try:
        return (config or BodyModelConfig()).load()
    except (FileNotFoundError, ValueError) as e:
        raise SetupError(f"body model: {e}") from e


def _sha256_uri(uri: str) -> tuple[str, str | None]:
    """(sha256 of the input's bytes, local path or None when remote)."""
    h = hashlib.sha256()
    if _is_remote(uri):
        import fsspec

        with fsspec.open(uri, "rb") as f:
            while block := f.read(1 << 20):
                h.update(block)
        return h.hexdigest(), None
    path = uri.removeprefix("file://")
    try:
        return sha256_file(path)[0], path
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e})") from None


def _localize(uri: str, sha: str, work: Path) -> str:
    """A local copy of a remote input, kept in the work dir by content hash."""
    import fsspec

    dest = work / "inputs" / f"{sha}{Path(uri).suffix}"
    if not dest.exists():
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".tmp-{dest.name}")
        with fsspec.open(uri, "rb") as src, open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
        tmp.replace(dest)
    return str(dest)


def new_record(item: CorpusItem) -> dict:
    return {
        "sequence_id": item.sequence_id,
        "uri": item.uri,
        "kind": item.kind,
        "status": OK,
        "key": None,
        "final": None,
        "stages": {},
        "error": None,
        "frames": 0,
    }


def _fail(record: dict, stage: str, exc: BaseException, attempts: int) -> dict:
    record["status"] = FAILED
    record["error"] = {
        "stage": stage,
        "class": type(exc).__name__,
        "message": str(exc).splitlines()[0][:500] if str(exc) else type(exc).__name__,
        "attempts": attempts,
        "permanent": isinstance(exc, InputError),
        "traceback": None if isinstance(exc, InputError) else traceback.format_exc(limit=8)[-2000:],
    }
    return record


def _run(record: dict, stage: str, job: Job, key: str, cls, compute) -> object | None:
    """Run one stage with caching and retries; updates ``record`` and returns the output."""
    store = Store(job.work_path)
    info = {"cached": False, "seconds": 0.0, "attempts": 0}
    record["stages"][stage] = info
    if store.has(stage, key):
        try:
            out = store.get(stage, key, cls)
            info["cached"] = True
            record["key"] = key
            return out
        except (OSError, ValueError, KeyError):
            pass  # unreadable cache entry (e.g. disk trouble): recompute it
    for attempt in range(1, job.retries.max_attempts + 1):
        info["attempts"] = attempt
        t0 = time.perf_counter()
        try:
            _maybe_inject_fault(job, stage, record["sequence_id"], attempt)
            out = compute()
            info["seconds"] += time.perf_counter() - t0
            store.put(stage, key, out)
            record["key"] = key
            return out
        except InputError as e:
            info["seconds"] += time.perf_counter() - t0
            _fail(record, stage, e, attempt)
            return None
        except Exception as e:  # noqa: BLE001 - any other error is transient until proven otherwise
            info["seconds"] += time.perf_counter() - t0
            if attempt == job.retries.max_attempts:
                _fail(record, stage, e, attempt)
                return None
            time.sleep(job.retries.backoff_s * 2 ** (attempt - 1))
    return None


def _maybe_inject_fault(job: Job, stage: str, sequence_id: str, attempt: int) -> None:
    """Testing aid (``testing.inject_failures`` in the job): raise on the first attempts."""
    for f in job.testing.inject_failures:
        if f.stage == stage and f.sequence_id == sequence_id and attempt <= f.times:
            raise RuntimeError(f"injected failure {attempt}/{f.times} in stage {stage}")


def step_ingest(item: CorpusItem, job: Job) -> dict:
    record = new_record(item)
    t0 = time.perf_counter()
    try:
        sha, local = _sha256_uri(item.uri)
        sidecar_sha = _sha256_uri(item.sidecar)[0] if item.sidecar else ""
        if local is None:
            local = _localize(item.uri, sha, job.work_path)
    except Exception as e:  # noqa: BLE001 - unreadable input, or a remote store failing: report it
        return _fail(record, "ingest", e, 1)
    record["source_sha256"] = sha
    hash_seconds = time.perf_counter() - t0
    cfg = job.stages.ingest
    key = stage_key("ingest", item.sequence_id, item.kind, sha, sidecar_sha, cfg.params_hash())
    _run(record, "ingest", job, key, Ingested,
         lambda: ingest(item.sequence_id, item.uri, local, item.kind, sha, item.sidecar, cfg))
    record["stages"]["ingest"]["seconds"] += hash_seconds
    return record


def step_synth(record: dict, job: Job) -> dict:
    if record["status"] != OK or record["kind"] != "synth":
        return record
    from hahoi_batch.stages.qc import kinematic_qc
    from hahoi_batch.stages.synth import synthesize

    store = Store(job.work_path)
    cfg = job.stages.synth
    key = stage_key("synth", record["key"], cfg.params_hash(), job.body_model.model_dump_json())

    def compute():
        ingested = store.get("ingest", record["key"], Ingested)
        body = body_model(job.body_model)
        seq = synthesize(ingested, cfg, body)
        seq.qc.update(kinematic_qc(seq.trajectories["kinematic"], seq.mesh, body, seq.fps))
        seq.code_version = __version__
        return seq

    if _run(record, "synth", job, key, Sequence, compute) is not None:
        record["final"] = "synth"
    return record


def step_human(record: dict, job: Job) -> dict:
    """Videos: the human anchor (``stages.human``: keypoints, temporal fit, world frame, camera).
    Stores a ``HumanResult``; its QC figures go into the record (``human_qc``)."""
    cfg = job.stages.human
    if record["status"] != OK or record["kind"] != "video" or not cfg.enabled:
        return record
    from hahoi_batch.perception.models import ModelsMissing
    from hahoi_batch.stages.human import HumanResult, reconstruct_human

    store = Store(job.work_path)
    ingest_key = record["key"]
    key = stage_key("human", ingest_key, cfg.params_hash(), job.body_model.model_dump_json())

    def compute():
        ingested = store.get("ingest", ingest_key, Ingested)
        body = body_model(job.body_model)
        try:
            pre = ingested.sidecar.get("precomputed", {})
            return reconstruct_human(ingested.local_path, body, cfg, intrinsics=sidecar_intrinsics(ingested.sidecar),
                                     keypoints_file=pre.get("keypoints"), hands_file=pre.get("mano"),
                                     params_file=pre.get("smplx_params"))
        except ModelsMissing as e:
            raise SetupError(str(e)) from e

    result = _run(record, "human", job, key, HumanResult, compute)
    record["ingest_key"] = ingest_key
    if result is not None:
        record["human_key"] = key
        record["human_qc"] = result.qc
        record["frames"] = len(result.times)
    return record


def step_object(record: dict, job: Job) -> dict:
    """Videos: the object-follow stage (``stages.object``: masks, mesh, scale, tracking) relative
    to the human anchor. Stores an ``ObjectResult``; its QC figures go into the record (``object_qc``)."""
    cfg = job.stages.object
    if record["status"] != OK or record["kind"] != "video" or not cfg.enabled or not record.get("human_key"):
        return record
    from hahoi_batch.stages.human import HumanResult
    from hahoi_batch.stages.object import ObjectResult, reconstruct_object

    store = Store(job.work_path)
    human_key, ingest_key = record["human_key"], record["ingest_key"]
    key = stage_key("object", human_key, cfg.params_hash())

    def compute():
        ingested = store.get("ingest", ingest_key, Ingested)
        human = store.get("human", human_key, HumanResult)
        body = body_model(job.body_model)
        return reconstruct_object(ingested.local_path, human, body, ingested.sidecar, cfg)

    result = _run(record, "object", job, key, ObjectResult, compute)
    if result is not None:
        record["object_key"] = key
        record["object_qc"] = result.qc
    return record


def step_kinematic(record: dict, job: Job) -> dict:
    """The kinematic sequence of the input: synthetic ones are complete after ``synth``; for
    videos tau0 is assembled from the human and object stages (``stages.object.assemble_kinematic``)."""
    if record["status"] != OK:
        return record
    store = Store(job.work_path)
    if record["kind"] == "video":
        if not record.get("object_key"):
            missing = "human" if not record.get("human_key") else "object"
            e = UnsupportedInput(f"{record['uri']}: the {missing} stage is disabled; a video needs the human and object "
                                 "stages to give a kinematic sequence")
            return _fail(record, "kinematic", e, 1)
        from hahoi_batch.stages.human import HumanResult
        from hahoi_batch.stages.object import ObjectResult, assemble_kinematic
        from hahoi_batch.stages.qc import kinematic_qc

        human_key, object_key = record["human_key"], record["object_key"]
        key = stage_key("kinematic", object_key, job.body_model.model_dump_json())

        def compute():
            ingested = store.get("ingest", record["ingest_key"], Ingested)
            human = store.get("human", human_key, HumanResult)
            obj = store.get("object", object_key, ObjectResult)
            body = body_model(job.body_model)
            traj = assemble_kinematic(human, obj, body)
            mesh = obj.mesh
            obj_doc = ingested.sidecar.get("object", {})
            if "mass" in obj_doc:
                mesh.mass = float(obj_doc["mass"])
            fps = float(ingested.video.fps) if ingested.video is not None else 30.0
            seq = Sequence(sequence_id=record["sequence_id"], fps=fps, source_uri=record["uri"],
                           source_sha256=record["source_sha256"], body_model=job.body_model.name, mesh=mesh,
                           trajectories={"kinematic": traj}, code_version=__version__)
            seq.qc.update(kinematic_qc(traj, mesh, body, fps))
            seq.qc["tracking_error"] = None  # no ground truth for a video
            return seq

        if _run(record, "kinematic", job, key, Sequence, compute) is None:
            return record
        record["final"] = "kinematic"
    seq = store.get(record["final"], record["key"], Sequence)
    record["frames"] = seq.num_frames
    return record


def step_physics(record: dict, job: Job) -> dict:
    """Project the kinematic sequence through physics (adds the ``physics`` trajectory)."""
    return step_physics_batch(job, record)[0]


def step_physics_batch(job: Job, *records: dict) -> list[dict]:
    """Project several kinematic sequences through physics in one task (``physics.batch_size``).

    With the ``ppo`` controller the batch trains one policy over all its sequences' worlds in one
    Newton model (different lengths and body shapes), so a GPU holds batch_size x ppo.num_envs
    worlds at once; ``mpc`` runs them one after another. Sequences already in the cache are
    reused; a transient failure retries the whole batch, and a batch that fails fails each of its
    sequences with that error.
    """
    cfg = job.stages.physics
    records = list(records)
    if not cfg.enabled:
        return records
    from hahoi_batch.stages.physics.stage import project

    store = Store(job.work_path)
    keys = {}
    pending = []
    for r in records:
        if r["status"] != OK:
            continue
        keys[id(r)] = stage_key("physics", r["key"], cfg.params_hash(), job.body_model.model_dump_json())
        if store.has("physics", keys[id(r)]):
            if _run(r, "physics", job, keys[id(r)], Sequence, lambda r=r: _project_batch([r], keys, job, project)[0]) is not None:
                r["final"] = "physics"
        else:
            pending.append(r)
    if not pending:
        return records
    lead, rest = pending[0], pending[1:]
    outs: list[Sequence] = []

    def compute():
        outs[:] = _project_batch(pending, keys, job, project)
        for r, out in zip(rest, outs[1:]):  # the lead's output is stored by _run
            store.put("physics", keys[id(r)], out)
        return outs[0]

    ok = _run(lead, "physics", job, keys[id(lead)], Sequence, compute) is not None
    share = lead["stages"]["physics"]
    for r in pending:
        r["stages"]["physics"] = {**share, "seconds": share["seconds"] / len(pending), "batch": len(pending)}
        if ok:
            r["key"], r["final"] = keys[id(r)], "physics"
        elif r is not lead:
            r["status"], r["error"] = lead["status"], dict(lead["error"])
    return records


def _project_batch(records: list[dict], keys: dict, job: Job, project) -> list[Sequence]:
    cfg = job.stages.physics
    store = Store(job.work_path)
    seqs = [store.get(r["final"], r["key"], Sequence) for r in records]
    body = body_model(job.body_model)
    # an interrupted training resumes here (one directory per batch)
    ckpt = job.work_path / "physics-checkpoints" / stage_key("physics-batch", *(keys[id(r)] for r in records))
    return project(seqs, body, cfg, device=cfg.sim.device, checkpoint_dir=ckpt)


def config_hash(job: Job) -> str:
    """Hash of every stage's parameters and the body model (what the results depend on)."""
    params = {name: getattr(job.stages, name).params_hash() for name in type(job.stages).model_fields}
    params["body_model"] = job.body_model.model_dump(mode="json")
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()


def run_sequence(item: CorpusItem, job: Job) -> dict:
    """All steps of one sequence in this process (what the Ray tasks do, chained)."""
    record = step_ingest(item, job)
    record = step_synth(record, job)
    record = step_human(record, job)
    record = step_object(record, job)
    record = step_kinematic(record, job)
    return step_physics(record, job)


def load_final(record: dict, job: Job) -> Sequence:
    """The sequence a successful record points to, stamped with the job's config hash."""
    seq = Store(job.work_path).get(record["final"], record["key"], Sequence)
    seq.config_hash = config_hash(job)
    return seq
