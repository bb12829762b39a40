"""Synthetic source stage: a ``*.synth.json`` spec -> exact ground-truth kinematic sequence."""

from __future__ import annotations

from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.stages.base import Stage
from hahoi_batch.stages.ingest import Ingested
from hahoi_batch.stages.synth_config import SynthConfig
from hahoi_batch.structures import Sequence


def synthesize(item: Ingested, config: SynthConfig, body: BodyModel) -> Sequence:
    """Generate the sequence the spec describes. The object is the spec's primitive: a sidecar
    template is validated at ingest but not used, since the motion is planned around the primitive."""
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.video import InputError

    if body.name != "anny":  # the motion planner drives Anny's bones
        raise InputError(f"{item.uri}: synthetic sequences are generated with the 'anny' body model, "
                         f"not {body.name!r}; convert synthetic specs in a job with body_model.name: anny")
    seq = generate(SynthSpec.from_dict(item.synth), body)
    seq.sequence_id = item.sequence_id
    seq.source_uri = item.uri
    seq.source_sha256 = item.source_sha256
    return seq


def _run(inp) -> Sequence:
    """The stage's run (``stages.base.Stage``): the spec's sequence with its kinematic QC figures."""
    from hahoi_batch import __version__
    from hahoi_batch.stages.qc import kinematic_qc

    body = inp.body
    seq = synthesize(inp.load("ingest"), inp.config, body)
    seq.qc.update(kinematic_qc(seq.trajectories["kinematic"], seq.mesh, body, seq.fps))
    seq.code_version = __version__
    return seq


STAGE = Stage("synth", Sequence, _run, needs=("ingest",), applies=lambda kind: kind == "synth", config=SynthConfig,
              gives_sequence=True)
"""Synthetic specs: the exact kinematic sequence they describe."""
