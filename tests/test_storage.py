"""Datasets on an object store: a real S3 API server (moto in server mode) on loopback.

Writer, reader, validator, inspect, exporters and the Ray driver on ``s3://`` URIs, and a shard
whose upload is killed halfway staying invisible.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

from hahoi_batch import layout  # noqa: E402
from hahoi_batch.dataset import open_dataset  # noqa: E402
from hahoi_batch.export.shard import DatasetWriter  # noqa: E402
from hahoi_batch.storage import Root, is_uri  # noqa: E402
from hahoi_batch.validate import validate  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def s3_env():
    """A moto S3 server on 127.0.0.1 and the environment that points boto at it."""
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": f"http://{host}:{port}"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    import fsspec

    fsspec.filesystem("s3").mkdir("hahoi")
    yield env
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    server.stop()


def _bucket_path(name: str) -> str:
    return f"s3://hahoi/{name}"


def _write(root, anny, seqs, shard_size=2):
    writer = DatasetWriter.create(root, anny, shard_size=shard_size)
    for index in range(0, len(seqs), shard_size):
        with writer.shard(index // shard_size) as shard:
            for seq in seqs[index:index + shard_size]:
                shard.add(seq)
    return writer.finalize()


def test_root_on_s3(s3_env):
    root = Root("s3://hahoi/unit/")
    assert root.remote and root.uri == "s3://hahoi/unit" and is_uri(root.uri) and not is_uri("/tmp/x")
    root.write_text("a/b.txt", "hi")
    root.write_bytes("a/c/d.bin", b"\x00\x01")
    assert root.read_text("a/b.txt") == "hi" and root.is_file("a/b.txt") and root.is_dir("a")
    assert root.listdir("a") == ["b.txt", "c"] and root.listdir("a", dirs_only=True) == ["c"]
    assert root.files("a") == ["b.txt", "c/d.bin"] and root.listdir("nothing") == []
    with root.local_dir("a") as d:
        assert (d / "c" / "d.bin").read_bytes() == b"\x00\x01"
    assert not d.exists()  # the download is removed afterwards
    root.remove_tree("a")
    assert root.files("a") == [] and not root.exists("a/b.txt")


def test_write_read_validate_export_on_s3(s3_env, anny, synth_sequences, tmp_path):
    """The same sequences written locally and to S3 give byte-identical shards; the reader, the
    validator, inspect and the exporters work on the URI."""
    local, remote = tmp_path / "local", _bucket_path("ds")
    info_local = _write(local, anny, synth_sequences)
    info_remote = _write(remote, anny, synth_sequences)
    assert info_remote.shards == info_local.shards  # manifest hashes: identical bytes
    root = Root(remote)
    assert root.read_bytes("dataset.json") == (local / "dataset.json").read_bytes()
    for name, _ in layout.complete_shards(local):
        for rel in Root(local).files(f"shards/{name}"):
            assert root.read_bytes(f"shards/{name}/{rel}") == (local / "shards" / name / rel).read_bytes(), rel
    assert not any(n.startswith(layout.STAGING_PREFIX) for n in root.listdir("shards"))

    report = validate(remote)
    assert report.ok, report.lines()
    assert report.checked["shards"] == 2 and report.checked["sequences"] == 3
    one = validate(f"{remote}/shards/shard-00000")
    assert one.ok and one.checked["shards"] == 1

    ds, ref = open_dataset(remote), open_dataset(local)
    assert ds.sequence_ids == ref.sequence_ids
    sid = ds.sequence_ids[0]
    a, b = ds.load(sid), ref.load(sid)
    assert np.array_equal(a["joint_rot"], b["joint_rot"]) and np.array_equal(a["object_pos"], b["object_pos"])
    assert sum(len(x["frame_index"]) for x in ds.iter_frames(batch_size=7)) == info_local.counts.frames
    seq = ds.load_sequence(sid)
    assert np.array_equal(seq.mesh.vertices, ref.mesh(sid).vertices)

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "inspect", remote], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "sequences: 3" in r.stdout, r.stdout + r.stderr
    out = tmp_path / "exported"
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "export", remote, "--format", "protomotions", "--out", str(out),
                        "--kind", "kinematic", "--include-failed"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(list(out.iterdir())) == 3
    r = subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "validate", remote], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "valid (2 shards, 3 sequences" in r.stdout, r.stdout + r.stderr

    # a corrupted object is found, named by its path in the dataset
    root.write_bytes("shards/shard-00001/meshes/" + ds.sequence_ids[2] + ".ply", b"ply\nbroken")
    bad = validate(remote)
    assert not bad.ok and any("shards/shard-00001/meshes/" in line and "sha256" in line for line in bad.lines())


_KILL_MID_UPLOAD = """
import os, sys
from hahoi_batch.bodies import load_body
from hahoi_batch.export.shard import DatasetWriter
from hahoi_batch.storage import Root
from hahoi_batch.synth.motion import SynthSpec, generate

uploaded = []
real_put = Root.put_file
def put_then_die(self, local, rel):
    real_put(self, local, rel)
    uploaded.append(rel)
    if len(uploaded) == int(sys.argv[2]):
        os.kill(os.getpid(), 9)  # SIGKILL halfway through the shard's upload
Root.put_file = put_then_die

body = load_body("anny")
seqs = [generate(SynthSpec.from_dict({"seed": i, "motion": "lift", "object": "box", "frames": 8}), body) for i in range(2)]
writer = DatasetWriter.open(sys.argv[1], body, shard_size=2)
with writer.shard(0) as shard:
    for seq in sorted(seqs, key=lambda s: s.sequence_id):
        shard.add(seq)
writer.finalize()
"""


def test_a_shard_killed_mid_upload_stays_invisible(s3_env, anny, tmp_path):
    remote = _bucket_path("killed")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-c", _KILL_MID_UPLOAD, remote, "3"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == -9, r.stderr
    root = Root(remote)
    left = root.files("shards/shard-00000")
    assert len(left) == 3 and layout.MANIFEST_JSON not in left  # objects without their manifest
    ds = open_dataset(remote)
    assert ds.shards == [] and len(ds) == 0  # never read
    assert validate(remote).ok  # an upload in progress is not part of the dataset
    # the same writer run again (no kill) replaces the leftovers and publishes the shard
    r = subprocess.run([sys.executable, "-c", _KILL_MID_UPLOAD, remote, "1000"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ds = open_dataset(remote)
    assert ds.shards == ["shard-00000"] and len(ds) == 2
    assert validate(remote).ok


@pytest.mark.slow
@pytest.mark.long
def test_convert_to_s3_matches_a_local_run_and_resumes(s3_env, tmp_path):
    """``convert`` with ``output: s3://...`` through the embedded Ray: the same manifests as a
    local output, report.html and job_report.json in the bucket, and a re-run skips every shard."""
    from tests.runner.helpers import make_corpus, make_job

    corpus = make_corpus(tmp_path, n=3, frames=8)
    work = tmp_path / "work"
    remote = _bucket_path("job")
    job_path, _ = make_job(tmp_path, corpus, shard_size=2, output=remote, work_dir=str(work))
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def convert(*extra):
        return subprocess.run([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path), *extra],
                              capture_output=True, text=True, env=env, timeout=900)

    r = convert()
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"validated: {remote} is a valid hahoi dataset" in r.stdout
    root = Root(remote)
    report = json.loads(root.read_text("job_report.json"))
    assert report["counts"]["ok"] == 3 and report["output"] == remote and report["shards"]["written"] == 2
    assert root.is_file("report.html") and "hahoi-batch report" in root.read_text("report.html")
    assert not list((work / "scratch").iterdir())  # staged shards are cleaned up
    r2 = convert()
    assert r2.returncode == 0, r2.stderr
    assert json.loads(root.read_text("job_report.json"))["shards"]["skipped"] == 2
    r3 = convert("--output", str(tmp_path / "local"))  # same work dir: stages cached, shards written locally
    assert r3.returncode == 0, r3.stderr
    local = json.loads((tmp_path / "local" / "dataset.json").read_text())["shards"]
    assert json.loads(root.read_text("dataset.json"))["shards"] == local


def test_a_job_writing_to_an_object_store_needs_a_work_dir(tmp_path):
    from hahoi_batch.config import JobFileError, load_job

    (tmp_path / "c").mkdir()
    job = tmp_path / "job.yaml"
    job.write_text(f"corpus: {{inputs: [{tmp_path / 'c'}]}}\noutput: s3://bucket/ds\n")
    with pytest.raises(JobFileError, match="object store: set work_dir"):
        load_job(job)

