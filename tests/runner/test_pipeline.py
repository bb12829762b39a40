"""The per-sequence steps, called in-process (what each Ray task runs)."""

from __future__ import annotations

import numpy as np
import pytest

from hahoi_batch.corpus import enumerate_corpus
from hahoi_batch.runner import pipeline
from hahoi_batch.runner.store import Store
from hahoi_batch.structures import Sequence

from .helpers import make_corpus, make_job


@pytest.fixture
def job_and_items(tmp_path):
    corpus = make_corpus(tmp_path, n=1, frames=8, bad=True)
    _, job = make_job(
        tmp_path,
        corpus,
        testing={"inject_failures": [{"stage": "synth", "sequence_id": "s000", "times": 2}]},
    )
    return job, {i.sequence_id: i for i in enumerate_corpus(job.corpus)}


def test_failures_have_clear_reasons(job_and_items):
    job, items = job_and_items
    expect = {
        "zero": ("ingest", "InputError", "empty file (0 bytes)"),
        "text": ("ingest", "InputError", "not a readable video file"),
        "corrupt": ("ingest", "InputError", "not a readable video file"),
        "nomesh": ("ingest", "InputError", "object.template 'missing.obj': no such file"),
        "badside": ("ingest", "InputError", "malformed sidecar: not valid JSON"),
        "badspec": ("ingest", "InputError", "malformed synthetic spec"),
    }
    for sid, (stage, cls, msg) in expect.items():
        rec = pipeline.run_sequence(items[sid], job)
        assert rec.status == "failed", sid
        e = rec.error
        assert (e.stage, e.error) == (stage, cls), (sid, e)
        assert msg in e.message, (sid, e.message)
        assert e.permanent and e.attempts == 1


def test_transient_failure_is_retried_then_cached(job_and_items):
    job, items = job_and_items
    rec = pipeline.run_sequence(items["s000"], job)
    assert rec.status == "ok", rec.error
    assert rec.stages["synth"].attempts == 3  # two injected failures, then success
    assert rec.frames == 8 and rec.final == "synth"
    again = pipeline.run_sequence(items["s000"], job)
    assert again.stages["ingest"].cached and again.stages["synth"].cached
    assert again.keys == rec.keys
    assert Store(job.work_path).has("synth", rec.keys["synth"])


def test_retries_exhausted(tmp_path):
    corpus = make_corpus(tmp_path, n=1, frames=8)
    _, job = make_job(
        tmp_path,
        corpus,
        retries={"max_attempts": 2, "backoff_s": 0.0},
        testing={"inject_failures": [{"stage": "synth", "sequence_id": "s000", "times": 5}]},
    )
    rec = pipeline.run_sequence(enumerate_corpus(job.corpus)[0], job)
    assert rec.status == "failed"
    assert rec.error.error == "RuntimeError" and rec.error.attempts == 2 and not rec.error.permanent
    assert "injected failure 2/5" in rec.error.traceback


@pytest.mark.slow
def test_video_runs_human_and_object_stages_into_a_kinematic_sequence(tmp_path, monkeypatch):
    """A real video (linked, with a sidecar prompting the dumbbell's box on frame 0) goes through
    ingest, the human stage and the object stage (each stored and cached on a re-run, QC in the
    record) into tau0, and the contact stage into tau*, the kinematic sequence of the dataset, with
    tau0 kept as its coarse trajectory."""
    import json

    from tests.perception import SAMPLES, models_dir, sample

    sample("dumbbell_squat.mp4")
    monkeypatch.setenv("HAHOI_MODELS", str(models_dir(tmp_path)))
    corpus = tmp_path / "videos"
    corpus.mkdir()
    (corpus / "dumbbell_squat.mp4").symlink_to(SAMPLES / "dumbbell_squat.mp4")
    sidecar = {"object": {"category": "cylinder"}, "prompt": {"frame": 0, "box": [304, 170, 376, 320]}}
    (corpus / "dumbbell_squat.mp4.json").write_text(json.dumps(sidecar))
    _, job = make_job(tmp_path, corpus, include=["dumbbell_squat.mp4"])
    [item] = enumerate_corpus(job.corpus)
    rec = pipeline.run_sequence(item, job)
    assert rec.status == "ok", rec.error
    assert rec.stages["human"].attempts == 1 and not rec.stages["human"].cached
    assert rec.qc["human"]["reproj_median_frac"] < 0.02 and rec.frames == 111
    assert rec.final == "contact" and rec.qc["object"]["visible_share"] > 0.9
    assert rec.qc["object"]["mean_health"] > 0.6 and rec.qc["object"]["mesh_source"] == "primitive"
    assert rec.qc["object"]["below_floor_max_m"] <= 0.02
    seq = Store(job.work_path).get("kinematic", rec.keys["kinematic"], Sequence)
    traj = seq.trajectories["kinematic"]
    assert traj.num_frames == 111 and traj.object.pos.shape == (111, 3) and np.isfinite(traj.object.pos).all()
    assert seq.mesh.vertices.shape[1] == 3 and 0 <= seq.qc["mean_health"] <= 1
    refined = Store(job.work_path).get("contact", rec.keys["contact"], Sequence)
    assert set(refined.trajectories) == {"kinematic", "coarse"}
    np.testing.assert_array_equal(refined.trajectories["coarse"].object.pos, traj.object.pos)
    assert refined.qc["coarse_penetration_cm"] == seq.qc["penetration_cm"] and refined.qc["penetration_cm"] is not None
    again = pipeline.run_sequence(item, job)
    assert again.stages["human"].cached and again.stages["object"].cached and again.stages["contact"].cached
    assert again.keys == rec.keys


def test_missing_models_fail_the_human_stage_at_once(tmp_path, monkeypatch):
    from tests.perception import SAMPLES, sample

    sample("table_lift.mp4")
    monkeypatch.setenv("HAHOI_MODELS", str(tmp_path / "no-models"))
    _, job = make_job(tmp_path, SAMPLES, include=["table_lift.mp4"])
    [item] = enumerate_corpus(job.corpus)
    rec = pipeline.run_sequence(item, job)
    e = rec.error
    assert (e.stage, e.error, e.attempts, e.permanent) == ("human", "SetupError", 1, True)
    assert "hahoi-batch models pull" in e.message
