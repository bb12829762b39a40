"""The stage graph: a stage added through its declaration alone runs in a job; the generic step's
rules for needs, skips and the typed record."""

from __future__ import annotations

import io
import json

import pytest

from hahoi_batch.corpus import enumerate_corpus
from hahoi_batch.dataset import open_dataset
from hahoi_batch.runner import driver, pipeline
from hahoi_batch.runner.record import SequenceRecord
from hahoi_batch.stages.base import SEQUENCE, Stage, StageInput, check_graph
from hahoi_batch.stages.graph import GRAPH
from hahoi_batch.structures import Sequence, replace

from .helpers import make_corpus, make_job

TOY_ERROR = 0.125


def _toy(inp: StageInput) -> Sequence:
    """A toy stage: the sequence so far with its tracking error set (a figure the dataset shows)."""
    seq = inp.load(SEQUENCE)
    return replace(seq, qc={**seq.qc, "tracking_error": TOY_ERROR})


TOY = Stage("toy", Sequence, _toy, needs=(SEQUENCE,), gives_sequence=True)
TOY_GRAPH = (*GRAPH[:-1], TOY, GRAPH[-1])  # before physics, the batching last stage


def test_a_toy_stage_runs_in_a_job_through_its_declaration_alone(tmp_path):
    corpus = make_corpus(tmp_path, n=3, frames=8)
    _, job = make_job(tmp_path, corpus)
    report = driver.convert(job, graph=TOY_GRAPH, stream=io.StringIO())
    assert report["counts"]["ok"] == 3 and report["stages"]["toy"]["executed"] == 3
    ds = open_dataset(job.output)
    assert len(ds) == 3
    assert ds.sequences["qc_tracking_error"].to_pylist() == [TOY_ERROR] * 3
    # the store keys the toy's output by its inputs: a second run takes it from the cache
    for item in enumerate_corpus(job.corpus):
        rec = pipeline.run_sequence(item, job, TOY_GRAPH)
        assert rec.ok and rec.final == "toy" and rec.stages["toy"].cached


def test_a_stage_whose_needed_stage_is_disabled_fails_the_sequence_permanently(tmp_path):
    corpus = make_corpus(tmp_path, n=1, frames=8)
    _, job = make_job(tmp_path, corpus, stages={"synth": {"enabled": False}, "physics": {"enabled": True}})
    rec = pipeline.run_sequence(enumerate_corpus(job.corpus)[0], job)
    assert not rec.ok and rec.error.permanent and rec.error.error == "UnsupportedInput"
    assert rec.error.stage == "physics" and "no stage of this job gives one for a synth input" in rec.error.message


def test_a_job_without_a_sequence_giving_stage_fails_each_input(tmp_path):
    corpus = make_corpus(tmp_path, n=1, frames=8)
    _, job = make_job(tmp_path, corpus, stages={"synth": {"enabled": False}, "physics": {"enabled": False}})
    rec = pipeline.run_sequence(enumerate_corpus(job.corpus)[0], job)
    assert not rec.ok and rec.error.error == "UnsupportedInput" and "synth input" in rec.error.message


def test_the_record_round_trips_through_json(tmp_path):
    corpus = make_corpus(tmp_path, n=1, frames=8)
    _, job = make_job(tmp_path, corpus)
    rec = pipeline.run_sequence(enumerate_corpus(job.corpus)[0], job)
    doc = json.loads(json.dumps(rec.to_json()))
    assert doc["status"] == "ok" and doc["stages"]["synth"]["attempts"] == 1
    back = SequenceRecord.from_json(doc)
    assert back == rec and back.qc == rec.qc and back.keys["synth"] == rec.keys["synth"]


def test_check_graph_refuses_bad_graphs():
    with pytest.raises(ValueError, match="does not come before"):
        check_graph((Stage("a", Sequence, _toy, needs=("b",)),))
    with pytest.raises(ValueError, match="only the last stage may batch"):
        check_graph((GRAPH[-1], TOY))
    with pytest.raises(ValueError, match="duplicate"):
        check_graph((GRAPH[0], GRAPH[0]))
    check_graph(TOY_GRAPH)
