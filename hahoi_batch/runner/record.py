"""The typed per-sequence record that travels between stage tasks (small: outputs stay in the store).

It names the input, the content key of every stage output made so far, which stage's output is
the dataset's sequence, per-stage timings and attempts, QC figures and, once a stage failed, why.
Stored as JSON in ``<work>/results/<sequence_id>.json`` when the sequence is done, so a resumed
job reports earlier outcomes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

OK, FAILED = "ok", "failed"


@dataclass
class StageRun:
    """One stage's run for one sequence: taken from the store (``cached``) or computed in
    ``attempts`` tries taking ``seconds``; ``batch``: sequences in its task (batched stages);
    ``node``: the Ray node that computed it and ``gpus``: the GPU ids Ray gave that task (None
    outside Ray); ``peak_rss_mb``: the peak resident memory [MiB] of the process while it computed
    the stage (Linux; None elsewhere or when cached)."""

    cached: bool = False
    seconds: float = 0.0
    attempts: int = 0
    batch: int | None = None
    node: str | None = None
    gpus: list[str] | None = None
    peak_rss_mb: float | None = None


@dataclass
class Failure:
    """Why a sequence failed: in ``stage``, exception class ``error`` with its first line;
    ``permanent``: an input or setup error, not retried; ``traceback`` of unexpected errors."""

    stage: str
    error: str
    message: str
    attempts: int
    permanent: bool
    traceback: str | None = None


@dataclass
class SequenceRecord:
    """One sequence on its way through the graph.

    kind: "video" or "synth"; sidecar: the sidecar's path; source_sha256 / sidecar_sha256: the
    input's bytes; local_path: a readable local copy of ``uri``; keys: stage -> key of its stored
    output; final: the stage whose output is the sequence so far (its key is ``keys[final]``);
    stages: stage -> ``StageRun``; qc: stage -> QC figures; frames: the sequence's frame count.
    """

    sequence_id: str
    uri: str
    kind: str
    sidecar: str | None = None
    source_sha256: str = ""
    sidecar_sha256: str = ""
    local_path: str | None = None
    keys: dict[str, str] = field(default_factory=dict)
    final: str | None = None
    stages: dict[str, StageRun] = field(default_factory=dict)
    qc: dict[str, dict] = field(default_factory=dict)
    error: Failure | None = None
    frames: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def status(self) -> str:
        return OK if self.ok else FAILED

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "status": self.status}

    @classmethod
    def from_json(cls, doc: dict) -> SequenceRecord:
        doc = {k: v for k, v in doc.items() if k in {f.name for f in dataclasses.fields(cls)}}
        doc["stages"] = {k: StageRun(**v) for k, v in doc.get("stages", {}).items()}
        if doc.get("error") is not None:
            doc["error"] = Failure(**doc["error"])
        return cls(**doc)
