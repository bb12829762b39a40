"""What a finished job made of a generated bad-input corpus (``synth.bad_inputs``): each case's
outcome from the job's report, its dataset and its per-sequence records."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from hahoi_batch.corpus import path_hash, make_id
from hahoi_batch.dataset import open_dataset
from hahoi_batch.runner.store import Store
from hahoi_batch.synth.bad_inputs import Case


@dataclass(frozen=True)
class Outcome:
    """What a conversion made of a case: ``status`` converted / failed / missing (never seen by
    the job); for a failure its ``stage``, ``error`` class and ``message``; ``peak_rss_mb``: the
    largest peak RSS [MiB] of a stage task of that sequence (None when unknown)."""

    case: Case
    sequence_id: str
    status: str
    stage: str = ""
    error: str = ""
    message: str = ""
    peak_rss_mb: float | None = None

    @property
    def as_expected(self) -> bool:
        if self.case.expect == "ok":
            return self.status == "converted"
        return self.status == "failed" and self.case.reason.lower() in self.message.lower()


def outcomes(cases: list[Case], output: str | Path, work_dir: str | Path) -> list[Outcome]:
    """Each case's outcome from a finished job's ``job_report.json``, its dataset and its
    per-sequence records in ``work_dir``. Ids are found as the job found them (``corpus.make_id``)."""
    report = json.loads((Path(output) / "job_report.json").read_text(encoding="utf-8"))
    failures = {f["sequence_id"]: f for f in report["failures"]}
    converted = set(open_dataset(output).sequence_ids)
    store = Store(work_dir)
    derived: dict[str, list[str]] = {}
    for c in cases:
        derived.setdefault(make_id(c.name), []).append(c.name)
    out = []
    for c in cases:
        sid = make_id(c.name)
        if len(derived[sid]) > 1:  # as corpus.enumerate_corpus disambiguates
            sid = f"{sid[:119]}-{path_hash(c.name)}"
        record = store.get_result(sid) or {}
        peaks = [run.get("peak_rss_mb") for run in record.get("stages", {}).values() if run.get("peak_rss_mb")]
        peak = max(peaks) if peaks else None
        if sid in converted:
            out.append(Outcome(c, sid, "converted", peak_rss_mb=peak))
        elif sid in failures:
            f = failures[sid]
            out.append(Outcome(c, sid, "failed", f["stage"], f["error"], f["message"], peak))
        else:
            out.append(Outcome(c, sid, "missing"))
    return out
