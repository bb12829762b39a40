"""The base classes of every typed config (job and stages), in a module of their own so that stage
config modules can import them without importing the job file's module."""

from __future__ import annotations

import hashlib
import json
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Resources(Strict):
    """Ray resources requested by one task of a stage."""

    num_cpus: float = Field(1.0, ge=0, description="CPUs per task.")
    num_gpus: float = Field(0.0, ge=0, description="GPU fraction per task (0.25 packs four tasks on a GPU).")
    memory_mb: int | None = Field(None, ge=1, description="Memory reservation per task [MiB]; None = no reservation.")


class StageConfig(Strict):
    """Options every stage has."""

    enabled: bool = True
    resources: Resources = Resources()

    scheduling_fields: ClassVar[frozenset[str]] = frozenset({"resources", "enabled"})
    """Fields that say how the stage is run, not what it computes (left out of ``params_hash``)."""

    def params_hash(self) -> str:
        """Hash of the stage's parameters (not its resources: they don't change results)."""
        params = self.model_dump(exclude=set(self.scheduling_fields), mode="json")
        return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()
