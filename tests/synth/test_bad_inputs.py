"""The generated bad-input corpus, converted in one job: every case converts or fails as it should,
with a message naming the file, and the job itself never dies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from hahoi_batch.runner.outcomes import outcomes
from hahoi_batch.synth.bad_inputs import CASES_JSON, CORPUS_DIR, write_bad_inputs
from hahoi_batch.validate import validate

REPO = Path(__file__).resolve().parents[2]


def test_outcome_rules():
    from hahoi_batch.runner.outcomes import Outcome
    from hahoi_batch.synth.bad_inputs import Case

    ok, bad = Case("a.mp4", "container", "ok"), Case("b.mp4", "damage", "fail", "truncated")
    assert Outcome(ok, "a", "converted").as_expected and not Outcome(ok, "a", "failed", message="x").as_expected
    assert Outcome(bad, "b", "failed", "ingest", "InputError", "b.mp4: Truncated: frames end at 1 s").as_expected
    assert not Outcome(bad, "b", "failed", "ingest", "InputError", "b.mp4: no person").as_expected
    assert not Outcome(bad, "b", "converted").as_expected and not Outcome(bad, "b", "missing").as_expected


@pytest.mark.slow
@pytest.mark.long
def test_the_bad_input_corpus_converts_in_one_job(tmp_path):
    root = tmp_path / "bad"
    cases = write_bad_inputs(root)
    assert len(cases) >= 50 and len({c.name for c in cases}) == len(cases)
    assert set(Counter(c.group for c in cases)) == {"container", "size", "rate", "damage", "content", "length", "name", "sidecar"}
    assert write_bad_inputs(root) == cases  # read back, not rewritten
    assert json.loads((root / CASES_JSON).read_text())[0]["name"] == cases[0].name

    job = yaml.safe_load((REPO / "jobs" / "bad_inputs.yaml").read_text())
    job.update(corpus={"inputs": [str(root / CORPUS_DIR)]}, output=str(tmp_path / "out"), work_dir=str(tmp_path / "work"),
               ray={"num_cpus": 2, "object_store_mb": 256}, progress_interval_s=10.0)
    # contact refinement is not about inputs and takes half the time: off here (jobs/bad_inputs.yaml keeps it)
    job["stages"]["contact"] = {"enabled": False}
    job_path = tmp_path / "job.yaml"
    job_path.write_text(yaml.safe_dump(job, allow_unicode=True))
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path)], capture_output=True, text=True,
                       timeout=2400, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert validate(tmp_path / "out").ok

    results = outcomes(cases, tmp_path / "out", tmp_path / "work")
    wrong = [(o.case.name, o.case.expect, o.case.reason, o.status, o.message[:200]) for o in results if not o.as_expected]
    assert not wrong, "\n".join(map(str, wrong))
    for o in results:
        if o.status == "failed":  # names the input (or its sidecar) and says what is wrong
            assert o.case.name in o.message or Path(o.case.name).stem in o.message, (o.case.name, o.message)
    assert sum(o.status == "converted" for o in results) == sum(c.expect == "ok" for c in cases)
