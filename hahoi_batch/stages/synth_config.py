"""Typed config of the synth stage (``stages.synth``); pydantic only, so the job file can name it."""

from __future__ import annotations

from hahoi_batch.configbase import StageConfig


class SynthConfig(StageConfig):
    """Synthetic source: turns ``*.synth.json`` specs into exact ground-truth sequences."""
