"""Typed config of the export step (``export.shard.write_shard``); pydantic only, so the job file
can name it without importing pyarrow or pxr."""

from __future__ import annotations

from hahoi_batch.configbase import Resources, StageConfig


class ExportConfig(StageConfig):
    """Shard assembly through the dataset contract."""

    resources: Resources = Resources(num_cpus=1.0)
