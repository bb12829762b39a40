"""Hand-pose priors: the grasp taxonomy (size, mirror symmetry, flexion towards the palm on Anny
and the synthetic SMPL-X hand), its 12-component PCA (reconstruction error, orthonormality,
encode / decode), MANO's components from a model file (axes, order, errors naming the file)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch

from hahoi_batch.bodies import hand_prior as hp
from hahoi_batch.bodies.hand_prior import HandPrior, grasp_taxonomy, hand_priors
from hahoi_batch.bodies.smplx_body import C
from hahoi_batch.geometry import rotations as rot

FAMILIES = ("flat_", "power_", "precision_pinch", "precision_tripod", "precision_4finger",
            "lateral_", "hook_")


@pytest.fixture(scope="module")
def anny_taxonomy(anny):
    return grasp_taxonomy(anny)


@pytest.fixture(scope="module")
def anny_priors(anny):
    return hand_priors(anny)


def _posed_hands(body, taxonomy, priors, names):
    """(N, 2, 21, 3) MediaPipe hand points of the named taxonomy poses (both hands)."""
    joint_rot = rot.identity(len(names), len(body.joint_names))
    for s, prior in enumerate(priors):
        joint_rot[:, prior.joints] = rot.from_axis_angle(np.stack([taxonomy[n][s] for n in names]))
    return body.forward(body.default_shape(), np.zeros((len(names), 3)), joint_rot).hand_pos


def _tip_distances(hands):
    """(N, 2, 5) distance [m] of each fingertip from the palm centre (wrist and 4 knuckles)."""
    centre = hands[:, :, [0, 5, 9, 13, 17]].mean(axis=2, keepdims=True)
    return np.linalg.norm(hands[:, :, 4::4] - centre, axis=-1)


def _mirror(axis_angle):
    """Axis-angle rotations mirrored through the body's x = 0 plane (left <-> right)."""
    return axis_angle * np.array([1.0, -1.0, -1.0])


# --- taxonomy --------------------------------------------------------------------------------


def test_taxonomy_size_families_and_determinism(anny, anny_taxonomy):
    assert 40 <= len(anny_taxonomy) <= 80
    for family in FAMILIES:
        assert any(name.startswith(family) for name in anny_taxonomy), family
    for name, pose in anny_taxonomy.items():
        assert pose.shape == (2, 15, 3) and np.all(np.isfinite(pose)), name
        assert np.linalg.norm(pose, axis=-1).max() < np.pi, name
    fresh = hp._taxonomy.__wrapped__(anny)  # built again, not from the cache
    assert list(fresh) == list(anny_taxonomy)
    for name in fresh:
        np.testing.assert_array_equal(fresh[name], anny_taxonomy[name])


def test_taxonomy_left_right_mirror(anny_taxonomy):
    # Anny is left/right symmetric: each left pose mirrored is the right pose
    for name, pose in anny_taxonomy.items():
        np.testing.assert_allclose(_mirror(pose[0]), pose[1], atol=1e-3, err_msg=name)


def test_power_grasps_close_fingertips_towards_palm_anny(anny, anny_taxonomy, anny_priors):
    power = [n for n in anny_taxonomy if n.startswith("power_cylindrical")]
    flat = [n for n in anny_taxonomy if n.startswith("flat_")]
    dist = _tip_distances(_posed_hands(anny, anny_taxonomy, anny_priors, power + flat))
    # every fingertip of every cylindrical grasp, on both hands, nearer than in any open pose
    assert np.all(dist[: len(power)].max(axis=0) < dist[len(power):].min(axis=0) - 0.005)
    fist = dist[power.index("power_cylindrical_c100")]
    assert np.all(fist[:, 1:] < 0.04)  # a fist: finger tips within 4 cm of the palm centre


def _palm_side_heights(body, taxonomy, priors, names):
    """(N, 2, 4) height [m] of the index..pinky tips above the plane of the wrist and the index /
    pinky knuckles, positive on the palm side, told apart by the rest thumb tip, which lies in
    front of the palm (independent of the module's palm normal)."""
    rest = body.forward(body.default_shape(), np.zeros((1, 3)),
                        rot.identity(1, len(body.joint_names))).hand_pos[0]
    hands = _posed_hands(body, taxonomy, priors, names)
    heights = []
    for s in range(2):
        wrist = rest[s, 0]
        normal = np.cross(rest[s, 5] - wrist, rest[s, 17] - wrist)
        normal *= np.sign((rest[s, 4] - wrist) @ normal) / np.linalg.norm(normal)
        heights.append((hands[:, s, 8::4] - wrist) @ normal)
    return np.stack(heights, axis=1)


@pytest.mark.parametrize("body_name", ["anny", "smplx_body"])
def test_flexion_curls_towards_the_palm(request, body_name):
    body = request.getfixturevalue(body_name)
    names = ["flat_spread00_thumb_in", "hook_m00_c100", "power_cylindrical_c100"]
    height = _palm_side_heights(body, grasp_taxonomy(body), hand_priors(body), names)
    assert np.all(height[1] > height[0] + 0.02)  # hooked fingers cross in front of the palm
    assert np.all(height[2] > height[0] + 0.008)  # a fist's tips rest on the palm
    assert np.all(height[2] > 0.005)
    for side in ("left", "right"):  # the module's palm normal points to that side too
        geom = hp._hand_geometry(body, side)
        thumb_tip = geom.points[0, 3]
        assert (thumb_tip - geom.wrist) @ geom.n > 0.01, side


def test_taxonomy_on_smplx_naming(smplx_body):
    taxonomy = grasp_taxonomy(smplx_body)
    priors = hand_priors(smplx_body, model_file=None)
    names = ["power_cylindrical_c100", "flat_spread00_thumb_in"]
    dist = _tip_distances(_posed_hands(smplx_body, taxonomy, priors, names))
    assert np.all(dist[0] < dist[1])
    for name, pose in taxonomy.items():
        np.testing.assert_allclose(_mirror(pose[0]), pose[1], atol=1e-3, err_msg=name)


def test_unknown_naming_is_refused():
    class Odd:
        joint_names = ("root", "hand_l", "hand_r")

    with pytest.raises(ValueError, match="unknown finger joint naming.*finger2-1.L.*left_index1"):
        grasp_taxonomy(Odd())
    with pytest.raises(ValueError, match="unknown finger joint naming"):
        hand_priors(Odd())


# --- PCA prior -------------------------------------------------------------------------------


def test_defaults_and_layout(anny, anny_priors):
    assert inspect.signature(hand_priors).parameters["num_components"].default == 12
    left, right = anny_priors
    names = anny.joint_names
    assert (left.side, right.side) == ("left", "right")
    assert [names[j] for j in left.joints[:3]] == ["finger1-1.L", "finger1-2.L", "finger1-3.L"]
    assert names[right.joints[-1]] == "finger5-3.R"
    for prior in anny_priors:
        assert prior.source == "grasp-taxonomy"
        assert prior.components.shape == (12, 45) and prior.mean.shape == (45,)
        assert np.all(prior.stdev >= hp.MIN_STDEV) and np.all(np.diff(prior.stdev) <= 1e-12)
        assert not prior.components.flags.writeable


def test_reconstruction_error_12_components(anny_taxonomy, anny_priors):
    """Measured: RMS 0.014 rad per joint, largest joint 0.073 rad (both hands)."""
    poses = np.stack(list(anny_taxonomy.values()))
    for s, prior in enumerate(anny_priors):
        x = poses[:, s]
        recon = prior.decode(torch.as_tensor(prior.encode(x))).numpy()
        err = np.linalg.norm(recon - x, axis=-1)
        assert np.sqrt(np.mean(err**2)) < 0.025
        assert err.max() < 0.15


def test_components_orthonormal(anny_priors):
    for prior in anny_priors:
        np.testing.assert_allclose(prior.components @ prior.components.T, np.eye(12), atol=1e-10)


def test_encode_decode(anny_priors):
    prior = anny_priors[0]
    x = np.random.default_rng(0).normal(0.0, 0.3, (4, 3, 15, 3))
    coeffs = prior.encode(x)
    assert coeffs.shape == (4, 3, 12)
    flat = x.reshape(4, 3, 45) - prior.mean
    projection = prior.mean + flat @ prior.components.T @ prior.components
    decoded = prior.decode(torch.as_tensor(coeffs)).numpy()
    np.testing.assert_allclose(decoded, projection.reshape(4, 3, 15, 3), atol=1e-10)
    np.testing.assert_allclose(prior.decode(torch.zeros(12, dtype=torch.float64)).numpy(),
                               prior.mean.reshape(15, 3), atol=1e-12)
    # differentiable: d/dc sum(decode(c) * w) = components @ w
    w = torch.as_tensor(np.random.default_rng(1).normal(size=(15, 3)))
    c = torch.zeros(12, dtype=torch.float64, requires_grad=True)
    (prior.decode(c) * w).sum().backward()
    np.testing.assert_allclose(c.grad.numpy(), prior.components @ w.numpy().reshape(-1),
                               atol=1e-10)
    assert prior.decode(torch.zeros(2, 12)).dtype == torch.float32
    with pytest.raises(ValueError, match=r"\(\.\.\., 15, 3\)"):
        prior.encode(np.zeros((15, 2)))


def test_num_components_checked(anny):
    left, _ = hand_priors(anny, num_components=4)
    assert left.components.shape == (4, 45)
    for bad in (0, 46):
        with pytest.raises(ValueError, match="num_components"):
            hand_priors(anny, num_components=bad)
    with pytest.raises(ValueError, match="do not fit"):
        HandPrior("left", np.arange(15), np.zeros(45), np.zeros((3, 44)), np.ones(3), "mano")


# --- MANO components from a model file -------------------------------------------------------


def _mano_arrays(seed=0, coeffs=False):
    rng = np.random.default_rng(seed)
    arrays = {}
    for s in "lr":
        arrays[f"hands_components{s}"] = np.linalg.qr(rng.normal(size=(45, 45)))[0].T
        arrays[f"hands_mean{s}"] = rng.normal(0.0, 0.1, 45)
        if coeffs:
            arrays[f"hands_coeffs{s}"] = rng.normal(0.0, 1.0, (200, 45)) * np.linspace(2, 0.1, 45)
    return arrays


def test_mano_components_from_file(tmp_path, smplx_body):
    arrays = _mano_arrays(seed=3)
    path = tmp_path / "mano.npz"
    np.savez(path, **arrays)
    priors = hand_priors(smplx_body, model_file=str(path))
    names = smplx_body.joint_names
    for s, prior in zip("lr", priors):
        side = {"l": "left", "r": "right"}[s]
        assert prior.source == "mano" and prior.side == side
        assert [names[j] for j in prior.joints[:4]] == [f"{side}_index1", f"{side}_index2",
                                                       f"{side}_index3", f"{side}_middle1"]
        assert [names[j] for j in prior.joints[-3:]] == [f"{side}_thumb{k}" for k in (1, 2, 3)]
        # the first 12 rows, each joint's axis-angle turned by C into the body frame
        want = (arrays[f"hands_components{s}"][:12].reshape(12, 15, 3) @ C.T).reshape(12, 45)
        np.testing.assert_allclose(prior.components, want, atol=1e-12)
        np.testing.assert_allclose(prior.mean, (arrays[f"hands_mean{s}"].reshape(15, 3) @ C.T)
                                   .reshape(45), atol=1e-12)
        np.testing.assert_allclose(prior.components @ prior.components.T, np.eye(12), atol=1e-10)
        assert np.all(prior.stdev >= hp.MIN_STDEV)

        # decoded poses are the rotations SmplxBody gives MANO's SMPL-axis hand pose
        coeffs = np.random.default_rng(4).normal(0.0, 1.0, (3, 12))
        smpl_pose = arrays[f"hands_mean{s}"] + coeffs @ arrays[f"hands_components{s}"][:12]
        poses = {names[j]: smpl_pose[:, 3 * i: 3 * i + 3] for i, j in enumerate(prior.joints)}
        _, _, joint_rot = smplx_body.from_smpl_params(np.zeros(1), np.zeros((3, 3)),
                                                      np.zeros((3, 3)), poses)
        ours = rot.from_axis_angle(prior.decode(torch.as_tensor(coeffs)).numpy())
        assert rot.angle_between(joint_rot[:, prior.joints], ours).max() < 1e-6


def test_mano_stdev_from_training_coefficients(tmp_path, smplx_body):
    arrays = _mano_arrays(seed=5, coeffs=True)
    np.savez(tmp_path / "mano.npz", **arrays)
    left, right = hand_priors(smplx_body, num_components=6, model_file=tmp_path / "mano.npz")
    np.testing.assert_allclose(left.stdev, arrays["hands_coeffsl"][:, :6].std(0, ddof=1))
    np.testing.assert_allclose(right.stdev, arrays["hands_coeffsr"][:, :6].std(0, ddof=1))


def test_mano_default_is_the_body_file(smplx_body):
    left, right = hand_priors(smplx_body)
    assert left.source == right.source == "mano"
    with np.load(smplx_body.source) as data:
        first = (data["hands_componentsl"][:12].reshape(12, 15, 3) @ C.T).reshape(12, 45)
    np.testing.assert_allclose(left.components, first, atol=1e-12)


def test_file_without_mano_falls_back_to_taxonomy(tmp_path, smplx_body):
    np.savez(tmp_path / "plain.npz", v_template=np.zeros((4, 3)))
    left, right = hand_priors(smplx_body, model_file=tmp_path / "plain.npz")
    assert left.source == right.source == "grasp-taxonomy"


def test_bad_model_files_named(tmp_path, smplx_body, anny):
    missing = tmp_path / "nowhere.npz"
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        hand_priors(smplx_body, model_file=missing)
    text = tmp_path / "text.npz"
    text.write_text("not an archive")
    with pytest.raises(ValueError, match=r"text\.npz.*not a readable"):
        hand_priors(smplx_body, model_file=text)
    arrays = _mano_arrays()
    for key, value in (("hands_componentsl", arrays["hands_componentsl"][:, :44]),
                       ("hands_meanr", np.zeros(44)),
                       ("hands_componentsr", arrays["hands_componentsr"][:10])):
        path = tmp_path / f"bad_{key}.npz"
        np.savez(path, **dict(arrays, **{key: value}))
        with pytest.raises(ValueError, match=rf"bad_{key}\.npz.*{key} has shape"):
            hand_priors(smplx_body, model_file=path)
    partial = tmp_path / "partial.npz"
    np.savez(partial, hands_componentsl=arrays["hands_componentsl"])
    with pytest.raises(ValueError, match=r"partial\.npz.*but not.*hands_meanl"):
        hand_priors(smplx_body, model_file=partial)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **dict(arrays, hands_meanl=np.array([{"a": 1}], dtype=object)))
    with pytest.raises(ValueError, match=r"pickled\.npz.*'hands_meanl' is not a numeric"):
        hand_priors(smplx_body, model_file=pickled)
    good = tmp_path / "good.npz"
    np.savez(good, **arrays)
    with pytest.raises(ValueError, match=r"good\.npz.*SMPL finger joints"):
        hand_priors(anny, model_file=good)
