"""Loads the versioned dataset contract from ``schemas/hahoi-v1/``.

The schema files are the single source of truth: the Arrow schemas of ``frames.parquet`` and
``sequences.parquet`` are described in ``*.arrow.json`` files (a field list with type strings such
as ``fixed_size_list<float32, 3>``), everything else in JSON Schema. Nothing in the code restates a
field list by hand.

Versioning: ``MAJOR.MINOR.PATCH``. Readers and the validator accept any file whose major version
equals ``SCHEMA_MAJOR``; a later minor version may add nullable columns (and optional JSON keys),
which are accepted and ignored, or trajectory kinds (1.2.0: ``coarse``). Another major version is
refused.
"""

from __future__ import annotations

import functools
import json
import re
from pathlib import Path

import pyarrow as pa

SCHEMA_NAME = "hahoi-v1"
SCHEMA_VERSION = "1.2.0"
SCHEMA_MAJOR = 1
SCHEMA_MINOR = 2

_SCHEMA_DIRS = (
    Path(__file__).resolve().parent.parent / "schemas" / SCHEMA_NAME,  # source checkout
    Path(__file__).resolve().parent / "schemas" / SCHEMA_NAME,  # installed copy
)


class SchemaVersionError(ValueError):
    """A file declares a schema version this code cannot read."""


def schema_dir() -> Path:
    for d in _SCHEMA_DIRS:
        if (d / "frames.arrow.json").is_file():
            return d
    raise FileNotFoundError(
        f"schema files {SCHEMA_NAME} not found in any of {[str(d) for d in _SCHEMA_DIRS]}; "
        "install hahoi-batch from its source tree (pip install -e .)"
    )


def parse_version(text: str) -> tuple[int, int, int]:
    m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", str(text))
    if not m:
        raise SchemaVersionError(f"malformed schema version {text!r}, expected MAJOR.MINOR.PATCH")
    return int(m[1]), int(m[2]), int(m[3])


def check_version(text: str, where: str) -> tuple[int, int, int]:
    """Raise SchemaVersionError (naming ``where``) unless ``text`` has the supported major version."""
    try:
        version = parse_version(text)
    except SchemaVersionError as e:
        raise SchemaVersionError(f"{where}: {e}") from None
    if version[0] != SCHEMA_MAJOR:
        raise SchemaVersionError(
            f"{where}: schema version {text} is not supported by this hahoi-batch "
            f"(reads major version {SCHEMA_MAJOR}.x, e.g. {SCHEMA_VERSION}); "
            "use a hahoi-batch release that reads this major version"
        )
    return version


# --- Arrow type strings ---------------------------------------------------------------------

_PRIMITIVES = {
    "bool": pa.bool_(),
    "int8": pa.int8(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "string": pa.string(),
}


def parse_type(text: str) -> pa.DataType:
    """``"list<fixed_size_list<float32, 3>>"`` -> pyarrow type."""
    t, rest = _parse_type(text.replace(" ", ""))
    if rest:
        raise ValueError(f"trailing characters {rest!r} in type {text!r}")
    return t


def _parse_type(s: str) -> tuple[pa.DataType, str]:
    for name, t in _PRIMITIVES.items():
        if s.startswith(name) and not s[len(name):len(name) + 1].isalnum():
            return t, s[len(name):]
    if s.startswith("list<"):
        inner, rest = _parse_type(s[5:])
        if not rest.startswith(">"):
            raise ValueError(f"expected '>' in {s!r}")
        return pa.list_(inner), rest[1:]
    if s.startswith("fixed_size_list<"):
        inner, rest = _parse_type(s[16:])
        m = re.match(r",(\d+)>", rest)
        if not m:
            raise ValueError(f"expected ',N>' in {s!r}")
        return pa.list_(inner, int(m[1])), rest[m.end():]
    raise ValueError(f"unknown type in {s!r}")


def format_type(t: pa.DataType) -> str:
    """Inverse of :func:`parse_type`, for messages (``list<item: float>`` is hard to read)."""
    if pa.types.is_fixed_size_list(t):
        return f"fixed_size_list<{format_type(t.value_type)}, {t.list_size}>"
    if pa.types.is_list(t):
        return f"list<{format_type(t.value_type)}>"
    for name, p in _PRIMITIVES.items():
        if t == p:
            return name
    return str(t)


@functools.cache
def table_spec(name: str) -> dict:
    """The raw ``<name>.arrow.json`` document (fields with units and descriptions)."""
    with open(schema_dir() / f"{name}.arrow.json", encoding="utf-8") as f:
        return json.load(f)


@functools.cache
def arrow_schema(name: str) -> pa.Schema:
    """Arrow schema of ``frames`` or ``sequences``, with the schema version in its metadata."""
    spec = table_spec(name)
    fields = [pa.field(f["name"], parse_type(f["type"]), nullable=f["nullable"]) for f in spec["fields"]]
    return pa.schema(fields, metadata={"hahoi.schema_version": SCHEMA_VERSION, "hahoi.table": name})


@functools.cache
def json_schema(name: str) -> dict:
    """A JSON Schema document by file stem, e.g. ``"manifest"`` or ``"mcap/foxglove.FrameTransforms"``."""
    with open(schema_dir() / f"{name}.schema.json", encoding="utf-8") as f:
        return json.load(f)


def json_validator(name: str):
    """A compiled jsonschema validator for :func:`json_schema` ``(name)``."""
    import jsonschema

    schema = json_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    return cls(schema)


def json_errors(name: str, document) -> list[str]:
    """Violations of a JSON document against a schema, as 'at <path>: <message>' lines."""
    out = []
    for err in sorted(json_validator(name).iter_errors(document), key=lambda e: list(e.absolute_path)):
        path = "/".join(str(p) for p in err.absolute_path) or "(root)"
        out.append(f"at {path}: {err.message}")
    return out
