"""GPU placement on a loopback Ray cluster: a head without GPUs and a worker node started with a
(fake) GPU. The human, object and physics tasks of a video land on the GPU node with the fractions
the job asks for; a task that asks for a GPU where no CUDA device is visible fails clearly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .helpers import make_job
from .test_convert import _kill_processes_naming

GPU_STAGES = {"human": 0.25, "object": 0.5, "physics": 1.0}


@pytest.fixture(scope="module")
def cluster():
    """(GCS address, dashboard address, head node id, GPU node id) of a head (1 CPU, no GPU; with the
    dashboard for Ray's task table) + a worker (3 CPUs, 1 fake GPU)."""
    ray_bin = str(Path(sys.executable).parent / "ray")
    tmpdir = f"/tmp/hahoi-ray-gpu-{os.getpid()}"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    port = 6690 + os.getpid() % 100
    base = port + 150
    dash, agent = 8400 + os.getpid() % 100, 8900 + 4 * (os.getpid() % 25)
    subprocess.run([ray_bin, "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=1", "--num-gpus=0",
                    "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}",
                    f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={agent + 1}",
                    f"--runtime-env-agent-port={agent + 2}", f"--metrics-export-port={agent + 3}",
                    f"--temp-dir={tmpdir}"], check=True, env=env, capture_output=True, timeout=120)
    worker = subprocess.Popen(
        [ray_bin, "start", f"--address=127.0.0.1:{port}", "--num-cpus=3", "--num-gpus=1", "--node-ip-address=127.0.0.1",
         f"--node-manager-port={base}", f"--object-manager-port={base + 1}", f"--dashboard-agent-grpc-port={base + 2}",
         f"--dashboard-agent-listen-port={base + 3}", f"--metrics-export-port={base + 4}", f"--runtime-env-agent-port={base + 5}",
         "--block"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        import ray

        if ray.is_initialized():  # an earlier in-process conversion left its embedded instance up
            ray.shutdown()
        ray.init(address=f"127.0.0.1:{port}")
        deadline = time.time() + 120
        while len([n for n in ray.nodes() if n["Alive"]]) < 2 and time.time() < deadline:
            assert worker.poll() is None, f"worker node exited with {worker.returncode}"
            time.sleep(0.5)
        nodes = [n for n in ray.nodes() if n["Alive"]]
        gpu_node = next(n["NodeID"] for n in nodes if n["Resources"].get("GPU"))
        head_node = next(n["NodeID"] for n in nodes if not n["Resources"].get("GPU"))
        ray.shutdown()
        yield f"127.0.0.1:{port}", f"http://127.0.0.1:{dash}", head_node, gpu_node
    finally:
        _kill_processes_naming(tmpdir)
        try:
            os.killpg(worker.pid, 9)
        except ProcessLookupError:
            pass


@pytest.fixture(scope="module")
def video_corpus(tmp_path_factory):
    from hahoi_batch.synth import video

    out = tmp_path_factory.mktemp("gpu-corpus") / "corpus"
    video.render_corpus(out, [{"seed": 0, "motion": "lift", "object": "box", "frames": 12}], size=(160, 120), device="cpu")
    return out


def _convert(tmp_path, corpus, address, fake_gpus: bool):
    stages = {s: {"resources": {"num_cpus": 1, "num_gpus": g}} for s, g in GPU_STAGES.items()}
    stages["physics"].update({"enabled": True, "controller": "mpc", "mpc": {"threads": 1}})
    job_path, job = make_job(tmp_path, corpus, include=["*.mp4"], stages=stages, previews={"enabled": False},
                             testing={"fake_gpus": fake_gpus}, retries={"max_attempts": 1, "backoff_s": 0.0})
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path), "--address", address, "--no-validate"],
                       capture_output=True, text=True, timeout=900, env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    results = list((Path(job.output) / ".work" / "results").glob("*.json"))
    assert len(results) == 1, r.stdout + r.stderr
    return r, json.loads(results[0].read_text())


@pytest.mark.long
@pytest.mark.cluster
def test_gpu_stages_run_on_the_gpu_node_with_their_fractions(cluster, video_corpus, tmp_path):
    address, dashboard, head_node, gpu_node = cluster
    r, rec = _convert(tmp_path, video_corpus, address, fake_gpus=True)
    assert rec["status"] == "ok", (rec.get("error"), r.stderr[-2000:])
    for name in GPU_STAGES:
        run = rec["stages"][name]
        assert run["node"] == gpu_node and run["gpus"] == ["0"], (name, run)
    # the fractions asked for, as Ray scheduled them (its task table)
    from ray.util.state import list_tasks

    wanted = {}
    for t in list_tasks(address=dashboard, detail=True, limit=10_000, raise_on_missing_output=False):
        gpu = (t.required_resources or {}).get("GPU")
        if gpu:
            wanted.setdefault(t.node_id, set()).add(gpu)
    assert wanted == {gpu_node: set(GPU_STAGES.values())}, wanted


@pytest.mark.cluster
def test_a_gpu_task_without_a_cuda_device_fails_clearly(cluster, video_corpus, tmp_path):
    address = cluster[0]
    r, rec = _convert(tmp_path, video_corpus, address, fake_gpus=False)
    assert rec["status"] == "failed" and rec["error"]["stage"] == "human" and rec["error"]["permanent"], rec["error"]
    assert "asked for 0.25 GPU" in rec["error"]["message"] and "no visible CUDA device" in rec["error"]["message"]
