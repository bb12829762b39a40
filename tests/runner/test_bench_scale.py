"""The scale-out benchmark's figures (``tools/bench_scale.py``): sequences per hour, stage time by
group, the reserved GPU share and placement, from a job report, records and Ray's tables. No
cluster is started here; ``python tools/bench.py scale`` runs one."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "bench_scale.py"


@pytest.fixture(scope="module")
def bench_scale():
    spec = importlib.util.spec_from_file_location("bench_scale", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(seconds, node, gpus=None, cached=False):
    return {"cached": cached, "seconds": seconds, "attempts": 1, "batch": None, "node": node, "gpus": gpus, "peak_rss_mb": 1.0}


def test_summary_groups_time_and_places_stages(bench_scale, tmp_path):
    job = bench_scale.scale_job(tmp_path / "corpus", tmp_path, shard_size=2, physics_batch=1, fake_gpus=True)
    resources = bench_scale.stage_resources(job)
    assert {k: resources[k]["num_gpus"] for k in bench_scale.GPU_FRACTIONS} == bench_scale.GPU_FRACTIONS
    assert resources["kinematic"] == {"num_cpus": 1.0, "num_gpus": 0.0}
    records = [{"sequence_id": f"s{i}", "stages": {
        "ingest": _run(1.0, "H"), "human": _run(10.0, "G", ["0"]), "object": _run(20.0, "G", ["0"]),
        "kinematic": _run(2.0, "H"), "contact": _run(8.0, "G", ["0"]), "physics": _run(40.0, "G", ["0"], cached=i == 1)}}
        for i in range(2)]
    report = {"wall_seconds": 100.0, "counts": {"ok": 2, "failed": 0}, "frames": 120, "frames_per_second": 1.2,
              "stages": {"ingest": {"seconds": 2.0}, "human": {"seconds": 20.0}, "object": {"seconds": 40.0},
                         "kinematic": {"seconds": 4.0}, "contact": {"seconds": 16.0}, "physics": {"seconds": 40.0}},
              "shards": {"seconds": 3.0}, "runner": {"parallelism": 3, "overhead_seconds_per_sequence": 1.5}, "failures": []}
    tasks = [{"name": "step", "node_id": "G", "required_resources": {"CPU": 1.0, "GPU": 0.25}, "state": "FINISHED"},
             {"name": "step", "node_id": "G", "required_resources": {"CPU": 1.0, "GPU": 0.25}, "state": "FINISHED"},
             {"name": "write_shard", "node_id": "H", "required_resources": {"CPU": 1.0}, "state": "FINISHED"}]
    s = bench_scale.summarize(report, records, {"H": "head", "G": "gpu-node-1"}, tasks, resources, gpus_total=1)
    assert s["sequences_per_hour"] == 72.0
    assert list(s["group_seconds"]) == ["decode", "perception", "kinematic", "contact", "physics", "writing"]
    assert s["group_seconds"]["perception"] == 60.0 and s["group_seconds"]["writing"] == 3.0
    # GPU-seconds held: 2 x (0.25 x 10 + 0.5 x 20 + 0.25 x 8) + 1 x 40 (the cached physics run held none)
    assert s["reserved_gpu_share"] == pytest.approx((2 * (2.5 + 10 + 2) + 40) / 100, abs=1e-3)
    assert s["placement"]["human"] == {"requested": {"num_cpus": 1.0, "num_gpus": 0.25}, "nodes": {"gpu-node-1": 2}, "gpu_ids": ["0"]}
    assert s["placement"]["physics"]["nodes"] == {"gpu-node-1": 1}
    assert s["placement"]["ingest"]["nodes"] == {"head": 2} and s["placement"]["ingest"]["gpu_ids"] == []
    assert list(s["placement"])[:2] == ["ingest", "human"]
    assert {(r["task"], r["resources"].get("GPU")): r["nodes"] for r in s["ray_tasks"]} == {
        ("step", 0.25): {"gpu-node-1": 2}, ("write_shard", None): {"head": 1}}
    text = bench_scale.table(s)
    assert "| sequences per hour | 72.0 |" in text and "| human | num_cpus 1, num_gpus 0.25 | gpu-node-1: 2 | 0 |" in text
