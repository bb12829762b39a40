"""Submitting a job to a running Ray cluster through Ray's job submission API (the dashboard's HTTP
address, ``http://HEAD:8265``).

The job file is validated here first, so a malformed job never reaches the cluster. It is then
resolved (every default written out, paths made absolute) into ``job.yaml`` of the runtime
environment's working directory. The cluster runs ``hahoi-batch convert job.yaml --address auto``
on its head node, so ``hahoi-batch`` must be installed in the cluster's environment, and the
corpus and output paths must be valid there (shared storage or URIs).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

ENTRYPOINT = "hahoi-batch convert job.yaml --address auto"
TERMINAL = ("SUCCEEDED", "FAILED", "STOPPED")
AGENT_WAIT_S = 60.0
"""How long ``submit`` retries while the head's job agent is not up yet [s]."""


def _client(address: str | None):
    from ray.job_submission import JobSubmissionClient

    try:
        return JobSubmissionClient(address)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise ConnectionError(f"no Ray job server at {address or '$RAY_ADDRESS'}: {e}") from None


def submit(job_file: str | Path, address: str | None, overrides: dict | None = None) -> str:
    """Validate ``job_file`` (with ``overrides``, as ``convert`` takes them) and submit it; returns
    the submission id. Raises ``config.JobFileError`` for a bad job, ConnectionError without a server."""
    from hahoi_batch.config import dump_job, load_job

    job = load_job(job_file, overrides or {})
    client = _client(address)
    with tempfile.TemporaryDirectory(prefix="hahoi-submit-") as d:
        (Path(d) / "job.yaml").write_text(dump_job(job))
        deadline = time.monotonic() + AGENT_WAIT_S
        while True:
            try:
                return client.submit_job(
                    entrypoint=ENTRYPOINT,
                    runtime_env={"working_dir": d},
                    metadata={"hahoi_job": job.name, "job_file": str(Path(job_file).resolve())},
                )
            except RuntimeError as e:  # a head that has just started has no job agent yet
                if "No available agent" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(1.0)


def status(submission_id: str, address: str | None) -> dict:
    """{id, status, message, job, start_time, end_time} of a submitted job (times in seconds since
    the epoch, None while unknown)."""
    info = _client(address).get_job_info(submission_id)
    ms = lambda t: t / 1000 if t else None  # noqa: E731 - Ray reports milliseconds
    return {"id": submission_id, "status": str(info.status.value if hasattr(info.status, "value") else info.status),
            "message": info.message, "job": (info.metadata or {}).get("hahoi_job"),
            "start_time": ms(info.start_time), "end_time": ms(info.end_time)}


def logs(submission_id: str, address: str | None) -> str:
    """The job's output so far (its driver's stdout and stderr)."""
    return _client(address).get_job_logs(submission_id)


def stop(submission_id: str, address: str | None) -> bool:
    """Ask the cluster to stop the job; False when it had ended already."""
    return bool(_client(address).stop_job(submission_id))


def wait(submission_id: str, address: str | None, timeout_s: float = 3600.0, poll_s: float = 2.0) -> dict:
    """Poll until the job ends (or ``timeout_s`` passes: TimeoutError); returns its :func:`status`."""
    deadline = time.monotonic() + timeout_s
    while True:
        s = status(submission_id, address)
        if s["status"] in TERMINAL:
            return s
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {submission_id} still {s['status']} after {timeout_s:.0f} s")
        time.sleep(poll_s)
