"""Shared fixtures: the Anny body model and a small synthetic dataset written once per session."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "samples"


@pytest.fixture(scope="session")
def anny():
    from hahoi_batch.bodies import load_body

    return load_body("anny")


@pytest.fixture(scope="session")
def smplx_model_dir(tmp_path_factory) -> Path:
    """A folder with a synthetic SMPL-X model file (``synth.smplx_model``: not the licensed model)."""
    from hahoi_batch.synth.smplx_model import write_smplx_model

    root = tmp_path_factory.mktemp("smplx_model")
    write_smplx_model(root / "SMPLX_NEUTRAL.npz", kind="smplx", seed=0)
    return root


@pytest.fixture(scope="session")
def smplx_body(smplx_model_dir):
    from hahoi_batch.bodies import load_body

    return load_body("smplx", str(smplx_model_dir))


@pytest.fixture(scope="session")
def synth_sequences(anny):
    """Three short ground-truth sequences (lift/box, carry/cylinder, sit/chair)."""
    from hahoi_batch.synth.motion import SynthSpec, generate

    specs = [
        {"seed": 1, "motion": "lift", "object": "box", "frames": 24},
        {"seed": 2, "motion": "carry", "object": "cylinder", "frames": 20},
        {"seed": 3, "motion": "sit", "object": "chair", "frames": 16},
    ]
    seqs = []
    for spec in specs:
        seq = generate(SynthSpec.from_dict(spec), anny)
        seq.source_uri = f"synth://{seq.sequence_id}"
        seq.source_sha256 = "0" * 64
        seq.config_hash = "test"
        seq.code_version = "test"
        seqs.append(seq)
    return sorted(seqs, key=lambda s: s.sequence_id)


@pytest.fixture(scope="session")
def dataset_root(tmp_path_factory, anny, synth_sequences):
    """A dataset with two shards (2 + 1 sequences), written once; copy it before changing it."""
    from hahoi_batch.export.shard import DatasetWriter

    root = tmp_path_factory.mktemp("dataset") / "ds"
    writer = DatasetWriter.create(root, anny, shard_size=2)
    with writer.shard(0) as shard:
        for seq in synth_sequences[:2]:
            shard.add(seq)
    with writer.shard(1) as shard:
        shard.add(synth_sequences[2])
    return root


@pytest.fixture
def dataset_copy(tmp_path, dataset_root):
    dst = tmp_path / "ds"
    shutil.copytree(dataset_root, dst)
    return dst
