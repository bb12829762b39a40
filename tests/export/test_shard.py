"""Round trip through the shard writer and reader, and the validator's corruption suite."""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hahoi_batch import schema
from hahoi_batch.atomic import sha256_file
from hahoi_batch.dataset import open_dataset
from hahoi_batch.export import arrow
from hahoi_batch.export.shard import DatasetError, DatasetWriter
from hahoi_batch.layout import TRAJECTORY_KINDS
from hahoi_batch.structures import Simulation
from hahoi_batch.validate import validate

SHARD = "shards/shard-00000"


def _assert_trajectories_equal(a, b):
    np.testing.assert_array_equal(a.frame_index, b.frame_index)
    np.testing.assert_array_equal(a.source_frame_index, b.source_frame_index)
    np.testing.assert_array_equal(a.contacts, b.contacts)
    np.testing.assert_array_equal(a.object.mode, b.object.mode)
    for x, y in [
        (a.source_time, b.source_time),
        (a.body.root_pos, b.body.root_pos),
        (a.body.root_quat, b.body.root_quat),
        (a.body.joint_rot, b.body.joint_rot),
        (a.body.joint_pos, b.body.joint_pos),
        (a.body.hand_pos, b.body.hand_pos),
        (a.body.shape, b.body.shape),
        (a.object.pos, b.object.pos),
        (a.object.quat, b.object.quat),
        (a.object.health, b.object.health),
        (a.camera.intrinsics, b.camera.intrinsics),
        (a.camera.world_to_camera, b.camera.world_to_camera),
    ]:
        np.testing.assert_allclose(
            np.asarray(x, np.float64), np.asarray(y, np.float64), atol=1e-6, rtol=0
        )
    assert (a.camera.width, a.camera.height) == (b.camera.width, b.camera.height)


def test_round_trip(dataset_root, synth_sequences):
    ds = open_dataset(dataset_root)
    assert ds.sequence_ids == [s.sequence_id for s in synth_sequences]
    assert ds.shards == ["shard-00000", "shard-00001"]
    for seq in synth_sequences:
        back = ds.load_sequence(seq.sequence_id)
        assert back.fps == seq.fps and back.body_model == seq.body_model
        assert set(back.trajectories) == set(seq.trajectories)
        for kind in seq.trajectories:
            _assert_trajectories_equal(seq.trajectories[kind], back.trajectories[kind])
        np.testing.assert_allclose(back.mesh.vertices, seq.mesh.vertices, atol=1e-6)
        np.testing.assert_array_equal(back.mesh.faces, seq.mesh.faces)


REFINE_QC = {"contact_distance_cm": 0.4, "coarse_penetration_cm": 1.5, "refine_body_change_cm": 1.0,
             "refine_object_change_cm": 2.0, "refine_object_rotation_deg": 3.0}
"""QC figures of schema 1.2.0, as a contact-refinement stage fills them."""


def _with_coarse(seq, physics: bool):
    """A copy with a ``coarse`` trajectory (tau0: the kinematic one moved by a few cm), the
    refinement QC figures and, with ``physics``, a simulation-ready physics trajectory. coarse
    comes first in the dict: the rows must still follow TRAJECTORY_KINDS."""
    out = copy.deepcopy(seq)
    coarse = copy.deepcopy(out.trajectories["kinematic"])
    coarse.kind = "coarse"
    coarse.object.pos = (coarse.object.pos + np.float32([0.02, 0.0, 0.0])).astype(np.float32)
    coarse.body.root_pos = (coarse.body.root_pos + np.float32([0.0, 0.01, 0.0])).astype(np.float32)
    out.trajectories = {"coarse": coarse, **out.trajectories}
    if physics:
        phys = copy.deepcopy(out.trajectories["kinematic"])
        phys.kind = "physics"
        phys.object.pos = (phys.object.pos + np.float32([0.0, 0.0, 0.005])).astype(np.float32)
        out.trajectories["physics"] = phys
        out.simulation = Simulation(status="success", reason=None, controller="mpc", engine="mujoco")
    out.qc.update(REFINE_QC)
    return out


def test_coarse_trajectory_round_trips_and_validates(tmp_path, anny, synth_sequences):
    from pxr import Usd

    seqs = [_with_coarse(synth_sequences[0], physics=True), _with_coarse(synth_sequences[1], physics=False), synth_sequences[2]]
    root = tmp_path / "ds"
    writer = DatasetWriter.create(root, anny, shard_size=4)
    with writer.shard(0) as shard:
        for seq in seqs:
            shard.add(seq)
    report = validate(root)
    assert report.ok, report.lines()
    ds = open_dataset(root)
    assert ds.meta.trajectory_kinds == TRAJECTORY_KINDS == ("kinematic", "physics", "coarse")
    frames = pq.read_table(root / SHARD / "frames.parquet", columns=["sequence_id", "kind"])
    for seq in seqs:
        sid = seq.sequence_id
        info = ds.info(sid)
        kinds = [k for k in TRAJECTORY_KINDS if k in seq.trajectories]
        assert info["kinds"] == kinds and info["frame_count"] == seq.num_frames
        rows = [k for s, k in zip(frames["sequence_id"].to_pylist(), frames["kind"].to_pylist()) if s == sid]
        assert rows == [k for k in kinds for _ in range(seq.num_frames)]  # kinematic, physics, coarse
        back = ds.load_sequence(sid)
        assert set(back.trajectories) == set(seq.trajectories)
        for kind in seq.trajectories:
            assert back.trajectories[kind].kind == kind
            _assert_trajectories_equal(seq.trajectories[kind], back.trajectories[kind])
        for name in REFINE_QC:
            want = seq.qc.get(name)
            assert (info[f"qc_{name}"] is None) if want is None else info[f"qc_{name}"] == pytest.approx(want)
        scene_kind = "physics" if seq.sim_ready else "kinematic"  # never coarse
        assert info["scene_trajectory"] == scene_kind and info["sim_ready"] is seq.sim_ready
        stage = Usd.Stage.Open(str(root / SHARD / info["scene"]))
        assert stage.GetPrimAtPath("/World").GetAttribute("hahoi:trajectory_kind").Get() == scene_kind
    from mcap.reader import make_reader

    with open(root / SHARD / ds.info(seqs[0].sequence_id)["trajectory"], "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {"/coarse/tf", "/coarse/scene", "/hahoi/coarse/frame"} <= topics and "/physics/tf" in topics


def test_a_sequence_without_coarse_has_the_rows_it_had(synth_sequences, anny):
    """coarse is the last kind: it appends rows, and a sequence without it has the frames rows
    (kinematic, then physics) and sequences values it had under 1.1.0; the 1.2.0 columns are null."""
    seq = copy.deepcopy(synth_sequences[0])
    phys = copy.deepcopy(seq.trajectories["kinematic"])
    phys.kind = "physics"
    seq.trajectories["physics"] = phys
    old = arrow.frames_table(seq)
    assert old["kind"].to_pylist() == ["kinematic"] * seq.num_frames + ["physics"] * seq.num_frames
    new = arrow.frames_table(_with_coarse(seq, physics=False))
    assert new.slice(0, old.num_rows).equals(old)
    assert new.slice(old.num_rows)["kind"].to_pylist() == ["coarse"] * seq.num_frames
    files = {"scene": "s", "trajectory": "t", "mesh": "m"}
    row = arrow.sequence_row(seq, files, len(anny.joint_names), 1.0)
    refined = arrow.sequence_row(_with_coarse(seq, physics=False), files, len(anny.joint_names), 1.0)
    assert row["kinds"] == ["kinematic", "physics"] and refined["kinds"] == ["kinematic", "physics", "coarse"]
    assert all(row[f"qc_{name}"] is None for name in REFINE_QC)
    assert {k: v for k, v in refined.items() if k != "kinds" and k[3:] not in REFINE_QC} == {k: v for k, v in row.items() if k != "kinds" and k[3:] not in REFINE_QC}


def test_writer_refuses_kinds_of_different_lengths(tmp_path, anny, synth_sequences):
    seq = _with_coarse(synth_sequences[0], physics=False)
    coarse = seq.trajectories["coarse"]
    coarse.frame_index = coarse.frame_index[:-1]
    writer = DatasetWriter.create(tmp_path / "ds", anny, shard_size=2)
    with pytest.raises(DatasetError, match="coarse trajectory has"):
        with writer.shard(0) as shard:
            shard.add(seq)


def test_reader_api(dataset_root, synth_sequences, anny):
    ds = open_dataset(dataset_root)
    sid = synth_sequences[0].sequence_id
    cols = ds.load(sid, as_torch=True)
    T = synth_sequences[0].num_frames
    assert tuple(cols["joint_rot"].shape) == (T, len(anny.joint_names), 4)
    assert tuple(cols["hand_pos"].shape) == (T, 42, 3)
    rows = sum(
        len(b["frame_index"])
        for b in ds.iter_frames(batch_size=7, columns=["frame_index", "root_pos"])
    )
    assert rows == sum(s.num_frames for s in synth_sequences)
    assert len(ds.filter(predicate=lambda r: r["object_category"] == "chair")) == 1
    with pytest.raises(KeyError, match="not in this dataset"):
        ds.load("nope")
    with pytest.raises(KeyError, match="no QC figure"):
        ds.filter(max_nothing=1)


def test_valid_dataset_validates(dataset_root):
    report = validate(dataset_root)
    assert report.ok, report.lines()
    assert report.checked["shards"] == 2 and report.checked["sequences"] == 3
    single = validate(dataset_root / SHARD)
    assert single.ok, single.lines()


def test_cli_exit_codes(dataset_root, tmp_path):
    from hahoi_batch.cli import main

    assert main(["validate", str(dataset_root)]) == 0
    assert main(["validate", str(tmp_path / "missing")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["validate", str(tmp_path / "empty"), "--json"]) == 1


def test_dataset_json_names_version_and_refuses_other_major(dataset_copy):
    meta = json.loads((dataset_copy / "dataset.json").read_text())
    assert meta["schema_version"] == schema.SCHEMA_VERSION
    manifest = json.loads((dataset_copy / SHARD / "manifest.json").read_text())
    assert manifest["schema_version"] == schema.SCHEMA_VERSION
    meta["schema_version"] = "2.0.0"
    (dataset_copy / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="2.0.0 is not supported"):
        open_dataset(dataset_copy)
    lines = validate(dataset_copy).lines()
    assert len(lines) == 1 and "schema version 2.0.0 is not supported" in lines[0]


@pytest.mark.parametrize("version", [None, "one", 7])
def test_a_missing_or_malformed_schema_version_is_reported_not_a_crash(dataset_copy, version):
    meta = json.loads((dataset_copy / "dataset.json").read_text())
    if version is None:
        del meta["schema_version"]
    else:
        meta["schema_version"] = version
    (dataset_copy / "dataset.json").write_text(json.dumps(meta))
    lines = validate(dataset_copy).lines()
    assert lines and any("schema version" in line and "dataset.json" in line for line in lines), lines


def _rewrite_frames(shard: Path, fn):
    """Rewrite frames.parquet through ``fn(table) -> table`` and fix the manifest's hash, so the
    validator has to find the problem in the data itself."""
    path = shard / "frames.parquet"
    table = fn(pq.read_table(path))
    pq.write_table(table, path, compression="zstd")
    _fix_manifest(shard, "frames.parquet")


def _fix_manifest(shard: Path, rel: str):
    mpath = shard / "manifest.json"
    manifest = json.loads(mpath.read_text())
    digest, size = sha256_file(shard / rel)
    for f in manifest["files"]:
        if f["path"] == rel:
            f["sha256"], f["size"] = digest, size
    mpath.write_text(json.dumps(manifest))


def _set_column(table, name, values):
    i = table.schema.get_field_index(name)
    return table.set_column(i, table.schema.field(i).with_type(values.type), values)


def _lines(root) -> list[str]:
    report = validate(root)
    assert not report.ok
    return report.lines()


def test_accepts_added_optional_column_of_later_minor(dataset_copy):
    shard = dataset_copy / SHARD
    _rewrite_frames(
        shard,
        lambda t: t.append_column(
            pa.field("extra_score", pa.float32(), nullable=True),
            pa.array([0.5] * t.num_rows, pa.float32()),
        ),
    )
    assert any("unexpected column" in l for l in _lines(dataset_copy / SHARD))
    manifest = json.loads((shard / "manifest.json").read_text())
    major, minor, _ = schema.parse_version(schema.SCHEMA_VERSION)
    manifest["schema_version"] = f"{major}.{minor + 1}.0"
    (shard / "manifest.json").write_text(json.dumps(manifest))
    # the shard alone is valid under a later minor version; the dataset's manifest hash is now stale, nothing else
    assert validate(shard).ok, validate(shard).lines()
    ds = open_dataset(dataset_copy)
    assert "extra_score" not in ds.load(ds.sequence_ids[0])


def _rewrite_sequences(shard: Path, column: str, values: list):
    path = shard / "sequences.parquet"
    t = pq.read_table(path)
    i = t.schema.get_field_index(column)
    pq.write_table(t.set_column(i, t.schema.field(i), pa.array(values, t.schema.field(i).type)), path, compression="zstd")
    _fix_manifest(shard, "sequences.parquet")


def test_scene_trajectory_and_coarse_kinds(dataset_copy):
    shard = dataset_copy / SHARD
    n = pq.read_metadata(shard / "sequences.parquet").num_rows
    _rewrite_sequences(shard, "scene_trajectory", ["coarse"] + ["kinematic"] * (n - 1))
    assert any("row 0 (" in l and "scene_trajectory: expected one of ['kinematic']" in l for l in _lines(shard)), _lines(shard)
    _rewrite_sequences(shard, "kinds", [["coarse"]] + [["kinematic"]] * (n - 1))
    assert any("row 0 (" in l and "kinds: expected kinematic beside coarse" in l for l in _lines(shard)), _lines(shard)


def test_truncated_parquet(dataset_copy):
    path = dataset_copy / SHARD / "frames.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    lines = _lines(dataset_copy)
    assert any("frames.parquet: sha256: expected" in l for l in lines)
    assert any("frames.parquet: not a readable Parquet file" in l for l in lines)


def test_missing_column(dataset_copy):
    _rewrite_frames(dataset_copy / SHARD, lambda t: t.drop_columns(["object_quat"]))
    assert any(
        "frames.parquet: column object_quat: missing column" in l for l in _lines(dataset_copy)
    )


def test_extra_column(dataset_copy):
    _rewrite_frames(
        dataset_copy / SHARD,
        lambda t: t.append_column("bogus", pa.array([1] * t.num_rows, pa.int64())),
    )
    assert any("frames.parquet: column bogus: unexpected column" in l for l in _lines(dataset_copy))


def test_wrong_dtype(dataset_copy):
    _rewrite_frames(
        dataset_copy / SHARD,
        lambda t: _set_column(t, "frame_index", t["frame_index"].cast(pa.int64())),
    )
    assert any(
        "column frame_index: expected type int32, found int64" in l for l in _lines(dataset_copy)
    )


def test_nan(dataset_copy):
    def poison(t):
        pos = t["object_pos"].combine_chunks()
        flat = pos.flatten().to_numpy().copy()
        flat[3 * 5 + 1] = np.nan
        return _set_column(
            t, "object_pos", pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 3)
        )

    _rewrite_frames(dataset_copy / SHARD, poison)
    lines = _lines(dataset_copy)
    assert any(
        "row 5 (" in l and "object_pos: expected finite values, found NaN or inf" in l
        for l in lines
    ), lines


def test_non_unit_quaternion(dataset_copy):
    def scale(t):
        q = t["root_quat"].combine_chunks().flatten().to_numpy().copy()
        q[4 * 3 : 4 * 3 + 4] *= 1.5
        return _set_column(
            t, "root_quat", pa.FixedSizeListArray.from_arrays(pa.array(q, pa.float32()), 4)
        )

    _rewrite_frames(dataset_copy / SHARD, scale)
    lines = _lines(dataset_copy)
    assert any(
        "row 3 (" in l and "root_quat: expected a unit quaternion" in l and "found |q| = 1.5" in l
        for l in lines
    ), lines


def test_gap_in_frame_index(dataset_copy):
    def gap(t):
        fi = t["frame_index"].to_numpy().copy()
        fi[7:] += np.where(
            np.arange(len(fi) - 7) < 3, 1, 0
        )  # rows 7..9 of the first sequence skip one
        return _set_column(t, "frame_index", pa.array(fi, pa.int32()))

    _rewrite_frames(dataset_copy / SHARD, gap)
    lines = _lines(dataset_copy)
    assert any("row 7 (" in l and "frame_index: expected 7, found 8" in l for l in lines), lines


def test_sha256_mismatch(dataset_copy):
    path = dataset_copy / SHARD / "meshes"
    mesh = next(path.iterdir())
    data = bytearray(mesh.read_bytes())
    data[-1] ^= 0xFF
    mesh.write_bytes(bytes(data))
    lines = _lines(dataset_copy)
    assert any(
        f"meshes/{mesh.name}: sha256: expected" in l and "(manifest), found" in l for l in lines
    ), lines


def test_missing_manifest(dataset_copy):
    (dataset_copy / SHARD / "manifest.json").unlink()
    lines = _lines(dataset_copy)
    assert any(
        "shard-00000/manifest.json: missing: the shard is incomplete" in l for l in lines
    ), lines
    assert open_dataset(dataset_copy).shards == ["shard-00001"]  # never read
    assert any("manifest.json: missing" in l for l in _lines(dataset_copy / SHARD))


def test_manifest_path_outside_shard(dataset_copy):
    mpath = dataset_copy / SHARD / "manifest.json"
    manifest = json.loads(mpath.read_text())
    manifest["files"].append({"path": "../x", "size": 1, "sha256": "0" * 64})
    mpath.write_text(json.dumps(manifest))
    lines = _lines(dataset_copy / SHARD)
    assert any("files[" in l and "'../x' escapes the shard directory" in l for l in lines), lines


def test_usd_without_articulation_root(dataset_copy):
    from pxr import Usd, UsdPhysics

    shard = dataset_copy / SHARD
    scene = next((shard / "scenes").iterdir())
    stage = Usd.Stage.Open(str(scene))
    stage.GetPrimAtPath("/World/Humanoid").RemoveAPI(UsdPhysics.ArticulationRootAPI)
    stage.GetRootLayer().Save()
    del stage
    _fix_manifest(shard, f"scenes/{scene.name}")
    lines = _lines(dataset_copy / SHARD)
    assert any(f"scenes/{scene.name}" in l and "ArticulationRootAPI" in l for l in lines), lines


def test_truncated_mcap(dataset_copy):
    shard = dataset_copy / SHARD
    traj = next((shard / "trajectories").iterdir())
    data = traj.read_bytes()
    traj.write_bytes(data[: len(data) // 2])
    _fix_manifest(shard, f"trajectories/{traj.name}")
    lines = _lines(dataset_copy / SHARD)
    assert any(f"trajectories/{traj.name}" in l for l in lines), lines


def test_wrong_joint_count(dataset_copy):
    def drop_joint(t):
        jr = t["joint_rot"].combine_chunks()
        values = jr.values
        J = len(jr[0])
        arr = values.flatten().to_numpy().reshape(t.num_rows, J, 4)[:, :-1].reshape(-1)
        fsl = pa.FixedSizeListArray.from_arrays(pa.array(arr, pa.float32()), 4)
        offsets = pa.array(np.arange(t.num_rows + 1, dtype=np.int32) * (J - 1))
        return _set_column(t, "joint_rot", pa.ListArray.from_arrays(offsets, fsl))

    _rewrite_frames(dataset_copy / SHARD, drop_joint)
    lines = _lines(dataset_copy)
    assert any(
        "joint_rot: expected" in l and "entries (body model joints)" in l for l in lines
    ), lines


def test_writer_refuses_overwrite_and_bad_ids(dataset_copy, anny, synth_sequences):
    writer = DatasetWriter.resume(dataset_copy, anny)
    with pytest.raises(DatasetError, match="already exists"):
        with writer.shard(0):
            pass
    seq = synth_sequences[0]
    bad = type(seq)(**{**seq.__dict__, "sequence_id": "../evil"})
    with pytest.raises(DatasetError, match="not a safe file name"):
        with writer.shard(5) as shard:
            shard.add(bad)
    assert not (dataset_copy / "shards" / "shard-00005").exists()
    assert not any(p.name.startswith(".staging") for p in (dataset_copy / "shards").iterdir())


KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from hahoi_batch.bodies import load_body
    from hahoi_batch.export import shard as shard_mod
    from hahoi_batch.export.shard import DatasetWriter
    from hahoi_batch.synth.motion import SynthSpec, generate

    body = load_body("anny")
    seqs = sorted((generate(SynthSpec.from_dict({"seed": s, "motion": "lift", "object": "box", "frames": 12}), body)
                   for s in (1, 2)), key=lambda s: s.sequence_id)
    writer = DatasetWriter.open(sys.argv[1], body, shard_size=2)
    kill = sys.argv[2] == "kill"
    with writer.shard(0) as w:
        for i, seq in enumerate(seqs):
            w.add(seq)
            if kill and i == 0:
                os.kill(os.getpid(), signal.SIGKILL)  # killed between files
""")


def test_interrupted_write_leaves_no_complete_shard_and_rerun_completes(tmp_path):
    root = tmp_path / "ds"
    script = tmp_path / "w.py"
    script.write_text(KILL_SCRIPT)
    r = subprocess.run([sys.executable, str(script), str(root), "kill"], capture_output=True)
    assert r.returncode == -signal.SIGKILL
    assert (root / "shards" / ".staging-shard-00000").is_dir()
    assert open_dataset(root).shards == []
    assert validate(root).ok  # staging is not part of the dataset
    assert not validate(root / "shards" / ".staging-shard-00000").ok
    r = subprocess.run(
        [sys.executable, str(script), str(root), "run"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    ds = open_dataset(root)
    assert ds.shards == ["shard-00000"] and len(ds) == 2
    assert validate(root).ok, validate(root).lines()
    assert not (root / "shards" / ".staging-shard-00000").exists()


def test_a_shard_of_an_earlier_minor_may_lack_the_columns_added_since(dataset_copy):
    """A 1.1.0 shard has no 1.2.0 QC columns: valid under its own version, a missing column
    under 1.2.0 (the columns say ``since`` in sequences.arrow.json)."""
    shard = dataset_copy / SHARD
    added = [f["name"] for f in schema.table_spec("sequences")["fields"] if f.get("since") == "1.2.0"]
    assert "qc_contact_distance_cm" in added
    path = shard / "sequences.parquet"
    pq.write_table(pq.read_table(path).drop_columns(added), path, compression="zstd")
    _fix_manifest(shard, "sequences.parquet")
    assert any("column qc_contact_distance_cm: missing column" in l for l in _lines(shard))
    manifest = json.loads((shard / "manifest.json").read_text())
    manifest["schema_version"] = "1.1.0"
    (shard / "manifest.json").write_text(json.dumps(manifest))
    assert validate(shard).ok, validate(shard).lines()
