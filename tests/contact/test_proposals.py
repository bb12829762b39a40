"""Contact proposals from tau0's evidence and from a precomputed contact file."""

import json

import numpy as np
import pytest

from hahoi_batch.stages.contact_config import ContactConfig, ProposalConfig


@pytest.fixture(scope="module")
def lift():
    from hahoi_batch.bodies import load_body
    from hahoi_batch.geometry.sdf_grid import SDFGrid
    from hahoi_batch.synth.motion import SynthSpec, generate

    body = load_body("anny")
    seq = generate(SynthSpec(seed=0, motion="lift", object="box", frames=45), body)
    sdf = SDFGrid.from_mesh(seq.mesh.vertices, seq.mesh.faces, max_cells=32, margin=0.1)
    return body, seq, sdf


def test_body_regions_split_hands_into_palm_and_fingers(lift):
    from hahoi_batch.contact.proposals import body_regions

    body, _, _ = lift
    regions = body_regions(body)
    part = body.part_of_vertex()
    left_hand = np.flatnonzero(part == body.contact_parts.index("left_hand"))
    assert set(regions) >= {"left_palm", "left_fingers", "right_palm", "right_fingers", "chest", "left_foot"}
    np.testing.assert_array_equal(np.sort(np.concatenate([regions["left_palm"], regions["left_fingers"]])), left_hand)
    assert len(regions["left_fingers"]) > len(regions["left_palm"]) / 4


def test_evidence_proposes_both_hands_on_the_lifted_box_and_no_feet(lift):
    from hahoi_batch.contact.proposals import from_evidence

    body, seq, sdf = lift
    traj = seq.trajectories["kinematic"]
    props = from_evidence(body, traj, seq.mesh, sdf, seq.fps, ProposalConfig())
    regions = {r for s in props.segments for r in s.regions}
    assert {"left_palm", "right_palm"} <= regions and not {"left_foot", "right_foot"} & regions
    hands = body.contact_parts.index("left_hand"), body.contact_parts.index("right_hand")
    held = traj.contacts[:, hands].all(1)  # the ground truth's frames with both hands on the box
    assert props.frames(traj.num_frames)[held].mean() > 0.9
    from hahoi_batch.contact.proposals import to_object_frame

    b = traj.body
    for s in props.segments:
        assert 0 <= s.start < s.end <= traj.num_frames and len(s.body_vertices) and s.object_points.shape[1] == 3
        # the proposed skin layer touches: on the ground truth, its vertices lie near the surface
        mid = np.array([(s.start + s.end) // 2])
        v = body.forward(b.shape, b.root_pos[mid], b.joint_rot[mid], with_vertices=True).vertices[:, s.body_vertices]
        assert np.median(np.abs(sdf.query_reference(to_object_frame(v, traj, mid)))) < 0.03


def test_precomputed_parts_become_segments_and_bad_files_name_the_file(lift, tmp_path):
    from hahoi_batch.contact.proposals import from_precomputed
    from hahoi_batch.perception.precomputed_contacts import load_contacts
    from hahoi_batch.stages.contact import propose
    from hahoi_batch.video import InputError

    body, seq, sdf = lift
    traj = seq.trajectories["kinematic"]
    V = body.rest(body.default_shape()).vertices.shape[0]
    path = tmp_path / "contacts.json"
    path.write_text(json.dumps({"segments": [[20, 45]], "body_parts": [["left_hand", "right_hand"]]}))
    contacts = load_contacts(path, traj.num_frames, V, tuple(body.contact_parts))
    props = from_precomputed(contacts, body, traj, seq.mesh, sdf, ProposalConfig())
    [s] = props.segments
    assert (s.start, s.end) == (20, 45) and s.regions == ("left_hand", "right_hand") and props.source == str(path)
    part = body.part_of_vertex()[s.body_vertices]
    assert set(np.unique(part)) <= {body.contact_parts.index("left_hand"), body.contact_parts.index("right_hand")}
    same = propose(body, traj, seq.mesh, sdf, seq.fps, ContactConfig(), str(path))
    assert [(x.start, x.end) for x in same.segments] == [(20, 45)]
    evidence = propose(body, traj, seq.mesh, sdf, seq.fps, ContactConfig(source="evidence"), str(path))
    assert evidence.source == "evidence"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"segments": [[0, 999]], "body_parts": [["left_hand"]]}))
    with pytest.raises(InputError, match="bad.json"):
        propose(body, traj, seq.mesh, sdf, seq.fps, ContactConfig(), str(bad))
    with pytest.raises(InputError, match="precomputed.contacts"):
        propose(body, traj, seq.mesh, sdf, seq.fps, ContactConfig(source="precomputed"))


def test_defaults_are_the_papers_numbers():
    c = ContactConfig()
    assert (c.depth.iterations, c.depth.lr, c.depth.w_contact, c.depth.w_penetration, c.depth.w_temporal) == (100, 0.005, 50, 20, 3)
    o = c.object_pose
    assert (o.iterations, o.lr_trans, o.lr_rot, o.w_contact, o.w_penetration, o.w_temporal_trans, o.w_temporal_rot, o.w_anchor) == \
        (150, 0.003, 0.001, 50, 20, 3, 2, 1)
    assert (c.joint.iterations, c.joint.lr_body, c.joint.lr_trans, c.joint.lr_rot) == (300, 0.0005, 0.003, 0.001)
    assert (c.hands.iterations, c.hands.lr, c.hands.w_pca, c.hands.pca_components) == (200, 0.01, 3, 12)
