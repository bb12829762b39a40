"""The dataset layout: names, the sequence-id rule, and byte-exact dataset.json / manifest.json."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from hahoi_batch import layout, schema

SHA = "ab" * 32


def _old_manifest(shard: str, entries: list[dict], frames: int, ids: list[str]) -> dict:
    """A manifest dict built as the shard writer built it before layout.Manifest."""
    return {
        "format": "hahoi-shard",
        "schema_version": schema.SCHEMA_VERSION,
        "shard": shard,
        "created_by": "hahoi-batch 0.1.0",
        "files": entries,
        "rows": {"frames": frames, "sequences": len(ids)},
        "sequence_ids": ids,
    }


def _old_dataset_json(body_model: dict, shard_size: int, shards: list[dict]) -> dict:
    """A dataset.json dict built as DatasetWriter.finalize built it before layout.DatasetInfo."""
    return {
        "format": "hahoi",
        "schema_version": schema.SCHEMA_VERSION,
        "created_by": "hahoi-batch 0.1.0",
        "conventions": {
            "length_unit": "m", "time_unit": "s", "angle_unit": "rad", "up_axis": "z",
            "ground_z": 0.0, "gravity": [0.0, 0.0, -9.81], "quaternion_order": "xyzw",
        },
        "body_model": body_model,
        "trajectory_kinds": ["kinematic", "physics", "coarse"],  # coarse since 1.2.0
        "shard_size": shard_size,
        "counts": {
            "shards": len(shards),
            "sequences": sum(s["sequences"] for s in shards),
            "frames": sum(s["frames"] for s in shards),
        },
        "shards": shards,
    }


BODY_MODEL = {
    "name": "toy",
    "joint_names": ["root", "spine", "head"],
    "parents": [-1, 0, 1],
    "shape_labels": ["height"],
    "contact_parts": ["left_hand", "right_hand"],
}


def test_manifest_round_trip_and_bytes():
    entries = [
        {"path": "frames.parquet", "size": 120, "sha256": SHA},
        {"path": "meshes/a.ply", "size": 7, "sha256": SHA},
        {"path": "sequences.parquet", "size": 0, "sha256": SHA},
    ]
    doc = _old_manifest("shard-00003", entries, 44, ["a", "b"])
    assert not schema.json_errors("manifest", doc)
    m = layout.Manifest.from_json(doc)
    assert m.to_json() == doc
    assert layout.Manifest.from_json(m.to_json()) == m
    assert m.dumps() == json.dumps(doc, indent=1, sort_keys=True) + "\n"
    assert m.rows == layout.Rows(frames=44, sequences=2) and m.sequence_ids == ("a", "b")


def test_dataset_info_round_trip_and_bytes():
    shards = [
        {"name": "shard-00000", "sequences": 2, "frames": 88, "manifest_sha256": SHA},
        {"name": "shard-00001", "sequences": 1, "frames": 32, "manifest_sha256": SHA},
    ]
    doc = _old_dataset_json(BODY_MODEL, 2, shards)
    assert not schema.json_errors("dataset", doc)
    info = layout.DatasetInfo.from_json(doc)
    assert info.to_json() == doc and list(info.to_json()) == list(doc)  # same keys, same order
    assert layout.DatasetInfo.from_json(info.to_json()) == info
    assert info.dumps() == json.dumps(doc, indent=1) + "\n"
    assert info.counts == layout.Counts.of(info.shards) == layout.Counts(2, 3, 120)


def test_body_model_info_of_a_body_with_numpy_parents():
    body = SimpleNamespace(**{**BODY_MODEL, "parents": np.array([-1, 0, 1], np.int32)})
    info = layout.BodyModelInfo.of(body)
    assert info.to_json() == BODY_MODEL
    assert json.dumps(info.to_json())  # plain ints, not numpy scalars


def test_written_files_are_the_old_bytes(dataset_root, anny):
    """dataset.json and every manifest on disk equal what the writer produced before layout
    (rebuilt here from the files themselves), and re-serialise to the same bytes."""
    shards = []
    for name, manifest in layout.complete_shards(dataset_root):
        d = layout.shard_dir(dataset_root, name)
        text = (d / layout.MANIFEST_JSON).read_text(encoding="utf-8")
        entries = []
        for path in sorted(p for p in d.rglob("*") if p.is_file() and p.name != layout.MANIFEST_JSON):
            data = path.read_bytes()
            entries.append({"path": path.relative_to(d).as_posix(), "size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
        old = _old_manifest(name, entries, manifest.rows.frames, list(manifest.sequence_ids))
        old["created_by"] = manifest.created_by
        assert text == json.dumps(old, indent=1, sort_keys=True) + "\n"
        assert manifest.dumps() == text
        shards.append({"name": name, "sequences": manifest.rows.sequences, "frames": manifest.rows.frames,
                       "manifest_sha256": hashlib.sha256(text.encode()).hexdigest()})
    text = (dataset_root / layout.DATASET_JSON).read_text(encoding="utf-8")
    info = layout.read_dataset_info(dataset_root)
    body_model = {
        "name": anny.name,
        "joint_names": list(anny.joint_names),
        "parents": [int(p) for p in anny.parents],
        "shape_labels": list(anny.shape_labels),
        "contact_parts": list(anny.contact_parts),
    }
    old = _old_dataset_json(body_model, 2, shards)
    old["created_by"] = info.created_by
    assert text == json.dumps(old, indent=1) + "\n"
    assert info.dumps() == text


def test_sidecar_schema_states_the_sequence_id_rule():
    sidecar = schema.json_schema("sidecar")
    assert sidecar["properties"]["sequence_id"]["pattern"] == layout.SEQUENCE_ID_PATTERN


@pytest.mark.parametrize(
    "text,ok",
    [
        ("a", True), ("Lift_box-01.v2", True), ("x" * 128, True), ("x" * 129, False), ("", False),
        ("../evil", False), (".hidden", False), ("-a", False), ("a/b", False), ("a b", False),
        ("abc\n", False), ("é", False),
    ],
)
def test_sequence_id_rule(text, ok):
    assert layout.is_sequence_id(text) is ok


def test_shard_names():
    assert layout.shard_name(7) == "shard-00007" and layout.shard_index("shard-00007") == 7
    for bad in (-1, 100000):
        with pytest.raises(ValueError):
            layout.shard_name(bad)
    for bad in ("shard-7", ".staging-shard-00007", "shard-000070"):
        with pytest.raises(ValueError):
            layout.shard_index(bad)
    root = layout.shard_dir("r", "shard-00007").parent.parent
    assert layout.staging_dir(root, "shard-00007").name == ".staging-shard-00007"
    assert layout.scene_path("a") == "scenes/a.usdc" and layout.trajectory_path("a") == "trajectories/a.mcap"
    assert layout.mesh_path("a") == "meshes/a.ply" and layout.simulation_path("a") == "simulation/a.npz"


def test_complete_shards_skips_staging_and_bad_manifests(tmp_path):
    good = _old_manifest("shard-00000", [], 0, [])
    for name, text in [
        ("shard-00000", json.dumps(good)),
        (".staging-shard-00001", json.dumps(good)),
        ("shard-00002", json.dumps({**good, "schema_version": "2.0.0"})),
        ("shard-00003", "{not json"),
        ("shard-00004", "[]"),
        ("shard-00005", json.dumps({**good, "extra": 1})),
    ]:
        d = tmp_path / layout.SHARDS_DIR / name
        d.mkdir(parents=True)
        (d / layout.MANIFEST_JSON).write_text(text)
    (tmp_path / layout.SHARDS_DIR / "shard-00006").mkdir()  # no manifest: incomplete
    assert layout.complete_shards(tmp_path) == [("shard-00000", layout.Manifest.from_json(good))]
    assert layout.complete_shards(tmp_path / "absent") == []


def test_read_dataset_info_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no dataset.json"):
        layout.read_dataset_info(tmp_path)
    path = tmp_path / layout.DATASET_JSON
    path.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        layout.read_dataset_info(tmp_path)
    doc = _old_dataset_json(BODY_MODEL, 2, [])
    path.write_text(json.dumps({**doc, "schema_version": "2.0.0"}))
    with pytest.raises(schema.SchemaVersionError, match="2.0.0 is not supported"):
        layout.read_dataset_info(tmp_path)
    path.write_text(json.dumps({**doc, "shard_size": 0}))
    with pytest.raises(ValueError, match="invalid dataset.json"):
        layout.read_dataset_info(tmp_path)
    path.write_text(json.dumps({**doc, "added_by_a_later_minor": True}))
    assert layout.read_dataset_info(tmp_path) == layout.DatasetInfo.from_json(doc)


def test_layout_imports_neither_numpy_nor_pyarrow():
    code = "import sys, hahoi_batch.layout; print(sorted(m for m in ('numpy', 'pyarrow') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
