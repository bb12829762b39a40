"""Rotational symmetries and the cube group (``geometry/symmetry.py``)."""

from __future__ import annotations

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.render import box_mesh
from hahoi_batch.geometry.symmetry import cube_rotations, rotation_error_deg, symmetries


def test_cube_rotations_permute_and_flip_the_axes():
    q = cube_rotations()
    assert q.shape == (24, 4) and np.allclose(q[0], [0, 0, 0, 1])
    m = rot.to_matrix(q)
    assert np.allclose(np.abs(m).sum(1), 1) and np.allclose(np.abs(m).sum(2), 1)  # signed permutations
    assert np.allclose(np.linalg.det(m), 1)
    assert len({tuple(np.round(x, 6)) for x in m.reshape(24, 9)}) == 24


def test_a_box_is_symmetric_under_its_half_turns_only():
    v, f = box_mesh([0.2, 0.15, 0.1])
    sym = symmetries(v, f)
    halves = rot.from_axis_angle(np.pi * np.eye(3))
    quarter = rot.from_axis_angle(np.array([[0.0, 0.0, np.pi / 2]]))
    for q in halves:  # each half turn is found, and an error of 0 under it
        assert rot.angle_between(np.broadcast_to(q, sym.shape), sym).min() < np.deg2rad(5)
        assert rotation_error_deg(q[None], rot.identity(1), sym)[0] < 5
    assert rotation_error_deg(quarter, rot.identity(1), sym)[0] > 80  # its sides differ: no quarter turn
