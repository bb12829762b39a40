"""Ingest stage: read one corpus input, its sidecar and (for videos) decode it once.

Everything that can be wrong with a single input is found here and raised as ``InputError`` with
the file and the problem, so the runner records it as that sequence's failure and goes on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch import schema
from hahoi_batch.stages.base import Stage
from hahoi_batch.stages.ingest_config import IngestConfig
from hahoi_batch.structures import ObjectMesh
from hahoi_batch.video import InputError, probe

__all__ = ["Ingested", "InputError", "ingest", "load_template", "read_sidecar", "sidecar_intrinsics"]


@dataclass
class VideoMeta:
    """Decoded-video metadata (see ``hahoi_batch.video.VideoInfo``); times (T,) [s]."""

    width: int
    height: int
    fps: float
    frame_count: int
    rotation: int
    times: np.ndarray
    variable_rate: bool
    codec: str


@dataclass
class Ingested:
    """One validated input.

    kind: "video" or "synth". sidecar: the parsed sidecar ({} without one). synth: the synthetic
    spec for kind "synth". template: the sidecar's object template mesh, if it names one.
    """

    sequence_id: str
    uri: str
    local_path: str
    kind: str
    source_sha256: str
    sidecar: dict
    video: VideoMeta | None
    synth: dict | None
    template: ObjectMesh | None


def _read_json(path: Path, what: str) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: malformed {what}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: malformed {what}: expected a JSON object, found {type(doc).__name__}")
    return doc


def load_template(path: Path, unit: str = "m", category: str = "object") -> ObjectMesh:
    """Load a template mesh (any format trimesh reads): units converted, repaired, centred at its
    centre of mass (``perception.object_mesh.load_template``)."""
    from hahoi_batch.perception.object_mesh import load_template as load

    return load(path, unit=unit, category=category)[0]


def read_sidecar(path) -> dict:
    """A sidecar (``<video>.json``), checked against ``schemas/hahoi-v1/sidecar.schema.json``, with
    the file names under ``precomputed`` and ``object.template`` made absolute (relative ones are relative to the sidecar).
    Raises InputError naming the file and the first violations."""
    sp = Path(path)
    doc = _read_json(sp, "sidecar")
    errors = schema.json_errors("sidecar", doc)
    if errors:
        raise InputError(f"{sp}: malformed sidecar: {errors[0]}" + (f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""))
    if "precomputed" in doc:
        doc["precomputed"] = {k: str(v if Path(v).is_absolute() else sp.parent / v) for k, v in doc["precomputed"].items()}
    if "template" in doc.get("object", {}):
        tpl = Path(doc["object"]["template"])
        doc["object"]["template"] = str(tpl if tpl.is_absolute() else sp.parent / tpl)
    return doc


def sidecar_intrinsics(sidecar: dict) -> list[float] | None:
    """[fx, fy, cx, cy] [px] from a sidecar, or None when it gives none."""
    k = sidecar.get("intrinsics")
    return None if k is None else [k["fx"], k["fy"], k["cx"], k["cy"]]


def ingest(sequence_id: str, uri: str, local_path: str, kind: str, source_sha256: str,
           sidecar_path: str | None, config: IngestConfig) -> Ingested:
    """Validate one input. ``local_path`` is a readable local copy of ``uri``."""
    path = Path(local_path)
    sidecar = {}
    template = None
    if sidecar_path:
        sp = Path(sidecar_path)
        sidecar = read_sidecar(sp)
        obj = sidecar.get("object", {})
        if "template" in obj:
            tpl = Path(obj["template"])
            if not tpl.is_file():
                raise InputError(f"{sp}: object.template {tpl.name!r}: no such file ({tpl})")
            try:
                template = load_template(tpl, obj.get("template_unit", "m"), obj.get("category", "object"))
            except InputError as e:
                raise InputError(f"{sp}: object.template: {e}") from None
    if kind == "synth":
        spec = _read_json(path, "synthetic spec")
        errors = schema.json_errors("synth", spec)
        if errors:
            raise InputError(f"{path}: malformed synthetic spec: {'; '.join(errors[:3])}")
        if spec.get("frames", 90) > config.max_frames:
            raise InputError(f"{path}: {spec['frames']} frames exceed max_frames={config.max_frames}")
        return Ingested(sequence_id, uri, str(path), kind, source_sha256, sidecar, None, spec, template)
    info = probe(path, max_frames=config.max_frames, max_pixels=config.max_pixels)
    if info.frame_count < config.min_frames:
        raise InputError(f"{path}: {info.frame_count} frame(s); a demonstration needs at least min_frames={config.min_frames}")
    if min(info.width, info.height) < config.min_side:
        raise InputError(f"{path}: frame size {info.width}x{info.height} is too small (the shorter side must be at least "
                         f"min_side={config.min_side} px to find a body)")
    if sidecar_path:
        _check_prompt(Path(sidecar_path), sidecar.get("prompt"), info.width, info.height, info.frame_count)
    meta = VideoMeta(info.width, info.height, info.fps, info.frame_count, info.rotation,
                     np.asarray(info.times, np.float64), info.variable_rate, info.codec)
    return Ingested(sequence_id, uri, str(path), kind, source_sha256, sidecar, meta, None, template)


def _check_prompt(sidecar: Path, prompt: dict | None, width: int, height: int, frames: int) -> None:
    """A sidecar's object prompt must lie on the video (a frame of the clip, a box or point on
    the upright image). Checked here, where the video's size is known, so that a bad prompt fails
    at once, naming the sidecar, instead of in the object stage."""
    from hahoi_batch.perception.object_masks import validate_prompt

    if not prompt:
        return
    try:
        validate_prompt(prompt, width, height, frames)
    except ValueError as e:
        raise InputError(f"{sidecar}: {e}") from None


def _run(inp) -> Ingested:
    """The stage's run (``stages.base.Stage``): the record's input, hashed and localised by the runner."""
    r = inp.record
    return ingest(r.sequence_id, r.uri, r.local_path, r.kind, r.source_sha256, r.sidecar, inp.config)


STAGE = Stage("ingest", Ingested, _run, config=IngestConfig, uses_body=False)
"""Read and check one corpus input: video decode and probe, sidecar, synthetic spec."""
