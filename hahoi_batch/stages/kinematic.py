"""The kinematic stage of a video: tau0, the human anchor with the object that follows it.

The human stage's body and camera, the object stage's mesh and world track and contacts by
proximity (``stages.object.assemble_kinematic``) become the video's kinematic ``Sequence``, with
its frame rate from the decoded video and its QC figures. A synthetic input needs no such stage:
``synth`` gives its exact kinematics.
"""

from __future__ import annotations

from hahoi_batch import __version__
from hahoi_batch.stages.base import Stage, StageInput
from hahoi_batch.structures import Sequence


def tau0(inp: StageInput) -> Sequence:
    """The video's kinematic sequence from its ``ingest``, ``human`` and ``object`` outputs."""
    from hahoi_batch.stages.object import assemble_kinematic
    from hahoi_batch.stages.qc import kinematic_qc

    ingested, human, obj = inp.load("ingest"), inp.load("human"), inp.load("object")
    body = inp.body
    traj = assemble_kinematic(human, obj, body)
    fps = float(ingested.video.fps)
    seq = Sequence(sequence_id=ingested.sequence_id, fps=fps, source_uri=ingested.uri, source_sha256=ingested.source_sha256,
                   body_model=inp.job.body_model.name, mesh=obj.mesh, trajectories={"kinematic": traj}, code_version=__version__)
    seq.qc.update(kinematic_qc(traj, obj.mesh, body, fps))
    seq.qc["tracking_error"] = None  # no ground truth for a video
    return seq


STAGE = Stage("kinematic", Sequence, tau0, needs=("ingest", "human", "object"), applies=lambda kind: kind == "video",
              gives_sequence=True)
