"""Which stage reads which of a sidecar's ``precomputed.*`` files, under which argument.

The sidecar (``schemas/hahoi-v1/sidecar.schema.json``) may name files made by other tools; this
table is the one place that maps them to the stage entry points, so the job graph and the
single-stage commands (``hahoi-batch human`` / ``object``) read the same files.
"""

from __future__ import annotations

PRECOMPUTED: dict[str, tuple[str, str]] = {
    # key: (stage, what reads it)
    "keypoints": ("human", "keypoints_file"),  # COCO-WholeBody keypoints (perception.precomputed)
    "mano": ("human", "hands_file"),  # HaMeR-style hands (perception.precomputed_hands)
    "smplx_params": ("human", "params_file"),  # world-grounded SMPL-X parameters (perception.precomputed_body)
    "object_mesh": ("object", "sidecar"),  # image-to-3D mesh (stages.object.canonical_mesh)
    "masks": ("object", "sidecar"),  # object masks (perception.object_masks)
    "depth": ("object", "sidecar"),  # relative depth maps (fitting.depth)
    "object_poses": ("object", "sidecar"),  # camera_from_object poses (perception.precomputed_object)
    "contacts": ("contact", "contacts_file"),  # InteractVLM-style contacts (perception.precomputed_contacts)
}
"""``precomputed`` key -> (stage, argument of the stage's entry point, or "sidecar": the stage
reads it from the sidecar it is given)."""


def precomputed_inputs(sidecar: dict, stage: str) -> dict[str, str]:
    """The keyword arguments of ``stage``'s entry point that ``sidecar``'s precomputed files fill
    (paths as the sidecar reader resolved them), e.g. ``{"keypoints_file": ...}`` for "human"."""
    pre = sidecar.get("precomputed") or {}
    return {arg: pre[key] for key, (st, arg) in PRECOMPUTED.items() if st == stage and arg != "sidecar" and pre.get(key)}
