"""Fuzzed job files, sidecars, manifests and dataset.json (hypothesis): each gets a precise error
naming the file, never a traceback from deeper down."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hahoi_batch import layout
from hahoi_batch.config import JobFileError, load_job
from hahoi_batch.stages.ingest import read_sidecar
from hahoi_batch.video import InputError

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=20))
json_values = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                           st.dictionaries(st.text(max_size=12), kids, max_size=4)), max_leaves=12)

VALID_JOB = {"name": "fuzz", "corpus": {"inputs": ["corpus"]}, "output": "out", "shard_size": 4,
             "stages": {"physics": {"enabled": False}, "human": {"resources": {"num_cpus": 1}}},
             "ray": {"num_cpus": 2}, "previews": {"max_frames": 10}}


def _paths(doc, prefix=()):
    """Every (key path) of a nested dict."""
    for k, v in doc.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


def _mutate(doc: dict, path: tuple, value):
    out = json.loads(json.dumps(doc))
    d = out
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value
    return out


PATHS = list(_paths(VALID_JOB))


@SETTINGS
@given(st.one_of(json_values, st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_fuzzed_job_files(tmp_path, doc):
    path = tmp_path / "job.yaml"
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc), encoding="utf-8")
    try:
        load_job(path)
    except JobFileError as e:
        assert "job.yaml" in str(e)


@SETTINGS
@given(st.sampled_from(PATHS), json_values)
def test_mutated_job_files(tmp_path, key, value):
    path = tmp_path / "job.yaml"
    path.write_text(yaml.safe_dump(_mutate(VALID_JOB, key, value)), encoding="utf-8")
    try:
        load_job(path)
    except JobFileError as e:
        assert "job.yaml" in str(e) and str(e).strip()


SIDECAR = {"sequence_id": "clip-1", "intrinsics": {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0},
           "object": {"category": "box", "template": "box.obj", "mass": 2.0},
           "prompt": {"frame": 0, "box": [1, 2, 3, 4]}, "precomputed": {"masks": "masks/"}}


@SETTINGS
@given(st.one_of(json_values, st.sampled_from(list(_paths(SIDECAR))).flatmap(
    lambda k: json_values.map(lambda v: _mutate(SIDECAR, k, v)))))
def test_fuzzed_sidecars(tmp_path, doc):
    path = tmp_path / "clip.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    try:
        out = read_sidecar(path)
    except InputError as e:
        assert "clip.json" in str(e)
    else:
        assert isinstance(out, dict)


@SETTINGS
@given(st.binary(max_size=300))
def test_sidecar_bytes(tmp_path, data):
    path = tmp_path / "clip.json"
    path.write_bytes(data)
    try:
        read_sidecar(path)
    except InputError as e:
        assert "clip.json" in str(e)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, synth_sequences, anny):
    from hahoi_batch.export.shard import DatasetWriter, ShardWriter

    root = tmp_path_factory.mktemp("fuzzds") / "ds"
    DatasetWriter.open(root, anny, 4)
    w = ShardWriter(root, 0, anny)
    for s in synth_sequences[:1]:
        w.add(s)
    w.finalize()
    DatasetWriter.open(root, anny, 4).finalize()
    return root


def _copy(dataset: Path, tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    if root.exists():
        shutil.rmtree(root)
    shutil.copytree(dataset, root)
    return root


@SETTINGS
@given(st.data())
def test_fuzzed_manifests_and_dataset_json(tmp_path, dataset, data):
    from hahoi_batch.dataset import open_dataset
    from hahoi_batch.validate import validate

    root = _copy(dataset, tmp_path)
    target = data.draw(st.sampled_from(["manifest", "dataset"]))
    path = root / layout.DATASET_JSON if target == "dataset" else next((root / layout.SHARDS_DIR).iterdir()) / layout.MANIFEST_JSON
    doc = json.loads(path.read_text())
    if data.draw(st.booleans()):
        keys = list(_paths(doc))
        doc = _mutate(doc, data.draw(st.sampled_from(keys)), data.draw(json_values))
        path.write_text(json.dumps(doc))
    else:
        raw = path.read_bytes()
        cut = data.draw(st.integers(0, len(raw)))
        path.write_bytes(raw[:cut] + data.draw(st.binary(max_size=20)))
    report = validate(root)  # a report, never an exception
    assert report.ok or report.lines()
    try:
        ds = open_dataset(root)
    except (ValueError, FileNotFoundError) as e:
        assert "dataset.json" in str(e)
    else:
        assert len(ds) in (0, 1)  # a broken manifest hides its shard, never half of it
