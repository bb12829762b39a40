"""Typed job configuration (pydantic), loaded from YAML with a safe loader.

The job composes the corpus config (``corpus.Corpus``) and every stage's config, each kept beside
its stage in a light module (``stages/*_config.py``, ``stages/physics/config.py``,
``export/config.py``), so loading a job imports no algorithm library. Every default is a
documented field; ``hahoi-batch convert --print-config JOB`` prints the fully resolved job.
Unknown keys are rejected with their path (``stages.synth.fram: extra key``). Relative paths in a
job file are resolved against the job file's directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from hahoi_batch.configbase import Resources, StageConfig, Strict  # noqa: F401 (re-exported)
from hahoi_batch.corpus import Corpus, output_inside_corpus
from hahoi_batch.export.config import ExportConfig
from hahoi_batch.layout import SEQUENCE_ID_PATTERN
from hahoi_batch.review.config import PreviewConfig
from hahoi_batch.stages.contact_config import ContactConfig
from hahoi_batch.stages.human_config import HumanConfig
from hahoi_batch.stages.ingest_config import IngestConfig
from hahoi_batch.stages.object_config import ObjectConfig
from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.synth_config import SynthConfig


class JobFileError(ValueError):
    """A job file that cannot be used; the message names the file and the offending key."""


class Stages(Strict):
    """Per-stage backend and configuration. Stages run in this order; a stage that does not apply
    to an input (synth for videos) is skipped for it."""

    ingest: IngestConfig = IngestConfig()
    synth: SynthConfig = SynthConfig()
    human: HumanConfig = HumanConfig()
    object: ObjectConfig = ObjectConfig()
    contact: ContactConfig = ContactConfig()
    physics: PhysicsConfig = PhysicsConfig()
    export: ExportConfig = ExportConfig()


class Retries(Strict):
    max_attempts: int = Field(3, ge=1, le=100, description="Attempts per stage for transient errors (exceptions other than input errors).")
    backoff_s: float = Field(0.5, ge=0, description="Wait before the n-th retry: backoff_s * 2**(n-1) seconds.")


class RayConfig(Strict):
    address: str | None = Field(None, description="None = start an embedded local Ray; 'auto' on a cluster head node; or ray://host:port.")
    num_cpus: int | None = Field(None, ge=1, description="CPUs of the embedded Ray (default: all).")
    object_store_mb: int = Field(512, ge=64, description="Object store size of the embedded Ray [MiB] (outputs travel through the work dir, not the store).")
    max_in_flight: int | None = Field(None, ge=1, description="Sequences in flight at once (default: 2 x cluster CPUs); bounds driver memory.")


class InjectedFailure(Strict):
    stage: str
    sequence_id: str
    times: int = Field(1, ge=1, description="Fail the first `times` attempts.")


class Testing(Strict):
    """Fault injection for tests of the runner; leave empty in real jobs."""

    inject_failures: list[InjectedFailure] = Field(default_factory=list)
    fail_shard_writes: list[int] = Field(default_factory=list, description="Shard indices whose write fails with ENOSPC after its first sequence (full-disk tests).")
    fake_gpus: bool = Field(False, description="Let a task that asked for GPUs run without a visible CUDA device (placement tests on nodes started with `ray start --num-gpus` and no GPU).")


class BodyModelConfig(Strict):
    """The body model every stage and the dataset use (``bodies.load_body``)."""

    name: Literal["anny", "smplx", "smplh"] = "anny"
    model_dir: str | None = Field(None, description="Folder (or .npz file) of the SMPL-X / SMPL-H model: SMPLX_NEUTRAL.npz etc., the official files under their licence (never downloaded). Required for smplx and smplh; unused for anny.")
    gender: Literal["neutral", "male", "female"] = Field("neutral", description="SMPL-X / SMPL-H model file to use.")
    num_betas: int = Field(10, ge=1, le=300, description="SMPL-X / SMPL-H shape parameters fitted (at most what the file has).")

    @model_validator(mode="after")
    def _needs_model_dir(self):
        if self.name != "anny" and not self.model_dir:
            raise ValueError(f"body_model.model_dir is required for {self.name!r}: the folder holding "
                             f"{self.name.upper()}_{self.gender.upper()}.npz")
        return self

    def load(self):
        """The configured body model (loaded once per process)."""
        from hahoi_batch.bodies import load_body

        return load_body(self.name, self.model_dir, self.gender, self.num_betas)


class Job(Strict):
    """A corpus conversion job."""

    name: str = Field("job", pattern=SEQUENCE_ID_PATTERN)
    corpus: Corpus
    output: str = Field(description="Dataset root to write (created; resumed when it holds this job's dataset): a directory or an fsspec URI (s3://bucket/prefix).")
    work_dir: str | None = Field(None, description="Content-addressed stage outputs; default <output>/.work (required when output is a URI). Must be shared storage on a cluster.")
    shard_size: int = Field(64, ge=1, le=100_000, description="Sequences per shard (by corpus order).")
    body_model: BodyModelConfig = BodyModelConfig()
    stages: Stages = Stages()
    retries: Retries = Retries()
    ray: RayConfig = RayConfig()
    progress_interval_s: float = Field(5.0, gt=0, description="Seconds between progress lines when not on a terminal.")
    previews: PreviewConfig = Field(PreviewConfig(), description="Per-sequence previews (MP4 + contact sheet) under <output>/previews, linked from report.html.")
    evaluate_against: str | None = Field(None, description="Ground-truth dataset to score the output against after conversion (benchmark jobs).")
    testing: Testing = Testing()

    @field_validator("output")
    @classmethod
    def _non_empty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must not be empty")
        return v

    @model_validator(mode="after")
    def _output_outside_corpus(self):
        entry = output_inside_corpus(self.output, self.corpus)
        if entry is not None:
            raise ValueError(f"output {self.output!r} lies inside corpus input {entry!r}; converted files would be read back as inputs")
        return self

    @model_validator(mode="after")
    def _work_dir_for_object_store(self):
        from hahoi_batch.storage import is_uri

        if is_uri(self.output) and self.work_dir is None:
            raise ValueError(f"output {self.output!r} is an object store: set work_dir to a directory every node can read "
                             "(stage outputs and scratch space are files)")
        if self.work_dir is not None and is_uri(self.work_dir):
            raise ValueError(f"work_dir {self.work_dir!r} must be a directory (local or shared storage), not a URI")
        return self

    @property
    def work_path(self) -> Path:
        return Path(self.work_dir) if self.work_dir else Path(self.output) / ".work"


def _resolve_paths(raw: dict, base: Path) -> dict:
    """Make the job file's relative paths relative to the job file's directory."""

    def fix(p):
        if not isinstance(p, str) or "://" in p or Path(p).is_absolute():
            return p
        return str((base / p).resolve())

    raw = dict(raw)
    if isinstance(raw.get("corpus"), dict) and isinstance(raw["corpus"].get("inputs"), list):
        raw["corpus"] = dict(raw["corpus"], inputs=[fix(p) for p in raw["corpus"]["inputs"]])
    for key in ("output", "work_dir", "evaluate_against"):
        if raw.get(key) is not None:
            raw[key] = fix(raw[key])
    if isinstance(raw.get("body_model"), dict) and raw["body_model"].get("model_dir") is not None:
        raw["body_model"] = dict(raw["body_model"], model_dir=fix(raw["body_model"]["model_dir"]))
    return raw


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        if e["type"] not in ("extra_forbidden", "missing") and "input" in e and not isinstance(e["input"], (dict, list)):
            msg += f" (found {e['input']!r})"
        lines.append(f"{source}: {loc}: {msg}")
    return "\n".join(lines)


def load_job(path: str | Path, overrides: dict | None = None) -> Job:
    """Load and validate a job file. Raises JobFileError with one line per problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise JobFileError(f"{path}: job file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JobFileError(f"{path}: cannot read job file ({e})") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise JobFileError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(raw, dict):
        raise JobFileError(f"{path}: expected a mapping of job settings at the top level, found {type(raw).__name__}")
    raw = _resolve_paths(raw, path.resolve().parent)
    for key, value in (overrides or {}).items():
        _set_dotted(raw, key, value)
    try:
        return Job.model_validate(raw)
    except ValidationError as e:
        raise JobFileError(format_validation_error(e, str(path))) from None


def _set_dotted(raw: dict, key: str, value) -> None:
    parts = key.split(".")
    d = raw
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


def dump_job(job: Job) -> str:
    """The resolved job as YAML, every default included."""
    return yaml.safe_dump(job.model_dump(mode="json"), sort_keys=False)


def describe_defaults(model: type[BaseModel] = Job, prefix: str = "") -> list[str]:
    """One line per setting with its default and description, for ``--print-config``."""
    lines = []
    for name, f in model.model_fields.items():
        key = f"{prefix}{name}"
        ann = f.annotation
        sub = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
        if sub is not None:
            lines.extend(describe_defaults(sub, key + "."))
            continue
        default = "(required)" if f.is_required() else repr(f.get_default(call_default_factory=True))
        lines.append(f"{key} = {default}" + (f"  # {f.description}" if f.description else ""))
    return lines

