"""End-to-end conversions through the Ray driver: success, failures, resume after SIGKILL."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hahoi_batch.dataset import open_dataset
from hahoi_batch.validate import validate

from .helpers import make_corpus, make_job

REPO = Path(__file__).resolve().parents[2]


def _cli(*args, cwd=None, timeout=600, env=None):
    return subprocess.run(
        [sys.executable, "-m", "hahoi_batch.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _manifest_hashes(root: Path) -> dict:
    return {
        s["name"]: s["manifest_sha256"]
        for s in json.loads((root / "dataset.json").read_text())["shards"]
    }


@pytest.mark.long
def test_convert_with_faults_and_resume(tmp_path):
    corpus = make_corpus(tmp_path, n=5, frames=10, bad=True)
    job_path, job = make_job(
        tmp_path,
        corpus,
        shard_size=2,
        testing={"inject_failures": [{"stage": "synth", "sequence_id": "s001", "times": 1}]},
    )
    r = _cli("convert", str(job_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "validated:" in r.stdout and "\x1b" not in r.stderr  # plain log: no control characters
    report = json.loads((Path(job.output) / "job_report.json").read_text())
    assert report["counts"] == {"total": 11, "ok": 5, "failed": 6, "from_previous_run": 0}
    assert report["stages"]["synth"]["attempts"] == 6  # s001 failed once and was retried
    reasons = {f["sequence_id"]: f for f in report["failures"]}
    assert set(reasons) == {"zero", "text", "corrupt", "nomesh", "badside", "badspec"}
    assert (
        "empty file" in reasons["zero"]["message"]
        and "object.template 'missing.obj': no such file" in reasons["nomesh"]["message"]
    )
    assert validate(job.output).ok
    ds = open_dataset(job.output)
    assert ds.sequence_ids == [f"s{i:03d}" for i in range(5)]
    hashes = _manifest_hashes(Path(job.output))

    # a second run skips everything; the same job into a fresh output gives identical bytes
    r2 = _cli("convert", str(job_path))
    assert r2.returncode == 0, r2.stderr
    report2 = json.loads((Path(job.output) / "job_report.json").read_text())
    assert report2["counts"]["from_previous_run"] == 11 and report2["shards"]["written"] == 0
    r3 = _cli("convert", str(job_path), "--output", str(tmp_path / "again"))
    assert r3.returncode == 0, r3.stderr
    assert _manifest_hashes(tmp_path / "again") == hashes


@pytest.mark.long
def test_sigkill_mid_job_then_resume_is_identical(tmp_path):
    n, shards = 12, 6
    corpus = make_corpus(tmp_path, n=n, frames=30)
    job_path, job = make_job(tmp_path, corpus, shard_size=2)
    ref_out = tmp_path / "reference"
    r = _cli("convert", str(job_path), "--output", str(ref_out), "--no-validate")
    assert r.returncode == 0, r.stderr
    reference = _manifest_hashes(ref_out)
    assert len(reference) == shards

    out = Path(job.output)
    proc = subprocess.Popen(
        [sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path), "--no-validate"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline:  # kill once the first shard is complete, before the last
        done = [d for d in (out / "shards").glob("shard-*")] if (out / "shards").is_dir() else []
        if done:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert done, "the job never completed a shard"
    time.sleep(2.0)  # a shard write already under way in a Ray worker may still land
    stored = sum(1 for _ in (job.work_path / "synth").rglob("*.npz"))  # synth outputs that survived

    r = _cli("convert", str(job_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert _manifest_hashes(out) == reference
    report = json.loads((out / "job_report.json").read_text())
    assert report["counts"]["ok"] == n
    before = report["counts"]["from_previous_run"] // 2  # shards the killed run had completed
    assert 1 <= before < shards, "killed too late to test resume"
    # only the sequences of the incomplete shards ran again, and their finished stages were reused
    synth = report["stages"]["synth"]
    assert synth["executed"] + synth["cached"] == n - 2 * before
    assert report["shards"]["written"] == shards - before
    assert synth["cached"] >= stored - 2 * before  # none of the surviving outputs was recomputed



def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            kids.setdefault(ppid, []).append(int(entry.name))
    return kids


def _descendants(pid: int) -> list[int]:
    kids, out, todo = _children(), [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _cmdline(pid: int) -> str:
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")
    except OSError:
        return ""


@pytest.mark.slow
@pytest.mark.long
def test_ten_kills_of_driver_and_workers_then_resume_is_byte_identical(tmp_path):
    """SIGKILL at 10 points, chosen by progress with a fixed seed: five of a Ray worker (the job
    goes on: Ray re-runs the task) and five of the driver alone, its embedded Ray left up, each
    followed at once by a re-run on the same output. The final dataset is byte-identical to an
    uninterrupted run."""
    import random

    n = 24
    corpus = make_corpus(tmp_path, n=n, frames=60)
    job_path, job = make_job(tmp_path, corpus, shard_size=2, previews={"enabled": False})
    ref_out = tmp_path / "reference"
    r = _cli("convert", str(job_path), "--output", str(ref_out), "--no-validate")
    assert r.returncode == 0, r.stderr
    reference = _manifest_hashes(ref_out)

    out, work = Path(job.output), job.work_path
    rng = random.Random(7)
    kinds = ["worker", "driver"] * 5
    rng.shuffle(kinds)

    def progress() -> int:  # stage outputs stored + shards complete
        stored = sum(1 for _ in work.rglob("*.npz")) if work.is_dir() else 0
        return stored + (sum(1 for _ in (out / "shards").glob("shard-*")) if (out / "shards").is_dir() else 0)

    def start():
        return subprocess.Popen([sys.executable, "-m", "hahoi_batch.cli", "convert", str(job_path), "--no-validate"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    orphans: set[int] = set()
    proc, done = None, []
    try:
        for kind in kinds:
            if proc is None or proc.poll() is not None:
                proc = start()
            target, deadline = progress() + rng.randint(1, 2), time.time() + 120
            while progress() < target and proc.poll() is None and time.time() < deadline:
                time.sleep(0.02)
            if proc.poll() is not None:
                break  # finished before this kill point: the remaining points are not reached
            if kind == "driver":
                orphans.update(_descendants(proc.pid))  # its embedded Ray, still up
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
                done.append(kind)
            else:
                # task workers (ray::IDLE, ray::step...), not Ray's agents: those share the node's fate.
                # Between tasks (or while Ray starts) there may be none yet: wait for one
                workers, deadline = [], time.time() + 60
                while not workers and proc.poll() is None and time.time() < deadline:
                    workers = [p for p in _descendants(proc.pid)
                               if _cmdline(p).startswith("ray::") and not _cmdline(p).split()[0].endswith("Agent")]
                    time.sleep(0.02)
                if workers:
                    os.kill(rng.choice(workers), signal.SIGKILL)
                    done.append(kind)
        assert len(done) >= 8, f"only {len(done)} of 10 kill points were reached ({done})"
        assert done.count("driver") >= 4
        if proc.poll() is None:
            proc.wait(timeout=600)
        r = _cli("convert", str(job_path))  # the last re-run, to the end
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in orphans:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
    assert _manifest_hashes(out) == reference
    assert validate(out).ok
    assert open_dataset(out).sequence_ids == [f"s{i:03d}" for i in range(n)]
    assert not list((out / "shards").glob(".staging-*"))


@pytest.mark.long
@pytest.mark.slow
@pytest.mark.cluster
def test_cluster_survives_a_worker_node_dying(tmp_path):
    """Head + two worker nodes via `ray start` on loopback; one worker node is killed mid-job."""
    ray_bin = str(Path(sys.executable).parent / "ray")
    tmpdir = f"/tmp/hahoi-ray-{os.getpid()}"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    port = 6390 + os.getpid() % 100
    head = [
        "--head",
        f"--port={port}",
        "--node-ip-address=127.0.0.1",
        "--num-cpus=1",
        "--include-dashboard=false",
        f"--temp-dir={tmpdir}",
    ]
    subprocess.run([ray_bin, "start", *head], check=True, env=env, capture_output=True, timeout=120)
    workers = []
    try:
        import ray

        if ray.is_initialized():  # an earlier in-process conversion left its embedded instance up
            ray.shutdown()
        ray.init(address=f"127.0.0.1:{port}")
        # Worker nodes join one at a time, each on its own ports: two raylets starting together on
        # one host can race for the same local socket ("bind: Address already in use").
        for k in range(2):
            base = port + 100 + 20 * k
            workers.append(
                subprocess.Popen(
                    [
                        ray_bin,
                        "start",
                        f"--address=127.0.0.1:{port}",
                        "--num-cpus=1",
                        "--node-ip-address=127.0.0.1",
                        f"--node-manager-port={base}",
                        f"--object-manager-port={base + 1}",
                        f"--dashboard-agent-grpc-port={base + 2}",
                        f"--dashboard-agent-listen-port={base + 3}",
                        f"--metrics-export-port={base + 4}",
                        f"--runtime-env-agent-port={base + 5}",
                        "--block",
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
            deadline = time.time() + 120
            while len([n for n in ray.nodes() if n["Alive"]]) < 2 + k and time.time() < deadline:
                assert workers[-1].poll() is None, f"worker node {k} exited with {workers[-1].returncode}"
                time.sleep(0.5)
            assert len([n for n in ray.nodes() if n["Alive"]]) == 2 + k, f"worker node {k} did not join"
        ray.shutdown()

        corpus = make_corpus(tmp_path, n=12, frames=30)
        job_path, job = make_job(tmp_path, corpus, shard_size=3)
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hahoi_batch.cli",
                "convert",
                str(job_path),
                "--address",
                f"127.0.0.1:{port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        out = Path(job.output)
        deadline = time.time() + 300
        while time.time() < deadline and not (out / ".work" / "results").is_dir():
            time.sleep(0.1)
        time.sleep(1.0)
        os.killpg(workers[0].pid, signal.SIGKILL)  # a worker node dies mid-job
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, stdout + stderr
        ds = open_dataset(out)
        assert sorted(ds.sequence_ids) == [f"s{i:03d}" for i in range(12)]
        ids = [
            sid
            for b in ds.iter_frames(columns=["sequence_id", "frame_index"], kind="kinematic")
            for sid in b["sequence_id"]
        ]
        assert len(ids) == 12 * 30  # every sequence exactly once: no loss, no duplicate rows
        assert validate(out).ok
    finally:
        for w in workers:
            try:
                os.killpg(w.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        _kill_processes_naming(tmpdir)


def _kill_processes_naming(marker: str) -> None:
    """SIGKILL the processes whose command line contains ``marker`` (this test's Ray temp dir):
    its own cluster only, where ``ray stop`` would stop every Ray instance on the host."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")
        except OSError:
            continue
        if marker in cmd:
            try:
                os.kill(int(entry.name), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def test_physics_runs_in_batches_of_sequences(tmp_path):
    """physics.batch_size 2 over 3 sequences: one task projects two of them, one the third, and
    every sequence gets its physics trajectory."""
    from hahoi_batch.runner.store import Store

    corpus = make_corpus(tmp_path, n=3, frames=8)
    physics = {"controller": "mpc", "batch_size": 2, "resources": {"num_cpus": 1},
               "mpc": {"samples": 4, "horizon": 3, "threads": 1},
               "termination": {"max_body_error": 5.0, "max_object_error": 5.0, "min_root_height": 0.0}}
    job_path, job = make_job(tmp_path, corpus, shard_size=3, stages={"physics": physics})
    r = _cli("convert", str(job_path))
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads((Path(job.output) / "job_report.json").read_text())
    assert report["counts"]["ok"] == 3 and report["stages"]["physics"]["executed"] == 3
    store = Store(job.work_path)
    batches = sorted(store.get_result(f"s{i:03d}")["stages"]["physics"]["batch"] for i in range(3))
    assert batches == [1, 2, 2]
    ds = open_dataset(job.output)
    assert all(ds.info(s)["sim_ready"] and "physics" in ds.info(s)["kinds"] for s in ds.sequence_ids)


@pytest.mark.long
def test_a_shard_that_cannot_be_written_stays_invisible_and_resumes(tmp_path):
    """A disk that fills up mid-shard (ENOSPC after the shard's first sequence is staged): the other
    shards are written and listed, the failed one is not visible, the job says so and exits 1; the
    same command resumes and writes it, and the result is byte-identical to an uninterrupted run."""
    corpus = make_corpus(tmp_path, n=5, frames=8)
    job_path, job = make_job(tmp_path, corpus, shard_size=2, previews={"enabled": False},
                             testing={"fail_shard_writes": [1]})
    r = _cli("convert", str(job_path))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "shard-00001 (2 sequences) not written: OSError:" in r.stdout and "No space left on device" in r.stdout
    out = Path(job.output)
    report = json.loads((out / "job_report.json").read_text())
    assert [f["shard"] for f in report["shards"]["failed"]] == ["shard-00001"] and report["shards"]["written"] == 2
    assert sorted(p.name for p in (out / "shards").iterdir()) == ["shard-00000", "shard-00002"]  # nothing partial, no staging left
    assert validate(out).ok and open_dataset(out).sequence_ids == ["s000", "s001", "s004"]
    # space is back: the same job without the fault writes the missing shard from the stored stages
    job_path2, _ = make_job(tmp_path, corpus, shard_size=2, previews={"enabled": False})
    r2 = _cli("convert", str(job_path2))
    assert r2.returncode == 0, r2.stdout + r2.stderr
    report2 = json.loads((out / "job_report.json").read_text())
    assert report2["shards"]["written"] == 1 and report2["shards"]["skipped"] == 2 and not report2["shards"]["failed"]
    assert open_dataset(out).sequence_ids == [f"s{i:03d}" for i in range(5)]
    r3 = _cli("convert", str(job_path2), "--output", str(tmp_path / "clean"))
    assert r3.returncode == 0, r3.stderr
    assert _manifest_hashes(tmp_path / "clean") == _manifest_hashes(out)


@pytest.fixture
def small_tmpfs(tmp_path):
    """A tmpfs mount point (root only: skipped where mounting is not allowed); unmounted after."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode})")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


@pytest.mark.slow
@pytest.mark.long
def test_a_real_full_disk_leaves_no_partial_shard_and_resumes(tmp_path, small_tmpfs):
    """The output on a real tmpfs too small for the dataset: the shards that do not fit fail with
    ENOSPC, nothing partial is visible, what is visible validates; once the mount grows, the same
    command writes the rest, byte-identical to a run on an ordinary disk."""
    corpus = make_corpus(tmp_path, n=6, frames=8)
    job_path, job = make_job(tmp_path, corpus, shard_size=2, previews={"enabled": False}, work_dir=str(tmp_path / "work"))
    ref = tmp_path / "reference"
    r = _cli("convert", str(job_path), "--output", str(ref), "--no-validate")
    assert r.returncode == 0, r.stderr
    shard = max(_tree_bytes(d) for d in (ref / "shards").iterdir())
    # room for dataset.json, the reports and about one and a half shards: the second cannot stage
    size_kb = (_tree_bytes(ref) - sum(_tree_bytes(d) for d in (ref / "shards").iterdir()) + int(1.5 * shard)) // 1024 + 8
    subprocess.run(["mount", "-o", f"remount,size={size_kb}k", str(small_tmpfs)], check=True)
    out = small_tmpfs / "ds"
    r = _cli("convert", str(job_path), "--output", str(out))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "No space left on device" in r.stdout and "run the same command again to resume" in r.stdout
    visible = sorted(p.name for p in (out / "shards").iterdir())
    assert all(n.startswith("shard-") for n in visible) and len(visible) < 3  # no staging left, not all written
    assert validate(out).ok
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_tmpfs)], check=True)  # space is back
    r2 = _cli("convert", str(job_path), "--output", str(out))
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert _manifest_hashes(out) == _manifest_hashes(ref)
