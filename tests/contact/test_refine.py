"""The contact stage on perturbed synthetic ground truth: the object offset by a tracker-like
bias (2-5 cm, 5-15 degrees) and the fingers opened; refinement must cut penetration, bring the
ground truth's contact vertices onto the object and keep the object where it was seen. The
cylinder is the case where the correction used to wander along the held surface (``w_drift``)."""

import numpy as np
import pytest

from hahoi_batch.stages.contact_config import ContactConfig


@pytest.fixture(scope="module", params=["lift/box", "lift/cylinder"])
def refined(request):
    from hahoi_batch.bodies import load_body
    from hahoi_batch.stages.contact import refine_sequence
    from hahoi_batch.stages.qc import kinematic_qc
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.perturb import perturb

    body = load_body("anny")
    motion, obj = request.param.split("/")
    gt = generate(SynthSpec(seed=0, motion=motion, object=obj, frames=60), body)
    tau0 = perturb(gt, body, seed=1)
    tau0.qc.update(kinematic_qc(tau0.trajectories["kinematic"], tau0.mesh, body, tau0.fps))
    return body, gt, tau0, refine_sequence(tau0, body, ContactConfig(threads=1))


def test_refinement_keeps_tau0_as_coarse_and_reports_its_qc(refined):
    body, gt, tau0, seq = refined
    assert set(seq.trajectories) == {"kinematic", "coarse"}
    coarse = seq.trajectories["coarse"]
    assert coarse.kind == "coarse"
    np.testing.assert_array_equal(coarse.object.pos, tau0.trajectories["kinematic"].object.pos)
    for key in ("penetration_cm", "coarse_penetration_cm", "contact_distance_cm", "refine_body_change_cm",
                "refine_object_change_cm", "refine_object_rotation_deg", "contact_persistence"):
        assert seq.qc[key] is not None and np.isfinite(seq.qc[key]), key
    assert seq.qc["coarse_penetration_cm"] == pytest.approx(tau0.qc["penetration_cm"])
    kin = seq.trajectories["kinematic"]
    hands = [body.contact_parts.index(p) for p in ("left_hand", "right_hand")]
    assert kin.contacts[:, hands].any()


def test_penetration_drops_five_fold_and_ground_truth_contacts_close(refined):
    from hahoi_batch.contact.metrics import contact_distance_cm, ground_truth_contacts

    body, gt, tau0, seq = refined
    assert seq.qc["penetration_cm"] <= seq.qc["coarse_penetration_cm"] / 5
    contacts = ground_truth_contacts(body, gt.trajectories["kinematic"], gt.mesh)
    before = contact_distance_cm(body, seq.trajectories["coarse"], seq.mesh, contacts)
    after = contact_distance_cm(body, seq.trajectories["kinematic"], seq.mesh, contacts)
    assert after < 1.0 and after < before


def test_object_chamfer_no_worse_than_tau0(refined):
    from hahoi_batch.evaluate import evaluate_sequences

    body, gt, _, seq = refined
    coarse = evaluate_sequences(seq, gt, body, kind="coarse", samples=2000)
    kin = evaluate_sequences(seq, gt, body, kind="kinematic", samples=2000)
    assert kin.cd_o <= coarse.cd_o * 1.05
    assert kin.pen < coarse.pen / 5



@pytest.mark.slow
def test_a_long_lift_meets_the_three_criteria():
    """300 frames of a perturbed lift of a box (a long hold), all four stages: Pen down five-fold,
    the ground truth's contacts within 1 cm, CD-o no worse than tau0's plus 5%. Here tau0's error
    lies the other way along the viewing ray than at 60 frames, and the open fingers' penetration
    used to push the object further off (CD-o 5.3 -> 7.7 cm) before the rigid stages left the
    fingers out and stage 3 closed them at the hand rate (``fingers``, ``lr_hand``)."""
    from hahoi_batch.bodies import load_body
    from hahoi_batch.contact.metrics import contact_distance_cm, ground_truth_contacts
    from hahoi_batch.evaluate import evaluate_sequences
    from hahoi_batch.stages.contact import refine_sequence
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.perturb import perturb

    body = load_body("anny")
    gt = generate(SynthSpec(seed=0, motion="lift", object="box", frames=300), body)
    tau0 = perturb(gt, body, seed=1)
    seq = refine_sequence(tau0, body, ContactConfig(threads=1))
    coarse = evaluate_sequences(seq, gt, body, kind="coarse", samples=2000)
    kin = evaluate_sequences(seq, gt, body, kind="kinematic", samples=2000)
    assert kin.pen < coarse.pen / 5
    assert kin.cd_o <= coarse.cd_o * 1.05, (coarse.cd_o, kin.cd_o)
    contacts = ground_truth_contacts(body, gt.trajectories["kinematic"], gt.mesh)
    assert contact_distance_cm(body, seq.trajectories["kinematic"], seq.mesh, contacts) < 1.0
