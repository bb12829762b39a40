"""Ray driver of a corpus conversion job.

Per sequence, one Ray task per stage step (with that stage's resources), chained by object refs;
outputs travel through the content-addressed work dir, refs carry only small records. Sequences
are assigned to shards by corpus order (``index // shard_size``); a shard is written by one task as
soon as all its sequences have finished, and ``dataset.json`` is updated by the driver alone.

Resume: complete shards (valid manifest) are skipped; stage outputs already in the work dir are
reused. Ray re-runs a task whose worker or node died (``max_retries``); steps are idempotent.
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import datetime as _dt
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from hahoi_batch import __version__, atomic, layout
from hahoi_batch.config import Job
from hahoi_batch.corpus import CorpusItem, enumerate_corpus
from hahoi_batch.export.shard import DatasetWriter, ShardExists, ShardWriter
from hahoi_batch.runner import pipeline
from hahoi_batch.runner.progress import Progress
from hahoi_batch.runner.record import SequenceRecord
from hahoi_batch.runner.store import Store
from hahoi_batch.stages.base import Stage, check_graph
from hahoi_batch.stages.graph import GRAPH
from hahoi_batch.storage import Root

SYSTEM_RETRIES = 3
"""Ray-level re-executions of a task whose worker process or node died."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def write_shard(job: Job, index: int, records: list[SequenceRecord]) -> dict:
    """Write shard ``index`` from the successful records (a Ray task). Idempotent: a shard that
    is already complete with the same sequences is left as it is."""
    body = pipeline.body_model(job.body_model)
    root = Root(job.output)
    ids = sorted(r.sequence_id for r in records)
    existing = layout.read_manifest(layout.shard_root(root, layout.shard_name(index)))
    if existing is not None and list(existing.sequence_ids) == ids:
        return {"index": index, "sequences": len(ids), "frames": existing.rows.frames, "reused": True}
    t0 = time.perf_counter()
    try:
        writer = ShardWriter(root, index, body, scratch=_scratch(job) if root.remote else None,
                             lock=job.work_path / "locks" / f"{layout.shard_name(index)}.lock")
    except ShardExists:  # written meanwhile by a writer of an earlier, killed run
        existing = layout.read_manifest(layout.shard_root(root, layout.shard_name(index)))
        if existing is None or list(existing.sequence_ids) != ids:
            raise
        return {"index": index, "sequences": len(ids), "frames": existing.rows.frames, "reused": True}
    try:
        for k, r in enumerate(sorted(records, key=lambda r: r.sequence_id)):
            writer.add(pipeline.load_final(r, job))
            if k == 0 and index in job.testing.fail_shard_writes:  # a disk that fills up mid-shard
                raise OSError(errno.ENOSPC, f"No space left on device (injected by testing.fail_shard_writes, shard {index})")
        info = writer.finalize()
    except BaseException:
        writer.abort()
        raise
    return {"index": index, "sequences": info.sequences, "frames": info.frames, "seconds": time.perf_counter() - t0, "reused": False}


def write_preview(job: Job, rec: SequenceRecord) -> dict:
    """Render one converted sequence's preview into ``<output>/previews`` (a Ray task). A preview
    never fails the job: an error comes back as ``{"ok": False, "error": ...}``."""
    from hahoi_batch.review.preview import PREVIEW_DIR, source_video
    from hahoi_batch.review.preview import write_preview as render

    t0 = time.perf_counter()
    try:
        seq = pipeline.load_final(rec, job)
        video = source_video(rec.local_path or rec.uri) if rec.kind == "video" else None
        root = Root(job.output)
        if root.remote:  # rendered in scratch space, then uploaded whole
            with tempfile.TemporaryDirectory(dir=_scratch(job)) as tmp:
                files = render(seq, pipeline.body_model(job.body_model), tmp, job.previews, video)
                for path in sorted(Path(tmp).iterdir()):
                    root.put_file(path, f"{PREVIEW_DIR}/{path.name}")
        else:
            files = render(seq, pipeline.body_model(job.body_model), root.local(PREVIEW_DIR), job.previews, video)
        return {"sequence_id": rec.sequence_id, "ok": True, "frames": files.frames, "seconds": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001 - reported in job_report.json and the HTML report
        return {"sequence_id": rec.sequence_id, "ok": False, "error": f"{type(e).__name__}: {e}",
                "seconds": time.perf_counter() - t0}


def _scratch(job: Job) -> Path:
    """Local scratch space of a job whose output is an object store (staged shards, previews)."""
    path = job.work_path / "scratch"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _wants_preview(job: Job, rec: SequenceRecord) -> bool:
    return job.previews.enabled and rec.ok and (rec.kind == "video" or job.previews.synthetic)


def _init_ray(job: Job):
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    if ray.is_initialized():
        return ray
    common = dict(log_to_driver=False, logging_level="ERROR", configure_logging=True)
    if job.ray.address:
        ray.init(address=job.ray.address, **common)
    else:  # embedded: a new local instance, never a stray `ray start` cluster found on this host
        ray.init(
            address="local",
            num_cpus=job.ray.num_cpus,
            object_store_memory=job.ray.object_store_mb * 1024 * 1024,
            include_dashboard=False,
            **common,
        )
    return ray


def _options(r) -> dict:
    """Ray task options from a stage's ``Resources``."""
    opts = {"num_cpus": r.num_cpus, "num_gpus": r.num_gpus, "max_retries": SYSTEM_RETRIES, "retry_exceptions": False}
    if r.memory_mb:
        opts["memory"] = r.memory_mb * 1024 * 1024
    return opts


class _Tally:
    """What the report needs, aggregated as results arrive (bounded memory)."""

    def __init__(self):
        self.status = collections.Counter()
        self.frames = 0
        self.stage = collections.defaultdict(lambda: {"executed": 0, "cached": 0, "seconds": 0.0, "attempts": 0})
        self.failures: list[dict] = []

    def add(self, rec: SequenceRecord, previous_run: bool = False) -> None:
        self.status["ok" if rec.ok else "failed"] += 1
        if previous_run:
            self.status["from_previous_run"] += 1
        if rec.ok:
            self.frames += rec.frames
        else:
            e = rec.error
            self.failures.append({"sequence_id": rec.sequence_id, "uri": rec.uri, "stage": e.stage, "error": e.error,
                                  "message": e.message, "attempts": e.attempts, "permanent": e.permanent})
        if previous_run:
            return
        for name, run in rec.stages.items():
            s = self.stage[name]
            s["cached" if run.cached else "executed"] += 1
            s["seconds"] += run.seconds
            s["attempts"] += run.attempts
            if run.peak_rss_mb is not None:
                s["peak_rss_mb"] = max(s.get("peak_rss_mb", 0.0), run.peak_rss_mb)


@dataclasses.dataclass
class Plan:
    """What a job will do: items (sorted by sequence id), shards (index -> its items, by corpus
    position), complete (indices of shards with a valid manifest already: skipped), todo (the rest)."""

    items: list[CorpusItem]
    shards: dict[int, list[CorpusItem]]
    complete: list[int]
    todo: list[int]


def plan(job: Job) -> Plan:
    """Enumerate the corpus and assign shards; a shard whose manifest is valid is complete. Costs
    the corpus listing plus one manifest read per shard (``tools/bench.py plan`` measures it)."""
    items = enumerate_corpus(job.corpus)
    shards: dict[int, list[CorpusItem]] = collections.defaultdict(list)
    for i, item in enumerate(items):
        shards[i // job.shard_size].append(item)
    root = Root(job.output)
    complete, todo = [], []
    for index in sorted(shards):
        done = layout.read_manifest(layout.shard_root(root, layout.shard_name(index))) is not None
        (complete if done else todo).append(index)
    return Plan(items, dict(shards), complete, todo)


def convert(job: Job, job_file: str | None = None, stream=None, graph: tuple[Stage, ...] = GRAPH) -> dict:
    """Run the job through ``graph`` (the stage declarations; default ``stages.graph.GRAPH``);
    returns the job report (also written to ``<output>/job_report.json``)."""
    stream = stream or sys.stderr
    check_graph(graph)
    started = _now()
    t_start = time.perf_counter()
    root = Root(job.output)
    p = plan(job)
    items, shards = p.items, p.shards
    body = pipeline.body_model(job.body_model)
    writer = DatasetWriter.open(root, body, job.shard_size)
    store = Store(job.work_path)
    tally = _Tally()
    todo = [(index, item) for index in p.todo for item in shards[index]]
    skipped_shards = len(p.complete)
    for index in p.complete:  # earlier outcomes, for the report
        for item in shards[index]:
            doc = store.get_result(item.sequence_id)
            rec = pipeline.new_record(item) if doc is None else SequenceRecord.from_json(doc)
            tally.add(rec, previous_run=True)

    progress = Progress(len(items), stream, job.progress_interval_s, skipped=len(items) - len(todo))
    stream.write(f"hahoi-batch {__version__}: job {job.name}: {len(items)} sequences in {len(shards)} shards "
                 f"({skipped_shards} complete already), output {root}\n")
    stream.flush()

    ray = _init_ray(job)
    # one task per stage and sequence, chained by refs; a batching last stage (physics with
    # batch_size > 1) gathers finished records into batches, one task each
    last = graph[-1]
    batch_size = last.batch_size(job) if last.enabled(job) else 1
    chained = graph if batch_size == 1 else graph[:-1]
    graph_ref = None if graph is GRAPH else ray.put(tuple(graph))
    start_t = ray.remote(pipeline.start).options(**_options(graph[0].resources_of(job)))
    step_t = {s.name: ray.remote(pipeline.step).options(**_options(s.resources_of(job))) for s in chained[1:]}
    batch_t = ray.remote(pipeline.step_batch).options(**_options(last.resources_of(job)))
    shard_t = ray.remote(write_shard).options(**_options(job.stages.export.resources))
    preview_t = ray.remote(write_preview).options(num_cpus=1, max_retries=SYSTEM_RETRIES, retry_exceptions=False)
    job_ref = ray.put(job)
    cluster = ray.cluster_resources()
    cpus = int(cluster.get("CPU", 1))
    for s in graph:  # Ray would hold such tasks until GPU nodes join: say so now
        want = s.resources_of(job).num_gpus if s.enabled(job) else 0
        if want and cluster.get("GPU", 0) < want:
            stream.write(f"warning: stage {s.name} asks for {want:g} GPU per task, the cluster has {cluster.get('GPU', 0):g}: "
                         f"its tasks wait until GPU nodes join (or set stages.{s.name}.resources.num_gpus: 0)\n")
    max_in_flight = job.ray.max_in_flight or max(2, 2 * cpus)

    remaining = collections.Counter(index for index, _ in todo)
    ok_records: dict[int, list[SequenceRecord]] = collections.defaultdict(list)
    in_flight: dict = {}  # last chained ref -> (shard index, [(stage name, ref)] of its steps, for the progress line)
    waiting: list[tuple[int, SequenceRecord]] = []  # records waiting for a batch of the last stage
    batches: dict = {}  # batch ref -> shard indices
    shard_refs: dict = {}
    preview_refs: dict = {}  # preview ref -> sequence id
    previews = {"written": 0, "failed": [], "seconds": 0.0}
    shard_stats = {"written": 0, "reused": 0, "skipped": skipped_shards, "seconds": 0.0, "failed": []}
    queue = collections.deque(todo)
    interrupted = False

    def running() -> int:
        return len(in_flight) + len(waiting) + sum(len(v) for v in batches.values())

    def finish(index: int, rec: SequenceRecord) -> None:
        pipeline.close_record(rec)
        store.put_result(rec.sequence_id, rec.to_json())
        tally.add(rec)
        progress.update(done=int(rec.ok), failed=int(not rec.ok), frames=rec.frames if rec.ok else 0)
        if rec.ok:
            ok_records[index].append(rec)
        remaining[index] -= 1
        if remaining[index] == 0:  # written even when empty: it records the shard as done
            recs = ok_records.pop(index, [])
            shard_refs[shard_t.remote(job_ref, index, recs)] = (index, recs)

    def stages_running() -> dict[str, int]:
        """Sequences per stage now running (or waiting for resources), in graph order."""
        chains = [chain for _, chain in in_flight.values()]
        steps = [ref for chain in chains for _, ref in chain]
        done = set(ray.wait(steps, num_returns=len(steps), timeout=0)[0]) if steps else set()
        counts = collections.Counter()
        for chain in chains:
            counts[next((name for name, ref in chain if ref not in done), chain[-1][0])] += 1
        for recs in batches.values():
            counts[last.name] += len(recs)
        if waiting:
            counts[f"{last.name} (batching)"] += len(waiting)
        if preview_refs:
            counts["preview"] += len(preview_refs)
        order = {s.name: i for i, s in enumerate(graph)}
        return dict(sorted(counts.items(), key=lambda kv: order.get(kv[0].split()[0], len(order))))

    try:
        while queue or in_flight or waiting or batches or shard_refs or preview_refs:
            while queue and running() < max_in_flight:
                index, item = queue.popleft()
                ref = start_t.remote(item, job_ref, graph_ref)
                chain = [(graph[0].name, ref)]
                for s in chained[1:]:
                    ref = step_t[s.name].remote(s.name, job_ref, graph_ref, ref)
                    chain.append((s.name, ref))
                in_flight[ref] = (index, chain)
            # full batches; the last, partial one when nothing else can join it
            while len(waiting) >= batch_size or (waiting and not in_flight and (not queue or running() >= max_in_flight)):
                group, waiting[:] = waiting[:batch_size], waiting[batch_size:]
                batches[batch_t.remote(last.name, job_ref, graph_ref, *(rec for _, rec in group))] = [index for index, _ in group]
            if progress.due():
                progress.update(running=running(), stages=stages_running())
            ready, _ = ray.wait(list(in_flight) + list(batches) + list(shard_refs) + list(preview_refs), num_returns=1, timeout=1.0)
            for ref in ready:
                if ref in preview_refs:
                    preview_refs.pop(ref)
                    info = ray.get(ref)
                    previews["seconds"] += info["seconds"]
                    if info["ok"]:
                        previews["written"] += 1
                    else:
                        previews["failed"].append({"sequence_id": info["sequence_id"], "error": info["error"]})
                elif ref in shard_refs:
                    index, recs = shard_refs.pop(ref)
                    try:
                        info = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - e.g. a full disk: the shard stays invisible, the job goes on
                        cause = getattr(e, "cause", None) or e
                        first = (str(cause).splitlines() or [""])[0][:300]
                        shard_stats["failed"].append({"shard": layout.shard_name(index), "sequences": len(recs),
                                                      "error": f"{type(cause).__name__}: {first}"})
                        stream.write(f"error: {layout.shard_name(index)} not written ({type(cause).__name__}: {first}); "
                                     "its sequences' stages are kept: run the same command again to write it\n")
                        continue
                    shard_stats["reused" if info["reused"] else "written"] += 1
                    shard_stats["seconds"] += info.get("seconds", 0.0)
                    writer.finalize()  # dataset.json now lists the new shard
                    for rec in recs:  # previews read the stage outputs, not the shard: they never hold it back
                        if _wants_preview(job, rec):
                            preview_refs[preview_t.remote(job_ref, rec)] = rec.sequence_id
                elif ref in batches:
                    for index, rec in zip(batches.pop(ref), ray.get(ref)):
                        finish(index, rec)
                else:
                    (index, _), rec = in_flight.pop(ref), ray.get(ref)
                    if batch_size > 1 and rec.ok:
                        waiting.append((index, rec))
                    else:
                        finish(index, rec)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.close()

    writer.finalize()
    wall = time.perf_counter() - t_start
    stage_seconds = sum(s["seconds"] for s in tally.stage.values()) + shard_stats["seconds"]
    ran = len(todo)
    report = {
        "job": job.name,
        "job_file": job_file,
        "status": "interrupted" if interrupted else "finished",
        "code_version": __version__,
        "started_at": started,
        "finished_at": _now(),
        "wall_seconds": round(wall, 3),
        "output": root.uri if root.remote else str(Path(root.uri).resolve()),
        "dataset": root.display(layout.DATASET_JSON) if root.remote else str(Path(root.uri, layout.DATASET_JSON).resolve()),
        "work_dir": str(job.work_path.resolve()),
        "counts": {"total": len(items), "ok": tally.status["ok"], "failed": tally.status["failed"],
                   "from_previous_run": tally.status["from_previous_run"]},
        "frames": tally.frames,
        "frames_per_second": round(tally.frames / wall, 2) if wall > 0 else None,
        "stages": {k: {**v, "seconds": round(v["seconds"], 3)} for k, v in tally.stage.items()},
        "shards": shard_stats,
        "previews": {**previews, "seconds": round(previews["seconds"], 3)},
        "runner": {
            "parallelism": cpus,
            "stage_seconds": round(stage_seconds, 3),
            "overhead_seconds_per_sequence": round(max(0.0, wall - stage_seconds / max(cpus, 1)) / ran, 4) if ran else None,
        },
        "failures_by_reason": _group_failures(tally.failures),
        "failures": tally.failures,
    }
    root.write_text("job_report.json", json.dumps(report, indent=1) + "\n")
    _write_html_report(root, stream)
    if interrupted:
        raise KeyboardInterrupt
    return report


def _write_html_report(root: Root, stream) -> None:
    """``report.html`` beside ``job_report.json``; a report that cannot be written is a warning."""
    from hahoi_batch.review.report import write_report

    try:
        write_report(root)
    except Exception as e:  # noqa: BLE001 - the dataset and job_report.json are written already
        stream.write(f"warning: report.html not written: {type(e).__name__}: {e}\n")


def _group_failures(failures: list[dict]) -> list[dict]:
    groups: dict = {}
    for f in failures:
        g = groups.setdefault((f["stage"], f["error"]), {"stage": f["stage"], "error": f["error"], "count": 0,
                                                         "example": f["message"], "sequences": []})
        g["count"] += 1
        if len(g["sequences"]) < 10:
            g["sequences"].append(f["sequence_id"])
    return sorted(groups.values(), key=lambda g: -g["count"])


def summary(report: dict) -> str:
    """The human summary printed at the end of a job."""
    c = report["counts"]
    lines = [
        f"job {report['job']} {report['status']} in {report['wall_seconds']:.1f} s: "
        f"{c['ok']} converted, {c['failed']} failed, of {c['total']} ({c['from_previous_run']} from a previous run)",
        f"frames: {report['frames']} ({report['frames_per_second']} frames/s)",
    ]
    for name, s in report["stages"].items():
        peak = f"  peak {s['peak_rss_mb']:.0f} MiB" if s.get("peak_rss_mb") else ""
        lines.append(f"  stage {name:<10} executed {s['executed']:>5}  cached {s['cached']:>5}  {s['seconds']:9.2f} s{peak}")
    sh = report["shards"]
    lines.append(f"shards: {sh['written']} written, {sh['skipped']} already complete"
                 + (f", {len(sh['failed'])} NOT written" if sh.get("failed") else ""))
    for f in sh.get("failed", []):
        lines.append(f"  {f['shard']} ({f['sequences']} sequences) not written: {f['error']}; run the same command again to resume")
    pv = report.get("previews")
    if pv and (pv["written"] or pv["failed"]):
        lines.append(f"previews: {pv['written']} written ({pv['seconds']:.1f} s), {len(pv['failed'])} failed")
        for f in pv["failed"][:5]:
            lines.append(f"  preview of {f['sequence_id']} failed: {f['error']}")
    for g in report["failures_by_reason"]:
        lines.append(f"  failed in {g['stage']}: {g['error']} x{g['count']}: {g['example']}")
    lines.append(f"dataset: {report['output']}")
    lines.append(f"report:  {report['output']}/report.html ({report['output']}/job_report.json)")
    return "\n".join(lines)
