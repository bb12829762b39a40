import json

import pyarrow as pa
import pytest

from hahoi_batch import schema


def test_arrow_schemas_come_from_the_files():
    for name in ("frames", "sequences"):
        spec = json.loads((schema.schema_dir() / f"{name}.arrow.json").read_text())
        s = schema.arrow_schema(name)
        assert [f.name for f in s] == [f["name"] for f in spec["fields"]]
        assert s.metadata[b"hahoi.schema_version"] == schema.SCHEMA_VERSION.encode()
        for f, raw in zip(s, spec["fields"]):
            assert f.nullable == raw["nullable"]
            assert schema.format_type(f.type).replace(" ", "") == raw["type"].replace(" ", "")


@pytest.mark.parametrize(
    "text,expected",
    [
        ("float32", pa.float32()),
        ("list<bool>", pa.list_(pa.bool_())),
        ("fixed_size_list<float32, 3>", pa.list_(pa.float32(), 3)),
        ("list<fixed_size_list<float32, 4>>", pa.list_(pa.list_(pa.float32(), 4))),
        ("fixed_size_list<fixed_size_list<float32,3>,42>", pa.list_(pa.list_(pa.float32(), 3), 42)),
    ],
)
def test_parse_type(text, expected):
    assert schema.parse_type(text) == expected


@pytest.mark.parametrize(
    "bad", ["float33", "list<float32", "fixed_size_list<float32>", "list<float32>>"]
)
def test_parse_type_rejects(bad):
    with pytest.raises(ValueError):
        schema.parse_type(bad)


def test_versions():
    assert schema.check_version("1.0.0", "x") == (1, 0, 0)
    assert schema.check_version("1.7.2", "x") == (1, 7, 2)  # later minor: readable
    with pytest.raises(schema.SchemaVersionError, match="schema version 2.0.0 is not supported"):
        schema.check_version("2.0.0", "dataset.json")
    with pytest.raises(schema.SchemaVersionError, match="malformed"):
        schema.check_version("v1", "x")


def test_every_json_schema_is_valid():
    import jsonschema

    for path in schema.schema_dir().rglob("*.schema.json"):
        doc = json.loads(path.read_text())
        jsonschema.validators.validator_for(doc).check_schema(doc)


def test_sidecar_schema_rejects_unknown_keys():
    assert schema.json_errors("sidecar", {"object": {"template": "a.obj"}}) == []
    errs = schema.json_errors("sidecar", {"objcet": {}})
    assert errs and "objcet" in errs[0]


def test_schema_readme_is_generated_from_the_files():
    import subprocess
    import sys
    from pathlib import Path

    tool = Path(__file__).resolve().parents[1] / "tools" / "schema_doc.py"
    assert (
        subprocess.run([sys.executable, str(tool), "--check"]).returncode == 0
    ), "run python tools/schema_doc.py"


def test_trajectory_kinds_are_the_schema_enums():
    from hahoi_batch.layout import TRAJECTORY_KINDS

    dataset = schema.json_schema("dataset")["properties"]["trajectory_kinds"]["items"]["enum"]
    frame = schema.json_schema("mcap/hahoi.FrameVectors")["properties"]["kind"]["enum"]
    assert tuple(dataset) == tuple(frame) == TRAJECTORY_KINDS
    assert TRAJECTORY_KINDS[:2] == ("kinematic", "physics")  # coarse last: older rows keep their order
