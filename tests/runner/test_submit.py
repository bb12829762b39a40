"""``hahoi-batch submit / status / logs / stop`` against a local Ray head with its job server."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hahoi_batch.cli import main
from hahoi_batch.validate import validate

from .helpers import make_corpus, make_job
from .test_convert import _kill_processes_naming


@pytest.fixture(scope="module")
def head():
    """A Ray head on loopback with the dashboard's job server; yields its http address."""
    bindir = str(Path(sys.executable).parent)
    tmpdir = f"/tmp/hahoi-ray-submit-{os.getpid()}"
    port = 6590 + os.getpid() % 100
    dash = 8300 + os.getpid() % 100
    # the cluster runs `hahoi-batch convert`: this environment's, first on its PATH
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PATH": f"{bindir}:{os.environ.get('PATH', '')}"}
    agent = 8500 + 4 * (os.getpid() % 100)  # its own agent ports: another Ray on this host may hold the defaults
    subprocess.run([f"{bindir}/ray", "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2",
                    "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}",
                    f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={agent + 1}",
                    f"--runtime-env-agent-port={agent + 2}", f"--metrics-export-port={agent + 3}",
                    f"--temp-dir={tmpdir}", "--disable-usage-stats"], check=True, env=env, capture_output=True, timeout=180)
    try:
        yield f"http://127.0.0.1:{dash}"
    finally:
        _kill_processes_naming(tmpdir)


def _status(address, sid, capsys) -> dict:
    capsys.readouterr()
    assert main(["status", sid, "--address", address, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _wait(address, sid, capsys, want, timeout=300) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        st = _status(address, sid, capsys)
        if st["status"] in ("SUCCEEDED", "FAILED", "STOPPED"):
            assert st["status"] == want, st
            return st
        time.sleep(1)
    pytest.fail(f"job {sid} did not end within {timeout} s")


@pytest.mark.long
@pytest.mark.cluster
def test_submit_status_logs_stop(head, tmp_path, capsys):
    corpus = make_corpus(tmp_path, n=2, frames=8)
    job_path, job = make_job(tmp_path, corpus, previews={"enabled": False})

    # a bad job file is refused here, before anything reaches the cluster
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ncorpus: {inputs: []}\n")
    assert main(["submit", str(bad), "--address", head]) == 2
    assert "bad.yaml" in capsys.readouterr().err

    assert main(["submit", str(job_path), "--address", head]) == 0
    sid = capsys.readouterr().out.strip().splitlines()[-1]
    assert sid.startswith("raysubmit_")
    st = _wait(head, sid, capsys, "SUCCEEDED")
    assert st["job"] == "t" and st["end_time"] >= st["start_time"]
    assert main(["logs", sid, "--address", head]) == 0
    log = capsys.readouterr().out
    assert "job t finished" in log and "validated:" in log
    assert validate(job.output).ok and json.loads((Path(job.output) / "job_report.json").read_text())["counts"]["ok"] == 2

    # a long job, stopped while it runs
    long_root = tmp_path / "long"
    long_root.mkdir()
    job2_path, job2 = make_job(long_root, make_corpus(long_root, n=40, frames=60), previews={"enabled": False})
    assert main(["submit", str(job2_path), "--address", head]) == 0
    sid2 = capsys.readouterr().out.strip().splitlines()[-1]
    deadline = time.time() + 120
    while _status(head, sid2, capsys)["status"] != "RUNNING" and time.time() < deadline:
        time.sleep(0.5)
    assert main(["stop", sid2, "--address", head]) == 0
    assert "stop requested" in capsys.readouterr().out
    _wait(head, sid2, capsys, "STOPPED", timeout=120)

    assert main(["status", "raysubmit_nosuchjob", "--address", head]) == 1
    assert "raysubmit_nosuchjob" in capsys.readouterr().err


def test_no_job_server_is_a_clear_error(tmp_path, capsys):
    corpus = make_corpus(tmp_path, n=1, frames=4)
    job_path, _ = make_job(tmp_path, corpus)
    assert main(["submit", str(job_path), "--address", "http://127.0.0.1:9"]) == 1
    assert "no Ray job server at http://127.0.0.1:9" in capsys.readouterr().err
