"""The body-model interface every stage and writer uses.

A body model maps per-sequence shape parameters and per-frame joint rotations to world joint
positions and skinned vertices. Parameter counts, joint names and parents come from the model
itself, never from constants in calling code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np


@dataclass
class RestBody:
    """The body in its rest pose (all joint rotations identity, root at the origin).

    joints: (J, 3) rest joint positions [m] in the body frame (z-up).
    vertices: (V, 3) rest vertices [m].
    skin_indices: (V, K) int32 joint index of each skinning influence.
    skin_weights: (V, K) float32 skinning weights, rows sum to 1.
    """

    joints: np.ndarray
    vertices: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray


@dataclass
class PosedBody:
    """Forward kinematics over T frames.

    joints: (T, J, 3) world joint positions [m].
    joint_world_quat: (T, J, 4) world orientation of every joint frame, xyzw.
    vertices: (T, V, 3) world vertices [m], or None when not requested.
    hand_pos: (T, 2, 21, 3) left/right hand keypoints in MediaPipe order [m].
    """

    joints: np.ndarray
    joint_world_quat: np.ndarray
    vertices: np.ndarray | None
    hand_pos: np.ndarray


FIT_LANDMARKS = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
    "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel", "left_foot_index",
    "right_foot_index",
)
"""The 21 MediaPipe body landmarks a fit models, in MediaPipe order (no mouth, inner/outer eyes or
the pose model's hand points, which the hand landmarks cover better)."""


@dataclass(frozen=True)
class FitRig:
    """What the keypoint fitter (``fitting.skeleton``) needs of a body model beyond its tree.

    rest_points: shape (P,) -> (rest joints (J, 3), rest vertices (V, 3)) float64 [m], body frame
        (z-up, joint 0 at the origin), the same as ``rest`` but without rounding to float32.
    landmark_weights: (21, V) weights over rest vertices of each ``FIT_LANDMARKS`` point (a joint
        regressor row, a single vertex, ...); rows sum to 1.
    landmark_bones: (21,) joint that carries each landmark rigidly.
    hand_joints: (2, 21) joint of each MediaPipe hand point, left then right (wrist, then per finger
        thumb..pinky the three phalanx heads; each fingertip slot 4, 8, .. holds the last phalanx).
    tip_vertices: (2, 5) rest vertex of each fingertip (thumb..pinky), carried by the last phalanx.
    thighs, shins, upper_arms, forearms: (2,) joints, left then right (shins are hinges about
        their rest x axis, flexion positive).
    fingers: (F,) finger joints (a weaker pose prior); frozen: (Z,) joints held at rest.
    shape_low, shape_high: (P,) bounds of the shape parameters; shape_step: finite-difference step.
    """

    rest_points: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    landmark_weights: np.ndarray
    landmark_bones: np.ndarray
    hand_joints: np.ndarray
    tip_vertices: np.ndarray
    thighs: np.ndarray
    shins: np.ndarray
    upper_arms: np.ndarray
    forearms: np.ndarray
    fingers: np.ndarray
    frozen: np.ndarray
    shape_low: np.ndarray
    shape_high: np.ndarray
    shape_step: float = 0.02


@runtime_checkable
class BodyModel(Protocol):
    """What the pipeline needs of a body model (Anny by default, SMPL-X / SMPL-H via ``smplx``)."""

    name: str
    """Stable identifier written into the dataset (e.g. ``"anny"``)."""
    joint_names: tuple[str, ...]
    """(J,) joint names; joint 0 is the root."""
    parents: tuple[int, ...]
    """(J,) parent index per joint, -1 for the root; parents[j] < j."""
    shape_labels: tuple[str, ...]
    """(P,) names of the shape parameters."""
    contact_parts: tuple[str, ...]
    """(C,) body-part names used for per-frame contact flags."""
    faces: np.ndarray
    """(F, 3) int32 triangle indices of the skinned mesh."""

    def default_shape(self) -> np.ndarray:
        """(P,) shape of an average adult."""

    def rest(self, shape: np.ndarray) -> RestBody:
        """Rest-pose body for one shape (P,)."""

    def forward(
        self,
        shape: np.ndarray,
        root_pos: np.ndarray,
        joint_rot: np.ndarray,
        with_vertices: bool = False,
    ) -> PosedBody:
        """Pose the body. shape (P,), root_pos (T, 3) [m], joint_rot (T, J, 4) xyzw local
        rotations (entry 0 = root world rotation)."""

    def part_of_vertex(self) -> np.ndarray:
        """(V,) int index into ``contact_parts`` of each vertex (-1 for none)."""

    def part_of_joint(self) -> np.ndarray:
        """(J,) int index into ``contact_parts`` of each joint (-1 for none)."""

    def fit_rig(self) -> FitRig:
        """The landmark attachments and joint roles the keypoint fitter uses."""
