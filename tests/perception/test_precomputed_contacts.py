"""Precomputed contacts (InteractVLM-style): every variant of the format read from .npz and .json,
and every problem refused with an InputError naming the file and the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hahoi_batch.perception.precomputed_contacts import PrecomputedContacts, load_contacts
from hahoi_batch.video import InputError

T, V, VO = 100, 12, 8
PARTS = ("left_hand", "right_hand", "torso", "pelvis")


def _npz(tmp_path, name="c.npz", **arrays):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def _json(tmp_path, doc, name="c.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def _load(path, num_object_vertices=None, num_frames=T):
    return load_contacts(path, num_frames, V, PARTS, num_object_vertices)


def _refused(path, *words, **kw):
    """The InputError's message, checked to name the file and each of ``words``."""
    with pytest.raises(InputError) as e:
        _load(path, **kw)
    msg = str(e.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg
    return msg


def _prob(*hot_per_row, width=V):
    """(S, width) probabilities, 0.9 at each row's ``hot`` indices, 0.1 elsewhere."""
    p = np.full((len(hot_per_row), width), 0.1, np.float32)
    for s, hot in enumerate(hot_per_row):
        p[s, list(hot)] = 0.9
    return p


# --- variants -----------------------------------------------------------------------------------


def test_npz_per_vertex_with_segments_and_object_point_index(tmp_path):
    path = _npz(tmp_path, segments=np.array([[10, 40], [50, 90]]), body_contact=_prob([0, 3], [7]),
                object_contact=np.array([[0.1, 0, 0], [0.2, 0, 0], [0, 0.3, 0]], np.float64),
                object_contact_segment=np.array([0, 1, 0]))
    c = _load(path)
    assert isinstance(c, PrecomputedContacts) and len(c) == 2 and c.source == path
    np.testing.assert_array_equal(c.segments, [[10, 40], [50, 90]])
    assert [v.tolist() for v in c.body_vertices] == [[0, 3], [7]]
    assert c.body_parts is None and c.object_vertices is None and c.threshold == 0.5
    assert [p.shape for p in c.object_points] == [(2, 3), (1, 3)]
    assert c.object_points[0].dtype == np.float32
    np.testing.assert_allclose(c.object_points[0], [[0.1, 0, 0], [0, 0.3, 0]], atol=1e-7)
    np.testing.assert_allclose(c.object_points[1], [[0.2, 0, 0]], atol=1e-7)
    assert c.segment_at(9) == -1 and c.segment_at(10) == 0 and c.segment_at(39) == 0
    assert c.segment_at(40) == -1 and c.segment_at(50) == 1 and c.segment_at(89) == 1 and c.segment_at(90) == -1
    with pytest.raises(ValueError):  # read-only
        c.body_vertices[0][0] = 5


def test_json_per_vertex_without_segments_is_one_segment_over_the_video(tmp_path):
    row = [0.1] * V
    row[2], row[5] = 0.5, 0.49  # at the threshold counts, just below does not
    c = _load(_json(tmp_path, {"body_contact": row}))
    np.testing.assert_array_equal(c.segments, [[0, T]])
    assert [v.tolist() for v in c.body_vertices] == [[2]]
    assert c.object_points is None and c.object_vertices is None


def test_single_row_holds_for_every_segment_and_threshold_applies(tmp_path):
    p = np.linspace(0, 1, V)  # vertex i has probability i / (V - 1)
    c = _load(_npz(tmp_path, segments=np.array([[0, 5], [5, 9], [20, 30]]), body_contact=p, threshold=0.8))
    assert c.threshold == pytest.approx(0.8)
    expected = np.flatnonzero(p >= 0.8).tolist()
    assert expected and [v.tolist() for v in c.body_vertices] == [expected] * 3


def test_json_per_part_with_segments_and_object_points(tmp_path):
    doc = {"segments": [[10, 60], [80, 100]],
           "body_parts": [["left_hand", "right_hand", "left_hand"], ["right_hand"]],
           "object_contact": [[[0.03, 0.0, 0.1], [-0.03, 0.0, 0.1]], []]}
    c = _load(_json(tmp_path, doc))
    assert c.body_parts == (("left_hand", "right_hand"), ("right_hand",)) and c.body_vertices is None
    np.testing.assert_allclose(c.object_points[0], [[0.03, 0, 0.1], [-0.03, 0, 0.1]], atol=1e-7)
    assert c.object_points[1].shape == (0, 3)


def test_json_parts_for_all_segments(tmp_path):
    c = _load(_json(tmp_path, {"segments": [[0, 10], [20, 30]], "body_parts": ["torso"]}))
    assert c.body_parts == (("torso",), ("torso",))


def test_npz_per_part_padded_with_object_probabilities(tmp_path):
    path = _npz(tmp_path, segments=np.array([[0, 40], [40, 90]]),
                body_parts=np.array([["left_hand", "right_hand"], ["right_hand", ""]]),
                object_contact=_prob([1, 2], [6], width=VO))
    c = _load(path, num_object_vertices=VO)
    assert c.body_parts == (("left_hand", "right_hand"), ("right_hand",))
    assert [v.tolist() for v in c.object_vertices] == [[1, 2], [6]] and c.object_points is None


def test_npz_parts_1d_without_segments(tmp_path):
    c = _load(_npz(tmp_path, body_parts=np.array(["pelvis", "torso"])))
    np.testing.assert_array_equal(c.segments, [[0, T]])
    assert c.body_parts == (("pelvis", "torso"),)


def test_npz_object_points_per_segment_3d(tmp_path):
    pts = np.arange(2 * 3 * 3, dtype=np.float64).reshape(2, 3, 3) / 100
    c = _load(_npz(tmp_path, segments=np.array([[0, 10], [10, 20]]), body_contact=_prob([0], [1]), object_contact=pts))
    assert len(c.object_points) == 2
    np.testing.assert_allclose(c.object_points[1], pts[1], atol=1e-7)


def test_json_object_probabilities_single_row(tmp_path):
    obj = [0.0] * VO
    obj[4] = 0.95
    c = _load(_json(tmp_path, {"segments": [[0, 10], [30, 40]], "body_parts": ["right_hand"],
                               "object_contact": obj}), num_object_vertices=VO)
    assert [v.tolist() for v in c.object_vertices] == [[4], [4]]


def test_suffix_case_and_str_path(tmp_path):
    path = _json(tmp_path, {"body_parts": ["torso"]}, name="c.JSON")
    assert load_contacts(str(path), T, V, PARTS).body_parts == (("torso",),)


# --- errors -------------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    _refused(tmp_path / "none.npz", "not found")


def test_folder(tmp_path):
    (tmp_path / "d.json").mkdir()
    _refused(tmp_path / "d.json", "must be a file")


def test_unreadable_npz(tmp_path):
    path = tmp_path / "c.npz"
    path.write_bytes(b"not a zip archive")
    _refused(path, "not a readable .npz")


def test_bare_npy_named_npz(tmp_path):
    path = tmp_path / "c.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros(3))
    _refused(path, "not an .npz archive")


def test_object_array_in_npz_is_not_unpickled(tmp_path):
    path = _npz(tmp_path, body_parts=np.array([["torso"], ["torso", "pelvis"]], dtype=object))
    _refused(path, "not a readable .npz")


def test_invalid_json_and_not_an_object(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{body_contact: ", encoding="utf-8")
    _refused(bad, "not valid JSON")
    _refused(_json(tmp_path, [0.5] * V, name="list.json"), "expected a JSON object")


def test_pickle_and_unknown_type(tmp_path):
    for name, word in (("c.pkl", "pickle files are not read"), ("c.txt", "unknown contact file type")):
        path = tmp_path / name
        path.write_bytes(b"x")
        _refused(path, word)


def test_missing_body_keys_and_both(tmp_path):
    _refused(_json(tmp_path, {"segments": [[0, 10]]}), "missing 'body_contact'", "'body_parts'")
    _refused(_json(tmp_path, {"body_contact": [0.0] * V, "body_parts": ["torso"]}, name="both.json"), "not both")


def test_unknown_key(tmp_path):
    _refused(_json(tmp_path, {"body_parts": ["torso"], "treshold": 0.4}), "unknown key", "'treshold'", "threshold")


def test_body_vertex_count_mismatch_names_both_counts(tmp_path):
    msg = _refused(_npz(tmp_path, body_contact=np.zeros(6890, np.float32)), "6890", str(V), "job's body model")
    assert "body_parts" in msg


def test_body_contact_wrong_shape_and_rows(tmp_path):
    _refused(_npz(tmp_path, body_contact=np.zeros((1, 2, V))), "'body_contact' has shape (1, 2, 12)")
    _refused(_npz(tmp_path, "rows.npz", body_contact=np.zeros((2, V))), "2 rows", "one segment, over the whole video")
    _refused(_json(tmp_path, {"body_contact": [[0.1] * V, [0.1] * 3]}), "not a regular array")
    _refused(_json(tmp_path, {"body_contact": ["a"] * V}, name="s.json"), "must hold numbers")
    _refused(_json(tmp_path, {"body_contact": [0.1] * (V - 1) + [None]}, name="n.json"), "'body_contact'")


def test_probabilities_outside_unit_interval_or_not_finite(tmp_path):
    p = np.full(V, 0.2)
    p[3] = 2.5
    _refused(_npz(tmp_path, body_contact=p), "outside [0, 1]", "2.5")
    p[3] = np.nan
    _refused(_npz(tmp_path, "nan.npz", body_contact=p), "NaN or infinite")
    q = np.full(V, 0.2)
    q[0] = -0.1
    _refused(_json(tmp_path, {"body_contact": q.tolist()}), "outside [0, 1]")


@pytest.mark.parametrize("segments, words", [
    ([[0, 10], [90, 101]], ("segment 1 [90, 101)", "not within the video's 100 frames")),
    ([[-1, 10]], ("segment 0 [-1, 10)", "not within")),
    ([[10, 10]], ("segment 0 [10, 10)", "empty")),
    ([[20, 30], [0, 10]], ("not sorted", "segment 1 [0, 10)")),
    ([[0, 30], [20, 40]], ("segment 1 [20, 40) overlaps segment 0 [0, 30)",)),
    ([[0.0, 10.0]], ("integer",)),
    ([[0, 10, 20]], ("(S, 2)",)),
    ([], ("(S, 2)",)),
])
def test_bad_segments(tmp_path, segments, words):
    _refused(_json(tmp_path, {"segments": segments, "body_parts": ["torso"]}), *words)


def test_touching_segments_are_fine(tmp_path):
    c = _load(_json(tmp_path, {"segments": [[0, 50], [50, 100]], "body_parts": ["torso"]}))
    np.testing.assert_array_equal(c.segments, [[0, 50], [50, 100]])


def test_unknown_part_names_list_the_valid_ones(tmp_path):
    msg = _refused(_json(tmp_path, {"body_parts": [["left_hand"], ["right_palm"]], "segments": [[0, 5], [5, 9]]}),
                   "segment 1", "'right_palm'")
    assert all(p in msg for p in PARTS)


def test_bad_parts_structure(tmp_path):
    _refused(_json(tmp_path, {"body_parts": [["torso"], "pelvis"]}), "'body_parts' must be")
    _refused(_json(tmp_path, {"body_parts": [["torso"], ["pelvis"]]}, name="n.json"), "2 lists", "1")
    _refused(_npz(tmp_path, body_parts=np.zeros((1, 2))), "array of part names")


def test_object_vertex_count_mismatch(tmp_path):
    path = _npz(tmp_path, body_parts=np.array(["torso"]), object_contact=np.zeros(VO + 2, np.float32))
    _refused(path, "10 vertices", f"has {VO}", "object.template", num_object_vertices=VO)


def test_object_probabilities_need_the_template(tmp_path):
    path = _npz(tmp_path, body_parts=np.array(["torso"]), object_contact=np.zeros(VO, np.float32))
    _refused(path, "object.template", "contact points")


def test_object_probabilities_checked(tmp_path):
    path = _npz(tmp_path, body_parts=np.array(["torso"]), object_contact=np.full(VO, 1.5))
    _refused(path, "'object_contact'", "outside [0, 1]", num_object_vertices=VO)


def test_bad_object_points(tmp_path):
    seg = np.array([0, 0])
    _refused(_npz(tmp_path, body_parts=np.array(["torso"]), object_contact=np.zeros((2, 2)),
                  object_contact_segment=seg), "expected (N, 3) points")
    _refused(_npz(tmp_path, "idx.npz", body_parts=np.array(["torso"]), object_contact=np.zeros((2, 3)),
                  object_contact_segment=np.array([0, 1])), "names segment 1", "there are 1")
    _refused(_npz(tmp_path, "len.npz", body_parts=np.array(["torso"]), object_contact=np.zeros((2, 3)),
                  object_contact_segment=np.array([0])), "one per point")
    _refused(_npz(tmp_path, "flat.npz", body_parts=np.array(["torso"]), object_contact=np.zeros((4, 3))),
             "per segment", "object_contact_segment")
    _refused(_npz(tmp_path, "alone.npz", body_parts=np.array(["torso"]), object_contact_segment=seg),
             "without 'object_contact'")
    _refused(_json(tmp_path, {"body_parts": ["torso"], "object_contact": [[[0, 0, float("nan")]]]}),
             "segment 0", "NaN or infinite")
    _refused(_json(tmp_path, {"segments": [[0, 5], [5, 9]], "body_parts": ["torso"],
                              "object_contact": [[[0, 0, 0.1]]]}, name="rows.json"),
             "1 point lists", "one per segment: 2")
    _refused(_json(tmp_path, {"body_parts": ["torso"], "object_contact": [[[0, 0]]]}, name="xy.json"),
             "segment 0", "(N, 3)")


def test_bad_threshold(tmp_path):
    for name, t, word in (("a.json", 0.0, "(0, 1]"), ("b.json", 1.5, "(0, 1]"), ("c.json", [0.5, 0.6], "one number"),
                          ("d.json", "high", "must hold numbers"), ("e.json", True, "must hold numbers")):
        _refused(_json(tmp_path, {"body_parts": ["torso"], "threshold": t}, name=name), "'threshold'", word)
