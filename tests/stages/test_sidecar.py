"""The sidecar's precomputed files: one table maps each to the stage that reads it."""

from __future__ import annotations

from hahoi_batch import schema
from hahoi_batch.stages.sidecar import PRECOMPUTED, precomputed_inputs


def test_every_precomputed_key_of_the_sidecar_schema_has_a_reader():
    keys = set(schema.json_schema("sidecar")["properties"]["precomputed"]["properties"])
    assert keys == set(PRECOMPUTED)


def test_the_human_stage_gets_keypoints_hands_and_body_parameters():
    doc = {"precomputed": {"keypoints": "/k.json", "mano": "/h.json", "smplx_params": "/p.npz", "masks": "/m"}}
    assert precomputed_inputs(doc, "human") == {"keypoints_file": "/k.json", "hands_file": "/h.json", "params_file": "/p.npz"}
    assert precomputed_inputs({}, "human") == {} and precomputed_inputs(doc, "object") == {}
