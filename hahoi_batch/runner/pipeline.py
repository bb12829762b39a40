"""The stage graph run as plain functions (no Ray here): one generic step for every stage.

``open_record`` hashes an input into a ``SequenceRecord``; ``run_stage`` runs one declared stage
(``stages.base.Stage``) for one or several records: it skips the stage where it does not apply,
finds its output in the content-addressed store or computes it with retries, stores it and notes
key, timings, attempts and QC in the record. ``run_sequence`` chains the whole graph in this
process; the Ray driver runs the same steps as tasks with each stage's resources.

Error classes: ``InputError`` (the input is unusable) and its subclasses ``UnsupportedInput`` and
``SetupError`` fail the sequence at once; any other exception is retried up to
``retries.max_attempts`` times, then fails the sequence.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import time
import traceback
from collections.abc import Sequence as Seq
from pathlib import Path

from hahoi_batch.atomic import sha256_file
from hahoi_batch.config import Job
from hahoi_batch.corpus import CorpusItem, _is_remote
from hahoi_batch.runner.record import FAILED, OK, Failure, SequenceRecord, StageRun  # noqa: F401 (re-exported)
from hahoi_batch.runner.store import Store, stage_key
from hahoi_batch.stages.base import SEQUENCE, SetupError, Stage, StageInput, UnsupportedInput  # noqa: F401
from hahoi_batch.stages.graph import GRAPH
from hahoi_batch.structures import Sequence
from hahoi_batch.video import InputError


def body_model(config=None):
    """The job's body model (a ``config.BodyModelConfig``; default Anny), loaded once per process.
    A missing SMPL-X / SMPL-H model file is a setup error: no sequence can run without it."""
    from hahoi_batch.config import BodyModelConfig

    try:
        return (config or BodyModelConfig()).load()
    except (FileNotFoundError, ValueError) as e:
        raise SetupError(f"body model: {e}") from e


# --- the input ------------------------------------------------------------------------------------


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


def new_record(item: CorpusItem) -> SequenceRecord:
    return SequenceRecord(sequence_id=item.sequence_id, uri=item.uri, kind=item.kind, sidecar=item.sidecar)


def open_record(item: CorpusItem, job: Job, first: str = "ingest") -> SequenceRecord:
    """The record of a corpus input, with the content hashes of the input and its sidecar and a
    local copy of a remote input. An unreadable input fails the record in stage ``first``."""
    record = new_record(item)
    t0 = time.perf_counter()
    try:
        record.source_sha256, local = _sha256_uri(item.uri)
        record.sidecar_sha256 = _sha256_uri(item.sidecar)[0] if item.sidecar else ""
        record.local_path = local or _localize(item.uri, record.source_sha256, job.work_path)
    except Exception as e:  # noqa: BLE001 - unreadable input, or a remote store failing: report it
        return _fail(record, first, e, 1)
    record.stages[first] = StageRun(seconds=time.perf_counter() - t0)  # hashing counts as the first stage's time
    return record


# --- one generic step -------------------------------------------------------------------------------


def _fail(record: SequenceRecord, stage: str, exc: BaseException, attempts: int, tb: str | None = None) -> SequenceRecord:
    message = str(exc).splitlines()[0][:500] if str(exc) else type(exc).__name__
    permanent = isinstance(exc, InputError)
    record.error = Failure(stage=stage, error=type(exc).__name__, message=message, attempts=attempts, permanent=permanent,
                           traceback=None if permanent else (tb or traceback.format_exc(limit=8))[-2000:])
    return record


def _maybe_inject_fault(job: Job, stage: str, sequence_ids: list[str], attempt: int) -> None:
    """Testing aid (``testing.inject_failures`` in the job): raise on the first attempts."""
    for f in job.testing.inject_failures:
        if f.stage == stage and f.sequence_id in sequence_ids and attempt <= f.times:
            raise RuntimeError(f"injected failure {attempt}/{f.times} in stage {stage}")


def _key_of(record: SequenceRecord, need: str) -> str | None:
    """The key of the output ``need`` names (``SEQUENCE``: the sequence so far), None if absent."""
    return record.keys.get(record.final) if need == SEQUENCE else record.keys.get(need)


def _stage_key(stage: Stage, job: Job, record: SequenceRecord) -> str:
    """The stage output's content key: its inputs' keys (or the input's bytes), its parameters and
    the body model."""
    if stage.needs:
        parts = [_key_of(record, n) for n in stage.needs]
    else:
        parts = [record.sequence_id, record.kind, record.source_sha256, record.sidecar_sha256]
    cfg = stage.config_of(job)
    if cfg is not None:
        parts.append(cfg.params_hash())
    if stage.uses_body:
        parts.append(job.body_model.model_dump_json())
    return stage_key(stage.name, *parts)


def _types(graph: Seq[Stage]) -> dict[str, type]:
    return {s.name: s.output for s in graph}


def _load(store: Store, types: dict[str, type], record: SequenceRecord, name: str):
    if name == SEQUENCE:
        return store.get(record.final, record.keys[record.final], Sequence)
    return store.get(name, record.keys[name], types[name])


def _accept(stage: Stage, record: SequenceRecord, key: str, out) -> None:
    record.keys[stage.name] = key
    if stage.qc is not None:
        record.qc[stage.name] = stage.qc(out)
    if stage.gives_sequence:
        record.final = stage.name
        record.frames = out.num_frames


def _missing_need(stage: Stage, job: Job, record: SequenceRecord, graph: Seq[Stage]) -> str | None:
    """Why ``stage`` cannot run for ``record`` (a needed output is absent), or None."""
    by_name = {s.name: s for s in graph}
    for need in stage.needs:
        if _key_of(record, need) is not None:
            continue
        if need == SEQUENCE:
            return f"{record.uri}: the {stage.name} stage needs a sequence, and no stage of this job gives one for a {record.kind} input"
        why = "is disabled in this job" if not by_name[need].enabled(job) else f"does not apply to {record.kind} inputs"
        return f"{record.uri}: the {stage.name} stage needs the {need} stage's output, and the {need} stage {why}"
    return None


def run_stage(stage: Stage, job: Job, *records: SequenceRecord, graph: Seq[Stage] | None = None) -> list[SequenceRecord]:
    """Run ``stage`` for the records it applies to (in place; returns the records).

    Outputs already in the store are reused; the others are computed, one record at a time, or
    all in one call for a batching stage (a transient failure then retries the batch, and a batch
    that fails fails each of its records with that error)."""
    graph = GRAPH if graph is None else graph
    store = Store(job.work_path)
    pending: list[tuple[SequenceRecord, str]] = []
    for r in records:
        if not (r.ok and stage.enabled(job) and stage.applies(r.kind)):
            continue
        if (why := _missing_need(stage, job, r, graph)) is not None:
            _fail(r, stage.name, UnsupportedInput(why), 1)
            continue
        key = _stage_key(stage, job, r)
        run = r.stages.setdefault(stage.name, StageRun())
        if store.has(stage.name, key):
            try:
                out = store.get(stage.name, key, stage.output)
            except (OSError, ValueError, KeyError):
                pass  # unreadable cache entry (e.g. disk trouble): recompute it
            else:
                run.cached = True
                _accept(stage, r, key, out)
                continue
        pending.append((r, key))
    groups = [pending] if stage.batch else [[p] for p in pending]
    for group in groups:
        if group:
            _compute(stage, job, store, group, _types(graph))
    return list(records)


def _placement(stage: Stage, job: Job) -> tuple[str | None, list[str] | None]:
    """(Ray node id, GPU ids Ray gave this task) inside a Ray task, else (None, None). A stage that
    asked for GPUs must see a CUDA device: Ray hides all others (``CUDA_VISIBLE_DEVICES``), so
    ``cuda:0`` is the card it gave, and no visible device means a node without one (SetupError)."""
    import sys

    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return None, None
    ctx = ray.get_runtime_context()
    if ctx.worker.mode != ray.WORKER_MODE:
        return None, None
    gpus = [str(g) for g in ray.get_gpu_ids()]
    wanted = stage.resources_of(job).num_gpus
    if wanted and not job.testing.fake_gpus:
        import torch

        if not torch.cuda.is_available():
            raise SetupError(f"stage {stage.name} asked for {wanted:g} GPU and Ray gave it {gpus or 'none'}, but this node "
                             f"({ctx.get_node_id()[:12]}) has no visible CUDA device (CUDA_VISIBLE_DEVICES="
                             f"{os.environ.get('CUDA_VISIBLE_DEVICES', '')!r}); give it GPU nodes or set "
                             f"stages.{stage.name}.resources.num_gpus: 0")
    return ctx.get_node_id(), gpus


def _compute(stage: Stage, job: Job, store: Store, group: list[tuple[SequenceRecord, str]], types: dict[str, type]) -> None:
    cfg = stage.config_of(job)
    body = functools.partial(body_model, job.body_model)
    inputs = [StageInput(r, cfg, job, key, functools.partial(_load, store, types, r), body) for r, key in group]
    runs = [r.stages[stage.name] for r, _ in group]
    if stage.batch:
        for run in runs:
            run.batch = len(group)
    ids = [r.sequence_id for r, _ in group]
    try:
        node, gpus = _placement(stage, job)
    except SetupError as e:
        for r, _ in group:
            _fail(r, stage.name, e, 1)
        return
    for run in runs:
        run.node, run.gpus = node, gpus
    _reset_peak_rss()
    try:
        _attempts(stage, job, store, group, inputs, runs, ids)
    finally:
        peak = _peak_rss_mb()
        for run in runs:
            run.peak_rss_mb = peak


def _reset_peak_rss() -> None:
    """Start a new peak-RSS window for this process (Linux: ``clear_refs`` 5 resets VmHWM)."""
    with contextlib.suppress(OSError):
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")


def _peak_rss_mb() -> float | None:
    """This process's peak resident memory [MiB] since :func:`_reset_peak_rss` (VmHWM)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)
    except (OSError, ValueError):
        pass
    return None


def _attempts(stage: Stage, job: Job, store: Store, group, inputs, runs, ids) -> None:
    """Run the stage up to ``retries.max_attempts`` times; store and accept, or fail, the group."""
    for attempt in range(1, job.retries.max_attempts + 1):
        t0 = time.perf_counter()
        error, tb = None, None
        try:
            _maybe_inject_fault(job, stage.name, ids, attempt)
            outs = stage.run(inputs) if stage.batch else [stage.run(inputs[0])]
            for (_, key), out in zip(group, outs, strict=True):
                store.put(stage.name, key, out)
        except InputError as e:
            error = e
        except Exception as e:  # noqa: BLE001 - any other error is transient until proven otherwise
            error, tb = e, traceback.format_exc(limit=8)
        share = (time.perf_counter() - t0) / len(group)  # a batch's time, split evenly
        for run in runs:
            run.attempts, run.seconds = attempt, run.seconds + share
        if error is None:
            for (r, key), out in zip(group, outs):
                _accept(stage, r, key, out)
            return
        if isinstance(error, InputError) or attempt == job.retries.max_attempts:
            for r, _ in group:
                _fail(r, stage.name, error, attempt, tb)
            return
        time.sleep(job.retries.backoff_s * 2 ** (attempt - 1))


def close_record(record: SequenceRecord) -> SequenceRecord:
    """After the last stage: a record that came through without a sequence fails (no stage of the
    job gives one for its kind, e.g. ``synth`` disabled)."""
    if record.ok and record.final is None:
        _fail(record, "kinematic", UnsupportedInput(f"{record.uri}: no stage of this job gives a sequence for a {record.kind} input"), 1)
    return record


# --- the graph --------------------------------------------------------------------------------------


def start(item: CorpusItem, job: Job, graph: Seq[Stage] | None = None) -> SequenceRecord:
    """A corpus input's record after the graph's first stage (one task: hashing and ingest)."""
    graph = GRAPH if graph is None else graph
    record = open_record(item, job, graph[0].name)
    return run_stage(graph[0], job, record, graph=graph)[0]


def step(name: str, job: Job, graph: Seq[Stage] | None, record: SequenceRecord) -> SequenceRecord:
    """One stage, by name, for one record (a Ray task per stage and sequence)."""
    graph = GRAPH if graph is None else graph
    return run_stage(next(s for s in graph if s.name == name), job, record, graph=graph)[0]


def step_batch(name: str, job: Job, graph: Seq[Stage] | None, *records: SequenceRecord) -> list[SequenceRecord]:
    """One batching stage for several records in one task (``batch_size`` of them)."""
    graph = GRAPH if graph is None else graph
    return run_stage(next(s for s in graph if s.name == name), job, *records, graph=graph)


def run_sequence(item: CorpusItem, job: Job, graph: Seq[Stage] | None = None) -> SequenceRecord:
    """Every stage of one sequence in this process (what the Ray tasks do, chained)."""
    graph = GRAPH if graph is None else graph
    record = start(item, job, graph)
    for stage in graph[1:]:
        run_stage(stage, job, record, graph=graph)
    return close_record(record)


def config_hash(job: Job) -> str:
    """Hash of every stage's parameters and the body model (what the results depend on)."""
    params = {name: getattr(job.stages, name).params_hash() for name in type(job.stages).model_fields}
    params["body_model"] = job.body_model.model_dump(mode="json")
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()


def load_final(record: SequenceRecord, job: Job) -> Sequence:
    """The sequence a successful record points to, stamped with the job's config hash."""
    seq = Store(job.work_path).get(record.final, record.keys[record.final], Sequence)
    seq.config_hash = config_hash(job)
    return seq
