"""Scale-out benchmark (``python tools/bench.py scale``): a fixed rendered corpus converted by the
real CLI (``hahoi-batch convert JOB --address``) on a local multi-node Ray cluster on loopback.

The cluster is a head node (CPUs, no GPU, the dashboard for Ray's state API) and ``--gpu-nodes``
worker nodes started with ``--gpus-per-node`` GPUs each (``ray start --num-gpus``; on a machine
without CUDA they are fake and the job sets ``testing.fake_gpus``, so the GPU stages run their
CPU code under jobs/cluster.yaml's GPU fractions), plus ``--cpu-nodes`` CPU-only workers. Every
node gets its own free ports; the head a temporary ``--temp-dir``. The cluster is stopped at the
end, also on an error or SIGTERM, by signalling the process groups of the ``ray start --block``
commands started here and then any process naming that temp dir (``ray stop`` would stop every Ray
instance on the host).

``summarize`` turns the job report, the sequence records and Ray's node and task tables into the
figures: sequences per hour, stage seconds grouped as decode / perception / contact / physics /
writing, the reserved GPU share, and the placement of each stage's tasks.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# jobs/cluster.yaml's GPU fractions per task; devices stay on the CPU here (fake GPUs)
GPU_FRACTIONS = {"human": 0.25, "object": 0.5, "contact": 0.25, "physics": 1.0}
# how the issue groups the time: stage -> group ("writing" is the shard tasks)
GROUPS = {"ingest": "decode", "human": "perception", "object": "perception", "kinematic": "kinematic",
          "contact": "contact", "physics": "physics"}


def scale_job(corpus: Path, out: Path, *, shard_size: int, physics_batch: int, fake_gpus: bool, threads: int = 1) -> dict:
    """The benchmark's job: the rendered videos through every stage with jobs/cluster.yaml's GPU
    fractions, one CPU per task, no previews. With fake GPUs the stages run on the CPU and physics
    on the ``mpc`` controller; with real ones on ``cuda`` and physics on ``ppo`` (jobs/cluster.yaml)."""
    dev = "cpu" if fake_gpus else "cuda"
    physics = ({"controller": "mpc", "mpc": {"threads": threads}} if fake_gpus
               else {"controller": "ppo", "sim": {"device": "cuda:0"}})
    cpu = {"num_cpus": 1}
    gpu = {name: {"num_cpus": 1, "num_gpus": f} for name, f in GPU_FRACTIONS.items()}
    return {
        "name": "scale",
        "corpus": {"inputs": [str(corpus)], "include": ["*.mp4"]},
        "output": str(out / "dataset"),
        "work_dir": str(out / "work"),
        "shard_size": shard_size,
        "stages": {
            "ingest": {"resources": cpu},
            "human": {"resources": gpu["human"], "fit": {"device": dev, "threads": threads}},
            "object": {"resources": gpu["object"], "device": "cpu" if fake_gpus else "cuda:0"},
            "contact": {"resources": gpu["contact"], "device": dev, "threads": threads},
            "physics": {"resources": gpu["physics"], **physics, "batch_size": physics_batch},
            "export": {"resources": cpu},
        },
        "previews": {"enabled": False},
        "retries": {"max_attempts": 2, "backoff_s": 0.5},
        "progress_interval_s": 30,
        "testing": {"fake_gpus": fake_gpus},
    }


def summarize(report: dict, records: list[dict], nodes: dict[str, str], tasks: list[dict], resources: dict[str, dict],
              gpus_total: float) -> dict:
    """The figures of one run.

    report: ``job_report.json``; records: the ``<work>/results/*.json`` documents; nodes: Ray node
    id -> label (``head``, ``gpu-node-1``, ...); tasks: Ray's task table rows as ``{"name",
    "node_id", "required_resources", "state"}``; resources: stage -> the resources its tasks ask for;
    gpus_total: GPUs in the cluster. The reserved GPU share is the GPU-seconds the GPU stages
    held (fraction x their seconds) over ``gpus_total`` x the job's wall time: what Ray reserved,
    not what a card computed."""
    wall = float(report["wall_seconds"])
    ok = int(report["counts"]["ok"])
    stages = report.get("stages", {})
    seconds = {name: round(float(s["seconds"]), 2) for name, s in stages.items()}
    groups: dict[str, float] = collections.defaultdict(float)
    for name, s in seconds.items():
        groups[GROUPS.get(name, name)] += s
    groups["writing"] = float(report.get("shards", {}).get("seconds", 0.0))
    placement: dict[str, dict] = {}
    gpu_seconds = 0.0
    for rec in records:
        for name, run in rec.get("stages", {}).items():
            if run.get("cached"):
                continue
            p = placement.setdefault(name, {"requested": resources.get(name, {}), "nodes": collections.Counter(), "gpu_ids": set()})
            p["nodes"][nodes.get(run.get("node"), run.get("node") or "outside Ray")] += 1
            p["gpu_ids"].update(run.get("gpus") or [])
            gpu_seconds += float(resources.get(name, {}).get("num_gpus", 0.0)) * float(run.get("seconds", 0.0))
    for p in placement.values():
        p["nodes"] = dict(sorted(p["nodes"].items()))
        p["gpu_ids"] = sorted(p["gpu_ids"])
    order = list(GROUPS) + sorted(set(placement) - set(GROUPS))
    placement = {name: placement[name] for name in order if name in placement}
    group_order = ["decode", "perception", "kinematic", "contact", "physics", "writing"]
    groups = {g: groups[g] for g in group_order + sorted(set(groups) - set(group_order)) if g in groups}
    ray_tasks: dict[str, dict] = {}
    for t in tasks:
        res = {k: v for k, v in sorted((t.get("required_resources") or {}).items()) if k in ("CPU", "GPU", "memory")}
        key = t["name"] + " " + json.dumps(res, sort_keys=True)
        row = ray_tasks.setdefault(key, {"task": t["name"], "resources": res, "nodes": collections.Counter()})
        row["nodes"][nodes.get(t.get("node_id"), t.get("node_id") or "unscheduled")] += 1
    return {
        "sequences": len(records), "ok": ok, "failed": int(report["counts"]["failed"]),
        "frames": int(report.get("frames", 0)), "job_wall_s": round(wall, 1),
        "sequences_per_hour": round(3600.0 * ok / wall, 1) if wall > 0 else None,
        "frames_per_s": report.get("frames_per_second"),
        "stage_seconds": seconds,
        "group_seconds": {k: round(v, 2) for k, v in groups.items()},
        "parallelism": report.get("runner", {}).get("parallelism"),
        "overhead_s_per_sequence": report.get("runner", {}).get("overhead_seconds_per_sequence"),
        "gpus": gpus_total,
        "reserved_gpu_share": round(gpu_seconds / (gpus_total * wall), 3) if gpus_total and wall > 0 else None,
        "placement": placement,
        "ray_tasks": sorted(({**r, "nodes": dict(sorted(r["nodes"].items()))} for r in ray_tasks.values()),
                            key=lambda r: (r["task"], json.dumps(r["resources"]))),
        "failures": [{k: f.get(k) for k in ("sequence_id", "stage", "error", "message")} for f in report.get("failures", [])],
    }


def stage_resources(job: dict) -> dict[str, dict]:
    """Stage -> ``{"num_cpus", "num_gpus"}`` its tasks ask for (the validated job, defaults included)."""
    from hahoi_batch.config import Job
    from hahoi_batch.stages.graph import GRAPH

    j = Job.model_validate(job)
    out = {s.name: s.resources_of(j) for s in GRAPH}
    out["export"] = j.stages.export.resources
    return {name: {"num_cpus": r.num_cpus, "num_gpus": r.num_gpus} for name, r in out.items()}


def table(s: dict) -> str:
    """Markdown tables of a summary: time per group and placement per stage."""
    lines = ["| figure | value |", "|---|---|",
             f"| sequences converted / failed | {s['ok']} / {s['failed']} |",
             f"| job wall time | {s['job_wall_s']} s |",
             f"| sequences per hour | {s['sequences_per_hour']} |",
             f"| reserved GPU share ({s['gpus']:g} GPU) | {s['reserved_gpu_share']} |"]
    lines += [f"| {g} stage time | {v} s |" for g, v in s["group_seconds"].items()]
    lines += ["", "| stage | requested per task | tasks per node | GPU ids |", "|---|---|---|---|"]
    for name, p in s["placement"].items():
        req = ", ".join(f"{k} {v:g}" for k, v in p["requested"].items() if k != "memory_mb") or "-"
        where = ", ".join(f"{n}: {c}" for n, c in p["nodes"].items())
        lines.append(f"| {name} | {req} | {where} | {', '.join(p['gpu_ids']) or '-'} |")
    lines += ["", "| Ray task | resources | tasks per node |", "|---|---|---|"]
    for r in s["ray_tasks"]:
        res = ", ".join(f"{k} {v:g}" for k, v in r["resources"].items()) or "-"
        lines.append(f"| `{r['task']}` | {res} | {', '.join(f'{n}: {c}' for n, c in r['nodes'].items())} |")
    return "\n".join(lines)


# --- the loopback cluster -----------------------------------------------------------------------


def _free_ports(n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def _processes_naming(marker: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(entry.name))
    return pids


class LoopbackCluster:
    """A head + worker nodes on 127.0.0.1, each a ``ray start --block`` process in its own session.

    ``nodes``: Ray node id -> label; ``gcs``: the address for ``--address``; ``dashboard``: the
    state API's address. Use as a context manager: leaving it stops every process it started."""

    def __init__(self, root: Path, head_cpus: int, gpu_nodes: int, gpus_per_node: int, gpu_node_cpus: int,
                 cpu_nodes: int, cpu_node_cpus: int, object_store_mb: int = 256, log=None):
        self.root = Path(root)
        self.log = log or (lambda msg: None)
        self.temp_dir = tempfile.mkdtemp(prefix="hahoi-ray-", dir="/tmp")  # short: Ray's socket paths must fit
        self.procs: list[subprocess.Popen] = []
        self.nodes: dict[str, str] = {}
        self.gpus = gpu_nodes * gpus_per_node
        self.specs = ([("gpu-node-%d" % (i + 1), gpu_node_cpus, gpus_per_node) for i in range(gpu_nodes)]
                      + [("cpu-node-%d" % (i + 1), cpu_node_cpus, 0) for i in range(cpu_nodes)])
        self.head_cpus, self.store = head_cpus, object_store_mb * 1024 * 1024
        self.ray = str(Path(sys.executable).parent / "ray")
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        self.env.pop("RAY_ADDRESS", None)

    def _start(self, label: str, args: list[str]) -> None:
        logf = open(self.root / f"ray-{label}.log", "wb")
        try:
            p = subprocess.Popen([self.ray, "start", *args, "--block"], env=self.env, stdout=logf, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        finally:
            logf.close()
        self.procs.append(p)

    def _wait_nodes(self, n: int, label: str, timeout: float = 180.0) -> None:
        from ray.util.state import list_nodes

        deadline = time.time() + timeout
        while True:
            if self.procs[-1].poll() is not None:
                raise RuntimeError(f"ray start of {label} exited with {self.procs[-1].returncode}: see {self.root}/ray-{label}.log")
            try:
                alive = [x for x in list_nodes(address=self.dashboard, limit=1000) if x.state == "ALIVE"]
            except Exception:  # the dashboard is not up yet
                alive = []
            if len(alive) >= n:
                new = [x for x in alive if x.node_id not in self.nodes]
                if len(new) != 1:
                    raise RuntimeError(f"expected one new node for {label}, found {len(new)}")
                self.nodes[new[0].node_id] = label
                self.log(f"node {label}: {new[0].node_id[:12]} at {new[0].node_ip}")
                return
            if time.time() > deadline:
                raise RuntimeError(f"{label} did not join within {timeout:.0f} s: see {self.root}/ray-{label}.log")
            time.sleep(1.0)

    def __enter__(self) -> LoopbackCluster:
        try:
            port, dash, *p = _free_ports(10)
            self.gcs, self.dashboard = f"127.0.0.1:{port}", f"http://127.0.0.1:{dash}"
            self._start("head", ["--head", f"--port={port}", "--node-ip-address=127.0.0.1", f"--num-cpus={self.head_cpus}",
                                 "--num-gpus=0", f"--object-store-memory={self.store}", "--include-dashboard=true",
                                 "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", f"--dashboard-agent-listen-port={p[0]}",
                                 f"--dashboard-agent-grpc-port={p[1]}", f"--runtime-env-agent-port={p[2]}",
                                 f"--metrics-export-port={p[3]}", f"--ray-client-server-port={p[4]}",
                                 f"--node-manager-port={p[5]}", f"--object-manager-port={p[6]}", f"--temp-dir={self.temp_dir}"])
            self._wait_nodes(1, "head")
            for label, cpus, gpus in self.specs:
                p = _free_ports(6)
                self._start(label, [f"--address={self.gcs}", "--node-ip-address=127.0.0.1", f"--num-cpus={cpus}", f"--num-gpus={gpus}",
                                    f"--object-store-memory={self.store}", f"--node-manager-port={p[0]}",
                                    f"--object-manager-port={p[1]}", f"--dashboard-agent-grpc-port={p[2]}",
                                    f"--dashboard-agent-listen-port={p[3]}", f"--metrics-export-port={p[4]}",
                                    f"--runtime-env-agent-port={p[5]}"])
                self._wait_nodes(len(self.nodes) + 1, label)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> int:
        """Stop what this cluster started: SIGTERM to each ``ray start`` process group (workers
        first), SIGKILL after 20 s, then SIGKILL to any process left naming the temp dir. Returns
        how many such processes were left for the last step. The temp dir is removed."""
        for p in reversed(self.procs):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.time() + 20
        for p in reversed(self.procs):
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.1, deadline - time.time()))
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
        left = _processes_naming(self.temp_dir)
        for pid in left:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        self.procs = []
        if left:
            time.sleep(1.0)
        import shutil

        shutil.rmtree(self.temp_dir, ignore_errors=True)  # Ray's session files; the start logs stay in root
        return len(left)

    def tables(self) -> list[dict]:
        """Ray's task table (name, node, resources, state) from the state API."""
        from ray.util.state import list_tasks

        rows = list_tasks(address=self.dashboard, detail=True, limit=10_000, raise_on_missing_output=False)
        return [{"name": t.name, "node_id": t.node_id, "required_resources": t.required_resources, "state": t.state} for t in rows]


# --- the benchmark ------------------------------------------------------------------------------


def render(corpus: Path, sequences: int, frames: int, size: str, seed: int, log) -> float:
    """Render the corpus (``runner.demo.demo_specs``: lift / carry / push / sit, box / cylinder /
    chair, static camera) unless ``corpus`` holds it already; returns the seconds it took."""
    from hahoi_batch.runner.demo import demo_specs
    from hahoi_batch.synth.video import GROUND_TRUTH_DIR, render_corpus

    done = corpus / "scale-corpus.json"
    want = {"sequences": sequences, "frames": frames, "size": size, "seed": seed}
    if done.is_file() and (corpus / GROUND_TRUTH_DIR / "dataset.json").is_file():
        if json.loads(done.read_text()) != want:
            raise SystemExit(f"{corpus} holds another corpus ({done.read_text().strip()}); use another --corpus")
        return 0.0
    from hahoi_batch import atomic

    t0 = time.perf_counter()
    w, h = (int(v) for v in size.split("x"))
    render_corpus(corpus, demo_specs(sequences, frames, 30.0, seed), (w, h), "static", seed, device="cpu", log=log)
    atomic.write_text(done, json.dumps(want) + "\n")
    return time.perf_counter() - t0


def bench_scale(args) -> dict:
    import shutil

    import yaml

    from hahoi_batch import atomic

    if args.full:
        args.sequences, args.frames, args.size, args.shard_size = 64, 300, "640x480", 64
    log = (lambda msg: print(msg, file=sys.stderr, flush=True))
    tmp = Path(args.out or tempfile.mkdtemp(prefix="hahoi-bench-scale-"))
    tmp.mkdir(parents=True, exist_ok=True)
    corpus = Path(args.corpus) if args.corpus else tmp / "corpus"
    render_s = render(corpus, args.sequences, args.frames, args.size, args.seed, log)
    run = tmp / "run"
    if run.exists():  # a fresh dataset and work dir each time: nothing from the store
        shutil.rmtree(run)
    run.mkdir()
    import torch

    fake = not torch.cuda.is_available()
    job = scale_job(corpus, run, shard_size=args.shard_size, physics_batch=args.physics_batch, fake_gpus=fake, threads=args.threads)
    job_path = run / "job.yaml"
    atomic.write_text(job_path, yaml.safe_dump(job))

    def on_term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    cluster = LoopbackCluster(run, args.head_cpus, args.gpu_nodes, args.gpus_per_node, args.gpu_node_cpus,
                              args.cpu_nodes, args.cpu_node_cpus, log=log)
    with cluster:
        cmd = [sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path), "--address", cluster.gcs]
        log("$ " + " ".join(cmd))
        t0 = time.perf_counter()
        with open(run / "convert.log", "wb") as out:
            proc = subprocess.run(cmd, env=cluster.env, stdout=out, stderr=subprocess.STDOUT, timeout=args.timeout)
        process_s = time.perf_counter() - t0
        try:
            tasks = cluster.tables()
        except Exception as e:  # the state API is a nicety: the records carry each stage's node
            log(f"warning: Ray's task table could not be read: {e}")
            tasks = []
        nodes = dict(cluster.nodes)
    left = cluster.stop()
    report_path = Path(job["output"]) / "job_report.json"
    if not report_path.is_file():
        raise SystemExit(f"convert exited {proc.returncode} without a job report: {(run / 'convert.log').read_text()[-3000:]}")
    report = json.loads(report_path.read_text())
    records = [json.loads(p.read_text()) for p in sorted((Path(job["work_dir"]) / "results").glob("*.json"))]
    # what the figures come from, kept beside the run (JSON) so they can be summarized again
    atomic.write_text(run / "scale-inputs.json", json.dumps({"report": report, "records": records, "nodes": nodes, "tasks": tasks,
                                                             "resources": stage_resources(job), "gpus": cluster.gpus}, default=str) + "\n")
    s = summarize(report, records, nodes, tasks, stage_resources(job), cluster.gpus)
    result = {"bench": "scale", "corpus": {"sequences": args.sequences, "frames": args.frames, "size": args.size, "seed": args.seed,
                                           "render_s": round(render_s, 1), "path": str(corpus)},
              "cluster": {"head_cpus": args.head_cpus, "gpu_nodes": args.gpu_nodes, "gpus_per_node": args.gpus_per_node,
                          "gpu_node_cpus": args.gpu_node_cpus, "cpu_nodes": args.cpu_nodes, "cpu_node_cpus": args.cpu_node_cpus,
                          "fake_gpus": fake, "nodes": {v: k for k, v in nodes.items()}, "processes_left_at_stop": left},
              "convert_returncode": proc.returncode, "process_wall_s": round(process_s, 1), **s, "out": str(tmp)}
    if args.table:
        print(table(s), file=sys.stderr)
    if not args.out and not args.corpus and proc.returncode == 0:
        shutil.rmtree(tmp, ignore_errors=True)
        result["out"] = None
    return result


def add_parser(sub) -> None:
    sc = sub.add_parser("scale", help="a rendered corpus through `convert --address` on a local multi-node Ray cluster on loopback: "
                        "sequences/hour, time per stage group, placement")
    sc.add_argument("--sequences", type=int, default=4)
    sc.add_argument("--frames", type=int, default=60)
    sc.add_argument("--size", default="320x240", help="rendered video WIDTHxHEIGHT")
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--full", action="store_true", help="the issue's corpus: 64 sequences x 300 frames at 640x480, shard size 64")
    sc.add_argument("--shard-size", type=int, default=4)
    sc.add_argument("--physics-batch", type=int, default=1, help="stages.physics.batch_size")
    sc.add_argument("--threads", type=int, default=1, help="torch / rollout threads per task")
    sc.add_argument("--head-cpus", type=int, default=1)
    sc.add_argument("--gpu-nodes", type=int, default=1)
    sc.add_argument("--gpus-per-node", type=int, default=1, help="ray start --num-gpus (fake where no CUDA device is visible)")
    sc.add_argument("--gpu-node-cpus", type=int, default=2)
    sc.add_argument("--cpu-nodes", type=int, default=0)
    sc.add_argument("--cpu-node-cpus", type=int, default=1)
    sc.add_argument("--corpus", help="render the corpus here, or reuse the one rendered here before (same options)")
    sc.add_argument("--out", help="keep the job, its dataset and the Ray logs here (default: a temporary directory)")
    sc.add_argument("--timeout", type=float, default=7200, help="seconds the conversion may take")
    sc.add_argument("--table", action="store_true", help="print markdown tables of the time and the placement to stderr")
