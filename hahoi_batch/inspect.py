"""``hahoi-batch inspect``: a readable summary of a dataset (counts, durations, QC figures)."""

from __future__ import annotations

from collections import Counter

import numpy as np


def _stats(values: list) -> str:
    vals = np.asarray([v for v in values if v is not None], dtype=np.float64)
    missing = len(values) - len(vals)
    if not len(vals):
        return f"all null ({missing})"
    q = np.percentile(vals, [0, 50, 90, 100])
    text = f"min {q[0]:.4g}  median {q[1]:.4g}  p90 {q[2]:.4g}  max {q[3]:.4g}"
    return text + (f"  ({missing} null)" if missing else "")


def _reason_kind(text: str) -> str:
    """A failure message without its per-sequence numbers, to group alike failures."""
    import re

    head = text.split(":", 1)
    if len(head) == 2 and head[0].startswith("the rollout failed at control frame"):
        # "mean body error 0.52 m > 0.5 m" -> "mean body error"
        return "the rollout failed: " + re.split(r"\s[-\d.]+", head[1].strip(), maxsplit=1)[0]
    # "the reference starts with the humanoid 9.2 cm inside the object (...)": figures -> N
    return re.sub(r"\s*\([^)]*\)", "", re.sub(r"(?<=\s)[-\d.]+ (cm|m)\b", r"N \1", text)).strip()


def inspect_dataset(path) -> str:
    from hahoi_batch.dataset import open_dataset

    ds = open_dataset(path)
    rows = ds.sequences.to_pylist()
    meta = ds.meta
    durations = [r["frame_count"] / r["fps"] for r in rows]
    lines = [
        f"dataset {path}  (schema {meta.schema_version}, {meta.created_by})",
        f"body model: {meta.body_model.name}  joints {len(meta.body_model.joint_names)}  "
        f"shape parameters {len(meta.body_model.shape_labels)}  contact parts {len(meta.body_model.contact_parts)}",
        f"shards: {len(ds.shards)}  sequences: {len(rows)}  frames per kind: {sum(r['frame_count'] for r in rows)}",
    ]
    if not rows:
        return "\n".join(lines)
    kinds = Counter(k for r in rows for k in r["kinds"])
    lines.append("trajectory kinds: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
    lines.append(f"duration [s]: total {sum(durations):.1f}  " + _stats(durations))
    lines.append("fps: " + ", ".join(f"{f:g} x{n}" for f, n in sorted(Counter(r["fps"] for r in rows).items())))
    lines.append("objects: " + ", ".join(f"{c} {n}" for c, n in sorted(Counter(r["object_category"] for r in rows).items())))
    ready = [r.get("sim_ready") for r in rows]
    if any(v is not None for v in ready):
        n = sum(1 for v in ready if v)
        lines.append(f"simulation-ready: {n}/{len(rows)} ({100.0 * n / len(rows):.0f}%)")
        reasons = Counter(_reason_kind(r["physics_failure"]) for r in rows if r.get("physics_failure"))
        for reason, k in reasons.most_common():
            lines.append(f"  not ready x{k}: {reason}")
    lines.append("QC figures:")
    for col in ds.sequences.column_names:
        if col.startswith("qc_"):
            vals = [r[col] for r in rows]
            if all(isinstance(v, bool) or v is None for v in vals) and any(v is not None for v in vals):
                n = sum(1 for v in vals if v)
                lines.append(f"  {col:<26} true {n}/{sum(v is not None for v in vals)}")
            else:
                lines.append(f"  {col:<26} {_stats(vals)}")
    return "\n".join(lines)
