"""The per-sequence stage graph: every stage's declaration, in the order they run.

A new stage is a module with its config and its ``Stage`` declaration, a field for its config in
``config.Stages`` and an entry here; the runner needs no change. Imported by the runner only
(it loads every stage module, so the job-file path never imports it).
"""

from __future__ import annotations

from hahoi_batch.stages import contact, human, ingest, kinematic, object as object_stage, synth
from hahoi_batch.stages.base import Stage, check_graph
from hahoi_batch.stages.physics import stage as physics

GRAPH: tuple[Stage, ...] = (
    ingest.STAGE,  # read and check the input (video decode, sidecar, spec)
    synth.STAGE,  # synthetic specs: exact kinematics
    human.STAGE,  # videos: the human anchor
    object_stage.STAGE,  # videos: the object, relative to the human
    kinematic.STAGE,  # videos: tau0
    contact.STAGE,  # videos: tau*, contact-refined (tau0 kept as the coarse trajectory)
    physics.STAGE,  # tau_phys, batched across sequences
)
check_graph(GRAPH)
