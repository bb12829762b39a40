"""Content-addressed store of stage outputs (the job's work dir).

``<work>/<stage>/<key[:2]>/<key>.npz`` where key = sha256 of the stage's inputs (upstream keys or
content hashes), its parameters and the code version. A finished stage is never recomputed for
the same key; a crash loses only the stage in flight (outputs are written atomically).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from hahoi_batch import __version__, atomic, npz


def stage_key(stage: str, *parts: str) -> str:
    """Key of a stage output from its inputs' identities and its parameters."""
    h = hashlib.sha256()
    for p in (stage, __version__, *parts):
        h.update(p.encode())
        h.update(b"\0")
    return h.hexdigest()


class Store:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, stage: str, key: str) -> Path:
        return self.root / stage / key[:2] / f"{key}.npz"

    def has(self, stage: str, key: str) -> bool:
        return self.path(stage, key).is_file()

    def get(self, stage: str, key: str, cls):
        return npz.load(self.path(stage, key), cls)

    def put(self, stage: str, key: str, obj) -> None:
        npz.save(self.path(stage, key), obj)

    # -- per-sequence result records (small JSON), so a resumed job reports earlier outcomes --

    def result_path(self, sequence_id: str) -> Path:
        return self.root / "results" / f"{sequence_id}.json"

    def put_result(self, sequence_id: str, record: dict) -> None:
        atomic.write_text(self.result_path(sequence_id), json.dumps(record, sort_keys=True))

    def get_result(self, sequence_id: str) -> dict | None:
        try:
            return json.loads(self.result_path(sequence_id).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
