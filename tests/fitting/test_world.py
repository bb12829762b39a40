"""The world frame of a static-camera fit: stance detection and which ground tilt is trusted."""

from __future__ import annotations

import numpy as np

from hahoi_batch.fitting.skeleton import POINT
from hahoi_batch.fitting.world import FOOT_POINTS, WorldConfig, estimate_world, foot_speed


def test_foot_speed_sees_through_frame_jitter():
    """A planted foot with 1.5 cm of jitter a frame reads as moving between neighbouring frames and
    as still over the 0.2 s window; a foot sliding at 0.5 m/s reads as 0.5 m/s."""
    rng = np.random.default_rng(0)
    T, fps = 90, 30.0
    still = rng.normal(0.0, 0.015, (T, 1, 3))
    slide = np.zeros((T, 1, 3))
    slide[:, 0, 0] = 0.5 * np.arange(T) / fps
    assert np.median(foot_speed(still, fps, 0.0)) > 0.25  # neighbouring frames: above the stance speed
    assert np.median(foot_speed(still, fps, 0.2)) < 0.25
    assert np.allclose(foot_speed(slide, fps, 0.2), 0.5)
    assert np.allclose(foot_speed(slide, fps, 0.0), 0.5)
    assert foot_speed(slide[:1], fps, 0.2).shape == (1, 1)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between unit vectors [deg]."""
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _standing(T: int, up: np.ndarray, centre: np.ndarray, lean: np.ndarray):
    """Body points of a person standing at ``centre`` whose shoulders lean off ``up`` by ``lean``."""
    points = np.zeros((T, 21, 3))
    points[:, [POINT["left_shoulder"], POINT["right_shoulder"]]] = centre + 1.4 * (up + lean)
    points[:, [POINT["left_ankle"], POINT["right_ankle"]]] = centre + 0.1 * up
    return points, np.tile(centre + 0.95 * up, (T, 1))


def _floor_axes(up: np.ndarray):
    u = np.array([1.0, 0.0, 0.0])
    return u, np.cross(up, u)


def test_a_person_shifting_in_place_gets_the_floor_tilt_not_the_lean():
    """Feet planted over a 0.45 m patch of a floor tilted 10 degrees towards the camera, and a body
    that leans 7 degrees: the floor's normal is up (the body's lean would be 7 degrees off)."""
    rng = np.random.default_rng(1)
    T = 90
    a = np.deg2rad(10)
    up = np.array([0.0, -np.cos(a), -np.sin(a)])
    u, v = _floor_axes(up)
    centre = np.array([0.0, 1.4, 3.6])
    lean = np.tan(np.deg2rad(7)) * v
    points, pelvis = _standing(T, up, centre, lean)
    for k in range(4):
        steps = rng.uniform(-0.225, 0.225, (T // 15, 2)).repeat(15, axis=0)
        points[:, FOOT_POINTS[k]] = centre + steps[:, :1] * u + steps[:, 1:] * v
    frame = estimate_world(points, pelvis, np.ones(T, bool), 30.0, np.zeros(4), WorldConfig())
    assert frame.up_source == "ground"
    assert _angle(frame.rotation[2], up) < 1.0


def test_feet_at_two_heights_fall_back_to_the_body():
    """A seated person's feet: half the stance points on the floor, half on a footrest 0.3 m up
    and tilted 25 degrees. No plane explains 80% of them, so the body's up is used."""
    rng = np.random.default_rng(2)
    T = 90
    up = np.array([0.0, -1.0, 0.0])
    u, v = _floor_axes(up)
    centre = np.array([0.0, 1.4, 3.6])
    points, pelvis = _standing(T, up, centre, np.zeros(3))
    b = np.deg2rad(25)
    rest_up = np.cos(b) * up + np.sin(b) * v
    rest_v = np.cross(rest_up, u)
    for k in range(4):
        steps = rng.uniform(-0.4, 0.4, (T // 15, 2)).repeat(15, axis=0)
        if k < 2:
            points[:, FOOT_POINTS[k]] = centre + steps[:, :1] * u + steps[:, 1:] * v
        else:
            points[:, FOOT_POINTS[k]] = centre + 0.3 * up + steps[:, :1] * u + steps[:, 1:] * rest_v
    frame = estimate_world(points, pelvis, np.ones(T, bool), 30.0, np.zeros(4), WorldConfig())
    assert frame.up_source == "body"
    assert _angle(frame.rotation[2], up) < 1.0
    # without the share guard the same points give a plane through one of the two levels
    loose = estimate_world(points, pelvis, np.ones(T, bool), 30.0, np.zeros(4), WorldConfig(min_inlier_share=0.0))
    assert loose.up_source == "ground"
