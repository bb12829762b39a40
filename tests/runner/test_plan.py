"""Planning a job: enumeration, shard assignment, complete shards."""

from __future__ import annotations

import json

from hahoi_batch.config import Job
from hahoi_batch.runner.driver import plan


def test_plan_of_a_manifest_corpus(tmp_path):
    corpus = tmp_path / "corpus"
    lines = []
    for i in range(1000):
        rel = f"v{i // 100}/clip-{i:04d}.mp4"
        lines.append(rel)
        f = corpus / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.touch()
    (corpus / "v3" / "clip-0300.json").write_text(json.dumps({"sequence_id": "aaa-first"}))
    (corpus / "list.txt").write_text("\n".join(lines) + "\n")
    job = Job.model_validate({"name": "p", "corpus": {"inputs": [str(corpus / "list.txt")]},
                              "output": str(tmp_path / "out"), "shard_size": 64})
    p = plan(job)
    assert len(p.items) == 1000 and sorted(p.shards) == list(range(16)) and p.todo == list(range(16)) and not p.complete
    assert [len(p.shards[i]) for i in range(16)] == [64] * 15 + [40]
    assert p.items[0].sequence_id == "aaa-first" and p.shards[0][0] is p.items[0]  # a sidecar's id wins, ids sort
    ids = [it.sequence_id for it in p.items]
    assert ids == sorted(ids) and len(set(ids)) == 1000
