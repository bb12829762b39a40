"""Kinematic synthetic source: seeded human-object sequences with exact ground truth.

A ``*.synth.json`` spec (schema ``synth``) names a seed, a motion (``lift``, ``carry``, ``push``,
``sit``, ``pull``: walk backwards dragging the object) and an object (``box``, ``chair``,
``cylinder``, ``cart``: pushed or pulled only). ``generate`` turns it into a ``Sequence`` whose
``kinematic`` trajectory is ground truth: Anny body motion, the object's 6-DoF pose,
per-body-part contact flags and a static pinhole camera.

How a motion is built:

* A **plan** holds per-frame, low-dimensional channels: feet (ankle targets and yaw, from a
  footstep sequence), pelvis height / pitch / heading, spine lean, neck pitch and, per arm, the
  directions of the upper arm and forearm and the hand frame (finger direction, palm normal) in the
  torso frame. Channels are keyframed and interpolated with a minimum-jerk ease.
* ``_compose`` turns a plan into joint rotations: analytic two-link leg IK (feet planted flat on
  the floor; the pelvis is lowered where a leg would over-stretch), arm rotations from the
  directions (elbow as a hinge of the rest pose's elbow plane), the hand orientation split into a
  forearm twist and a wrist rotation.
* The object is a union of primitives (boxes, cylinders; a chair = seat + backrest + 4 legs, a
  cart = basket + 4 wheels + 2 posts + handle bar), sized from the body: its width is the
  distance between the palms at grasp time, so the palms touch its sides (a pushed box, chair or
  cart is wider than the hands, their palms on its back or on the cart's handle bar). It rests
  on the floor until grasped, then moves rigidly with a frame built from the two palms (or, when
  pushed or pulled, slides along the floor with the pelvis).
* Contacts are geometric: a body part touches the object when one of its (subsampled) vertices is
  within ``CONTACT_DISTANCE`` of the object surface (analytic signed distance of the primitives).

Body conventions are those of ``hahoi_batch.bodies.anny``: in the rest frame the body faces -y,
its left is +x, up is +z; ``yaw`` rotates the body about +z. Units: metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import trimesh

from hahoi_batch import schema
from hahoi_batch.bodies.anny import AnnyBody
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import (
    TRACKER_MODES,
    BodyTrack,
    Camera,
    ObjectMesh,
    ObjectTrack,
    Sequence,
    Trajectory,
)

MOTIONS = ("lift", "carry", "push", "sit", "pull")  # generate seeds with the index: append only
OBJECTS = ("box", "chair", "cylinder", "cart")  # generate seeds with the index: append only
CART_MOTIONS = ("push", "pull")  # a cart rolls: it is pushed or pulled, never lifted or sat on

CONTACT_DISTANCE = 0.02
"""A body part is in contact when one of its vertices is within this distance [m] of the object
surface (or inside it)."""

GRIP_DEPTH = 0.004
"""How deep [m] the palm surfaces are pressed into the object at grasp (keeps contact exact)."""

_X = np.array([1.0, 0.0, 0.0])  # body left (rest frame)
_Y = np.array([0.0, 1.0, 0.0])  # body backward
_Z = np.array([0.0, 0.0, 1.0])  # up
_KNEE_MIN = 0.05  # smallest knee flexion the IK uses [rad]: legs never lock straight
_MEDIAPIPE_PALM = [0, 5, 9, 13, 17]  # wrist + the four finger MCPs


# --- spec ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SynthSpec:
    """One synthetic sequence, as in ``schemas/hahoi-v1/synth.schema.json``.

    seed: random seed (>= 0) of every varied quantity (body shape, object size, timing, camera).
    motion: ``lift`` | ``carry`` | ``push`` | ``sit`` | ``pull``; object: ``box`` | ``chair`` |
    ``cylinder`` | ``cart`` (``push`` and ``pull`` only: ValueError otherwise).
    frames: number of frames T; fps: frame rate [1/s]; width, height: image size [pixels].
    """

    seed: int
    motion: str
    object: str
    frames: int = 90
    fps: float = 30.0
    width: int = 640
    height: int = 480

    def __post_init__(self):
        errors = _spec_errors(dataclasses.asdict(self))
        if errors:
            raise ValueError("invalid synthetic spec: " + "; ".join(errors))

    @classmethod
    def from_dict(cls, d) -> "SynthSpec":
        """Build from a parsed ``*.synth.json`` document; ValueError lists every violation."""
        errors = _spec_errors(d)
        if errors:
            raise ValueError("invalid synthetic spec: " + "; ".join(errors))
        return cls(**{**d, **({"fps": float(d["fps"])} if "fps" in d else {})})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def sequence_id(self) -> str:
        return f"synth-{self.motion}-{self.object}-{self.seed:06d}"


def _spec_errors(d) -> list[str]:
    """Schema violations of a spec document, the cart's motion rule (also in the schema) said
    in words."""
    errors = schema.json_errors("synth", d)
    if isinstance(d, dict) and d.get("object") == "cart" and d.get("motion") not in CART_MOTIONS:
        errors.append(f"a cart supports push and pull, not {d.get('motion')!r}")
    return errors


# --- small math helpers ----------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _qx(angle) -> np.ndarray:
    """(...,) angles [rad] -> (..., 4) rotations about +x."""
    return rot.from_axis_angle(np.asarray(angle, dtype=np.float64)[..., None] * _X)


def _qz(angle) -> np.ndarray:
    """(...,) angles [rad] -> (..., 4) rotations about +z."""
    return rot.from_axis_angle(np.asarray(angle, dtype=np.float64)[..., None] * _Z)


def _forward(yaw) -> np.ndarray:
    """(...,) heading [rad] -> (..., 3) horizontal forward direction of the body."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], axis=-1)


def _align(a_from, b_from, a_to, b_to) -> np.ndarray:
    """(..., 4) rotation taking direction a_from to a_to and, about it, b_from towards b_to.

    Each argument is (..., 3) (broadcast); b is orthogonalised against a on both sides.
    """

    def frame(a, b):
        e1 = _unit(a)
        e2 = _unit(b - np.sum(b * e1, axis=-1, keepdims=True) * e1)
        return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)  # columns

    a_from, b_from, a_to, b_to = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (a_from, b_from, a_to, b_to))
    )
    m = frame(a_to, b_to) @ np.swapaxes(frame(a_from, b_from), -1, -2)
    return rot.from_matrix(m)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 4) smallest rotation taking direction a (..., 3) to direction b (not opposite)."""
    a, b = _unit(a), _unit(b)
    return rot.normalize(
        np.concatenate([np.cross(a, b), 1.0 + np.sum(a * b, -1, keepdims=True)], -1)
    )


def _ease(u) -> np.ndarray:
    """Minimum-jerk ease from 0 to 1 over u in [0, 1] (clipped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _keyed(t: np.ndarray, keys: list[tuple[float, object]]) -> np.ndarray:
    """Evaluate keyframes [(time, value), ...] (times ascending) at times t (T,) with an eased
    interpolation between consecutive keys, constant before the first and after the last.
    Returns (T, *value.shape)."""
    times = [float(k[0]) for k in keys]
    values = [np.asarray(k[1], dtype=np.float64) for k in keys]
    shape = (len(t),) + (1,) * values[0].ndim
    out = np.broadcast_to(values[0], (len(t),) + values[0].shape).copy()
    for (t0, v0), (t1, v1) in zip(zip(times, values), zip(times[1:], values[1:])):
        u = _ease((t - t0) / max(t1 - t0, 1e-9)).reshape(shape)
        out = np.where((t >= t0).reshape(shape), v0 + u * (v1 - v0), out)
    return out


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Moving average over the first axis (edge-padded), applied twice (triangular kernel)."""
    window = int(window) | 1
    if window <= 1 or len(x) < 2:
        return np.array(x, dtype=np.float64)
    pad = window // 2
    kernel = np.ones(window) / window
    for _ in range(2):
        padded = np.concatenate([np.repeat(x[:1], pad, 0), x, np.repeat(x[-1:], pad, 0)], 0)
        flat = padded.reshape(len(padded), -1)
        x = np.stack([np.convolve(c, kernel, mode="valid") for c in flat.T], -1).reshape(x.shape)
    return x


def _phases(duration: float, rng, nominal: list[tuple[str, float, bool]]) -> dict:
    """Split ``duration`` [s] into named phases [(name, nominal seconds, flexible)].

    Nominal lengths are jittered by +-15%; leftover time goes to the flexible phases (randomly
    shared), or every phase is scaled down when the clip is too short. Returns
    {name: (start, end)}.
    """
    lengths = np.array([n * rng.uniform(0.85, 1.15) for _, n, _ in nominal])
    flexible = np.array([f for _, _, f in nominal])
    spare = duration - lengths.sum()
    if spare >= 0 and flexible.any():
        share = rng.dirichlet(np.full(flexible.sum(), 2.0))
        lengths[flexible] += spare * share
    else:
        lengths *= duration / max(lengths.sum(), 1e-9)
    ends = np.cumsum(lengths)
    return {name: (float(e - l), float(e)) for (name, _, _), l, e in zip(nominal, lengths, ends)}


# --- body geometry for one shape -------------------------------------------------------------


class _Rig:
    """Rest-pose geometry of one body shape that the motion construction needs."""

    def __init__(self, body: AnnyBody, shape: np.ndarray):
        self.body = body
        self.shape = np.asarray(shape, dtype=np.float32)
        rest = body.rest(self.shape)
        J = rest.joints.astype(np.float64)
        V = rest.vertices.astype(np.float64)
        self.J = J
        self.num_joints = len(body.joint_names)
        name = body.joint_index
        parts = body.contact_parts
        vpart = body.part_of_vertex()
        sides = ("L", "R")
        self.spine = [name(n) for n in ("spine05", "spine04", "spine03", "spine02", "spine01")]
        self.neck = name("neck01")
        self.hip = [name(f"upperleg01.{s}") for s in sides]
        self.knee = [name(f"lowerleg01.{s}") for s in sides]
        self.ankle = [name(f"foot.{s}") for s in sides]
        self.shoulder = [name(f"upperarm01.{s}") for s in sides]
        self.elbow = [name(f"lowerarm01.{s}") for s in sides]
        self.twist = [name(f"lowerarm02.{s}") for s in sides]
        self.wrist = [name(f"wrist.{s}") for s in sides]

        # legs: rest thigh and shank vectors, sole height, standing pelvis height
        self.leg_a = np.stack([J[self.knee[s]] - J[self.hip[s]] for s in (0, 1)])
        self.leg_b = np.stack([J[self.ankle[s]] - J[self.knee[s]] for s in (0, 1)])
        self.leg_length = float(np.linalg.norm(self.leg_a[0]) + np.linalg.norm(self.leg_b[0]))
        self.reach = np.array(
            [
                np.linalg.norm(self.leg_a[s] + rot.rotate(_qx(_KNEE_MIN), self.leg_b[s]))
                for s in (0, 1)
            ]
        )
        foot_vertices = V[np.isin(vpart, [parts.index("left_foot"), parts.index("right_foot")])]
        self.ankle_height = float(J[self.ankle[0], 2] - foot_vertices[:, 2].min())
        self.toe = float(J[self.ankle[0], 1] - foot_vertices[:, 1].min())  # ankle to toe tip [m]
        self.stance = np.stack([J[self.ankle[s], :2] - J[0, :2] for s in (0, 1)])  # (2, 2)
        self.stand_height = self.ankle_height + float(J[0, 2] - J[self.ankle, 2].mean())

        # arms: rest upper-arm / forearm directions, elbow angle and elbow-plane normal
        self.arm_u = _unit(np.stack([J[self.elbow[s]] - J[self.shoulder[s]] for s in (0, 1)]))
        self.arm_f = _unit(np.stack([J[self.wrist[s]] - J[self.elbow[s]] for s in (0, 1)]))
        self.arm_theta = np.arccos(np.clip(np.sum(self.arm_u * self.arm_f, -1), -1, 1))
        self.arm_n = _unit(np.cross(self.arm_u, self.arm_f))

        # hands: rest finger direction and palm normal, palm-centre vertex patch per side
        q0 = rot.identity(1, self.num_joints)
        rest_hand = body.forward(self.shape, np.zeros((1, 3)), q0).hand_pos[0].astype(np.float64)
        self.hand_dir, self.palm_dir = _palm_frame(rest_hand)
        centre = rest_hand[:, _MEDIAPIPE_PALM].mean(1)
        self.finger_bones, self.flat_fingers = _flat_fingers(body, rest_hand, self.palm_dir)
        self.palm_patch = []
        for s, part in enumerate(("left_hand", "right_hand")):
            idx = np.flatnonzero(vpart == parts.index(part))
            rel = V[idx] - centre[s]
            along = rel @ self.palm_dir[s]
            lateral = np.linalg.norm(rel - along[:, None] * self.palm_dir[s], axis=1)
            self.palm_patch.append(idx[(lateral < 0.025) & (along > 0)])

        # a vertex subsample per contact part, for contact and clearance tests
        self.sample = np.arange(0, len(V), 3)
        self.sample_part = vpart[self.sample]

    def placement(self, centre_xy, yaw, side: int) -> np.ndarray:
        """(..., 3) ankle target of foot ``side`` standing at ``centre_xy`` facing ``yaw``."""
        yaw = np.asarray(yaw, dtype=np.float64)
        offset = rot.rotate(_qz(yaw), np.append(self.stance[side], 0.0))
        xy = np.asarray(centre_xy, dtype=np.float64) + offset[..., :2]
        return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), self.ankle_height)], -1)

    def free_hand(
        self, side: int, upper: np.ndarray, fore: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand frame (finger direction, palm normal) of a relaxed wrist, torso frame."""
        q_sh, q_el = _upper_arm_rotations(self, side, upper, fore)
        q = rot.multiply(q_sh, q_el)
        return rot.rotate(q, self.hand_dir[side]), rot.rotate(q, self.palm_dir[side])

    def forward(self, root_pos, joint_rot, with_vertices=False):
        return self.body.forward(self.shape, root_pos, joint_rot, with_vertices=with_vertices)


def _flat_fingers(body: AnnyBody, hand: np.ndarray, palm: np.ndarray):
    """Finger bone indices (2, 15) and their local rotations (2, 15, 4) that straighten every
    phalanx into the palm plane (a flat hand), from rest MediaPipe points (2, 21, 3) and rest
    palm normals (2, 3)."""
    bones = np.zeros((2, 15), dtype=np.int64)
    flat = np.zeros((2, 15, 4))
    for s, side in enumerate(("L", "R")):
        n = palm[s]
        for f in range(5):
            chain = hand[s, 1 + 4 * f : 5 + 4 * f]  # three phalanx heads and the tip
            parent = rot.identity()  # accumulated rotation of the previous phalanx
            for k in range(3):
                d = chain[k + 1] - chain[k]
                target = _unit(d - (d @ n) * n)
                local_target = rot.rotate(rot.conjugate(parent), target)
                q = _between(d, local_target)
                bones[s, 3 * f + k] = body.joint_index(f"finger{f + 1}-{k + 1}.{side}")
                flat[s, 3 * f + k] = q
                parent = rot.multiply(parent, q)
    return bones, flat


def _palm_frame(hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finger direction (wrist -> middle MCP) and palm normal (out of the palm), per side, from
    (..., 2, 21, 3) MediaPipe hand points; returns two (..., 2, 3) arrays."""
    finger = _unit(hand[..., 9, :] - hand[..., 0, :])
    across = hand[..., 5, :] - hand[..., 17, :]  # pinky MCP -> index MCP
    normal = np.cross(finger, across)
    normal[..., 1, :] *= -1.0  # the right hand is mirrored
    normal = _unit(normal - np.sum(normal * finger, -1, keepdims=True) * finger)
    return finger, normal


# --- plans and their joint rotations ---------------------------------------------------------


@dataclass
class _Plan:
    """Per-frame channels of a motion (T frames); see the module docstring.

    root_xy: (T, 2) pelvis position on the floor plane [m]; root_z: (T,) pelvis height [m]
        (lowered by ``_compose`` where a leg cannot reach its ankle target).
    yaw: (T,) heading; pitch: (T,) pelvis forward tilt; lean: (T,) spine forward bend (spread
        over the five spine bones); neck: (T,) neck forward bend [rad].
    ankle: (T, 2, 3) left/right ankle targets, world [m]; foot_yaw: (T, 2) [rad].
    arms: (T, 2, 4, 3) per arm, torso-frame unit vectors: upper-arm direction, forearm
        direction, finger direction (wrist -> middle MCP), palm normal.
    spread: (T,) symmetric rotation [rad] of both arms away from the body midline.
    flat: (T,) finger straightening, 0 = rest curl, 1 = fingers in the palm plane.
    knees_out: (T,) swivel [rad] of each knee outwards about its hip-ankle line.
    """

    root_xy: np.ndarray
    root_z: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    lean: np.ndarray
    neck: np.ndarray
    ankle: np.ndarray
    foot_yaw: np.ndarray
    arms: np.ndarray
    spread: np.ndarray
    flat: np.ndarray
    knees_out: np.ndarray

    def subset(self, frames) -> "_Plan":
        return _Plan(**{f.name: getattr(self, f.name)[frames] for f in dataclasses.fields(self)})


def _upper_arm_rotations(rig: _Rig, side: int, upper: np.ndarray, fore: np.ndarray):
    """Shoulder and elbow local rotations (..., 4) that point the upper arm along ``upper`` and
    the forearm along ``fore`` (torso-frame directions); the elbow bends in the plane of both."""
    upper, fore = _unit(upper), _unit(fore)
    normal = _unit(np.cross(upper, fore) + 1e-4 * rig.arm_n[side])
    q_shoulder = _align(rig.arm_u[side], rig.arm_n[side], upper, normal)
    angle = np.arccos(np.clip(np.sum(upper * fore, -1), -1.0, 1.0))
    q_elbow = rot.from_axis_angle(rig.arm_n[side] * (angle - rig.arm_theta[side])[..., None])
    return q_shoulder, q_elbow


def _compose(rig: _Rig, plan: _Plan) -> tuple[np.ndarray, np.ndarray]:
    """Joint rotations of a plan: returns root_pos (T, 3) [m] and joint_rot (T, J, 4) xyzw."""
    T = len(plan.yaw)
    q = rot.identity(T, rig.num_joints)
    J = rig.J
    root_q = rot.multiply(_qz(plan.yaw), _qx(plan.pitch))
    root_pos = np.concatenate([plan.root_xy, plan.root_z[:, None]], axis=1)

    # lower the pelvis where a leg would have to stretch beyond its reach
    drop = np.zeros(T)
    for s in (0, 1):
        hip = root_pos + rot.rotate(root_q, J[rig.hip[s]] - J[0])
        d = plan.ankle[:, s] - hip
        reachable = np.sqrt(np.maximum(rig.reach[s] ** 2 - d[:, 0] ** 2 - d[:, 1] ** 2, 1e-4))
        drop = np.maximum(drop, -d[:, 2] - reachable)
    root_pos[:, 2] -= drop
    q[:, 0] = root_q

    for j in rig.spine:
        q[:, j] = _qx(plan.lean / len(rig.spine))
    q[:, rig.neck] = _qx(plan.neck)

    # legs: two-link IK, knee hinge about the rest x axis, foot flat with its yaw
    for s in (0, 1):
        a, b = rig.leg_a[s], rig.leg_b[s]
        hip = root_pos + rot.rotate(root_q, J[rig.hip[s]] - J[0])
        d = plan.ankle[:, s] - hip
        dist2 = np.sum(d * d, axis=1)
        ra, rb = np.hypot(a[1], a[2]), np.hypot(b[1], b[2])
        delta = np.arctan2(b[2], b[1]) - np.arctan2(a[2], a[1])
        c = (dist2 - a @ a - b @ b - 2.0 * a[0] * b[0]) / (2.0 * ra * rb)
        knee = np.arccos(np.clip(c, -1.0, np.cos(delta + _KNEE_MIN))) - delta
        q_knee = _qx(knee)
        leg = a + rot.rotate(q_knee, b)
        swivel = rot.from_axis_angle(
            _unit(d) * (plan.knees_out * (-1.0 if s == 0 else 1.0))[:, None]
        )
        hinge = rot.rotate(swivel, rot.rotate(_qz(plan.foot_yaw[:, s]), _X))
        thigh = _align(leg, _X, d, hinge)
        shank = rot.multiply(thigh, q_knee)
        q[:, rig.hip[s]] = rot.multiply(rot.conjugate(root_q), thigh)
        q[:, rig.knee[s]] = q_knee
        q[:, rig.ankle[s]] = rot.multiply(rot.conjugate(shank), _qz(plan.foot_yaw[:, s]))

    # arms: point upper arm and forearm, then orient the hand (forearm twist + wrist)
    for s in (0, 1):
        vectors = _unit(plan.arms[:, s])  # (T, 4, 3)
        lateral = _X if s == 0 else -_X
        reach = _unit(vectors[:, 0] + vectors[:, 1])
        axis = _unit(np.cross(reach, lateral) + 1e-9)
        spin = rot.from_axis_angle(axis * plan.spread[:, None])
        upper, fore, finger, palm = (rot.rotate(spin, vectors[:, i]) for i in range(4))
        q_shoulder, q_elbow = _upper_arm_rotations(rig, s, upper, fore)
        forearm = rot.multiply(q_shoulder, q_elbow)
        hand = _align(rig.hand_dir[s], rig.palm_dir[s], finger, palm)
        wrist = rot.multiply(rot.conjugate(forearm), hand)  # forearm-relative hand rotation
        along = wrist[:, :3] @ rig.arm_f[s]
        twist = np.concatenate([along[:, None] * rig.arm_f[s], wrist[:, 3:]], axis=1)
        degenerate = np.linalg.norm(twist, axis=1) < 1e-9
        twist[degenerate] = [0.0, 0.0, 0.0, 1.0]
        twist = rot.normalize(twist)
        q[:, rig.shoulder[s]] = q_shoulder
        q[:, rig.elbow[s]] = q_elbow
        q[:, rig.twist[s]] = twist
        q[:, rig.wrist[s]] = rot.multiply(rot.conjugate(twist), wrist)
        q[:, rig.finger_bones[s]] = rot.slerp(
            rot.identity(), rig.flat_fingers[s][None], plan.flat[:, None]
        )
    return root_pos, rot.normalize(q)


def _arm_dir(flexion: float, abduction: float, side: int) -> np.ndarray:
    """Torso-frame unit direction of an arm segment: down, swung forward by ``flexion`` and out
    to the side by ``abduction`` [rad]."""
    x = np.sin(abduction) * (1.0 if side == 0 else -1.0)
    return _unit(
        np.array([x, -np.sin(flexion) * np.cos(abduction), -np.cos(flexion) * np.cos(abduction)])
    )


def _arm_pose(
    rig, upper_flex, upper_abd, fore_flex, fore_abd, hand=None, torso_pitch=0.0
) -> np.ndarray:
    """(2, 4, 3) symmetric arm pose. ``hand``: None for a relaxed wrist, ``"grip"`` for palms
    facing each other (finger direction along the forearm), ``"push"`` for palms facing forward
    in the world with the fingers up (the torso being pitched forward by ``torso_pitch``)."""
    to_torso = _qx(-torso_pitch)
    out = np.zeros((2, 4, 3))
    for s in (0, 1):
        upper = _arm_dir(upper_flex, upper_abd, s)
        fore = _arm_dir(fore_flex, fore_abd, s)
        medial = -_X if s == 0 else _X
        if hand is None:
            finger, palm = rig.free_hand(s, upper, fore)
        elif hand == "grip":
            finger, palm = fore, medial
        elif hand == "push":
            finger = rot.rotate(to_torso, np.array([0.0, -np.sin(0.2), np.cos(0.2)]))
            palm = rot.rotate(to_torso, -_Y)
        else:
            raise ValueError(hand)
        palm = _unit(palm - (palm @ finger) * finger)
        out[s] = [upper, fore, finger, palm]
    return out


def _relaxed_arms(rig, swing: float = 0.0) -> np.ndarray:
    """Arms hanging by the sides, elbows slightly bent; ``swing`` [rad] swings the left arm
    forward and the right arm back (walking)."""
    pose = _arm_pose(rig, 0.08, 0.17, 0.30, 0.10)
    if swing:
        for s, sign in ((0, 1.0), (1, -1.0)):
            upper = _arm_dir(0.08 + sign * swing, 0.17, s)
            fore = _arm_dir(0.30 + sign * swing + 0.1 * abs(swing), 0.10, s)
            finger, palm = rig.free_hand(s, upper, fore)
            pose[s] = [upper, fore, finger, palm]
    return pose


class _Feet:
    """A footstep sequence: each foot stays planted except during its steps."""

    def __init__(self, rig: _Rig, centre_xy, yaw: float):
        self.rig = rig
        self.start = [(rig.placement(centre_xy, yaw, s), float(yaw)) for s in (0, 1)]
        self.steps: list[list[tuple]] = [[], []]

    def last(self, side: int):
        steps = self.steps[side]
        return (steps[-1][2], steps[-1][3]) if steps else self.start[side]

    def step(self, side: int, t0: float, t1: float, centre_xy, yaw: float, lift: float = 0.06):
        """Swing foot ``side`` during [t0, t1] [s] to its stance place at ``centre_xy``/``yaw``."""
        self.steps[side].append(
            (t0, t1, self.rig.placement(centre_xy, yaw, side), float(yaw), lift)
        )

    def swinging(self, t: np.ndarray) -> np.ndarray:
        """(T, 2) bool: foot s is in the air at times t (T,)."""
        out = np.zeros((len(t), 2), dtype=bool)
        for s in (0, 1):
            for t0, t1, *_ in self.steps[s]:
                out[:, s] |= (t > t0) & (t < t1)
        return out

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ankle targets (T, 2, 3) and foot yaw (T, 2) at times t (T,)."""
        ankle = np.zeros((len(t), 2, 3))
        yaw = np.zeros((len(t), 2))
        for s in (0, 1):
            pos, ang = self.start[s]
            p = np.broadcast_to(pos, (len(t), 3)).copy()
            a = np.full(len(t), ang)
            for t0, t1, new_pos, new_yaw, lift in self.steps[s]:
                u = np.clip((t - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
                e = _ease(u)[:, None]
                active = t >= t0
                p = np.where(active[:, None], pos + e * (new_pos - pos), p)
                p[:, 2] += lift * np.sin(np.pi * u) * ((t > t0) & (t < t1))
                a = np.where(active, ang + e[:, 0] * (new_yaw - ang), a)
                pos, ang = new_pos, new_yaw
            ankle[:, s], yaw[:, s] = p, a
        return ankle, yaw


def _step_count(duration: float) -> int:
    """Number of steps of a walk lasting ``duration`` [s]: about 0.55 s each, at least 2, or 0
    when there is no time for 2 steps of at least 0.35 s."""
    if duration < 0.7:
        return 0
    return max(2, int(round(duration / 0.55)))


def _walk(feet: _Feet, t0: float, t1: float, yaw: float, step: float, first: int = 0) -> float:
    """Walk straight along ``yaw`` during [t0, t1] with step length ``step`` [m] (the last step
    closes the feet); a negative ``step`` walks backwards, still facing ``yaw``. Returns the
    distance walked [m] (negative backwards)."""
    n = _step_count(t1 - t0)
    if n < 2:
        return 0.0
    slot = (t1 - t0) / n
    centre = (feet.last(0)[0][:2] + feet.last(1)[0][:2]) / 2 - rot.rotate(
        _qz(yaw), np.append(feet.rig.stance.mean(0), 0.0)
    )[:2]
    fwd = _forward(yaw)[:2]
    for i in range(n):
        side = (first + i) % 2
        ahead = (i + 1) * step if i < n - 1 else (n - 1) * step
        feet.step(side, t0 + i * slot, t0 + (i + 0.85) * slot, centre + ahead * fwd, yaw)
    return (n - 1) * step


def _balanced_xy(ankle_xy: np.ndarray, swinging: np.ndarray, height: float, fps: float) -> np.ndarray:
    """(T, 2) horizontal path of the body's centre of mass that keeps the zero-moment point on the
    feet: over the stance foot while the other swings, moving across in double support.

    The zero-moment point follows the ankles (the planted one in single support, their mean in
    double support, smoothed over 0.2 s so that it moves across continuously); the centre of mass
    x then follows the linear inverted pendulum x - (h / g) x'' = zmp, solved as a boundary-value
    problem (x = zmp at both ends). Without this sway a walking reference puts its weight between
    the feet while standing on one of them: it falls in simulation whatever the controller does.
    ankle_xy: (T, 2, 2) ankle positions [m]; swinging: (T, 2) bool; height: pendulum height [m]."""
    T = len(ankle_xy)
    single = swinging.any(axis=1) & ~swinging.all(axis=1)
    stance = np.where(swinging[:, :1], ankle_xy[:, 1], ankle_xy[:, 0])
    zmp = np.where(single[:, None], stance, ankle_xy.mean(axis=1))
    zmp = _smooth(zmp, max(1, int(round(0.2 * fps))))
    if T < 3 or not single.any():
        return zmp
    from scipy.linalg import solve_banded

    a = height / 9.81 * fps**2
    ab = np.zeros((3, T))
    ab[0, 2:] = -a  # super-diagonal (interior rows)
    ab[1, :] = 1.0 + 2.0 * a
    ab[2, :-2] = -a  # sub-diagonal (interior rows)
    ab[1, 0] = ab[1, -1] = 1.0  # boundary rows: x = zmp
    return solve_banded((1, 1), ab, zmp)


def _plan(rig: _Rig, t: np.ndarray, fps: float, feet: _Feet, keys: dict) -> _Plan:
    """Assemble a plan: pelvis above the (smoothed) feet plus keyed offsets and channels.

    keys: channel -> keyframes [(time, value)] for ``drop`` (pelvis lowering [m]), ``back``
    (pelvis shift backwards [m]), ``pitch``, ``lean``, ``neck``, ``spread``, ``knees_out``
    [rad], ``flat`` and ``arms`` ((2, 4, 3) poses); missing channels are 0 (arms: relaxed).
    """

    def channel(name, default=0.0):
        return _keyed(t, keys.get(name, [(0.0, default)]))

    ankle, foot_yaw = feet.evaluate(t)
    window = max(1, int(round(0.5 * fps)))
    yaw = _smooth(foot_yaw.mean(axis=1), window)
    stance_mid = rot.rotate(_qz(yaw), np.append(rig.stance.mean(0), 0.0))[:, :2]
    root_xy = _balanced_xy(ankle[:, :, :2], feet.swinging(t), rig.stand_height, fps) - stance_mid
    root_xy = root_xy - _forward(yaw)[:, :2] * channel("back")[:, None]
    return _Plan(
        root_xy=root_xy,
        root_z=rig.stand_height - 0.01 - channel("drop"),
        yaw=yaw,
        pitch=channel("pitch"),
        lean=channel("lean"),
        neck=channel("neck"),
        ankle=ankle,
        foot_yaw=foot_yaw,
        arms=channel("arms", _relaxed_arms(rig)),
        spread=channel("spread"),
        flat=channel("flat"),
        knees_out=channel("knees_out"),
    )


# --- objects ---------------------------------------------------------------------------------


@dataclass
class _Part:
    """A convex primitive of an object: ``box`` (half extents) or upright ``cylinder`` (radius,
    half height); ``centre`` (3,) [m] in the object's build frame (floor at z = 0, front -y)."""

    kind: str
    centre: np.ndarray
    half: np.ndarray  # box: (hx, hy, hz); cylinder: (r, r, hz)

    def mesh(self) -> trimesh.Trimesh:
        transform = trimesh.transformations.translation_matrix(self.centre)
        if self.kind == "box":
            return trimesh.creation.box(extents=2 * self.half, transform=transform)
        return trimesh.creation.cylinder(
            radius=self.half[0], height=2 * self.half[2], sections=30, transform=transform
        )

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (..., 3) (negative inside)."""
        d = p - self.centre
        if self.kind == "box":
            q = np.abs(d) - self.half
        else:
            q = np.stack(
                [np.hypot(d[..., 0], d[..., 1]) - self.half[0], np.abs(d[..., 2]) - self.half[2]],
                -1,
            )
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)


OBJECT_MASS = {"box": 4.0, "cylinder": 3.0, "chair": 5.0, "cart": 8.0}
"""Ground-truth masses [kg] of the synthetic objects: a filled cardboard box, a bucket, a light
chair, an empty hand cart. (Solid at the default density of unknown objects they would weigh
10-25 kg, more than a person lifts by squeezing the sides.)"""


@dataclass
class _Object:
    """An object as primitives in its canonical frame (origin at the centre of mass)."""

    category: str
    parts: list[_Part]
    mesh: ObjectMesh = field(init=False)
    com_build: np.ndarray = field(init=False)  # (3,) centre of mass in the build frame [m]
    lo: np.ndarray = field(init=False)  # (3,) bounding box minimum, object frame [m]
    hi: np.ndarray = field(init=False)  # (3,) bounding box maximum, object frame [m]

    def __post_init__(self):
        merged = trimesh.util.concatenate([p.mesh() for p in self.parts])
        com = np.asarray(merged.center_mass, dtype=np.float64)
        for p in self.parts:
            p.centre = p.centre - com
        merged.apply_translation(-com)
        self.com_build = com
        self.lo = merged.vertices.min(axis=0)
        self.hi = merged.vertices.max(axis=0)
        hulls = [
            (np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32))
            for m in (p.mesh() for p in self.parts)
        ]
        self.mesh = ObjectMesh(
            vertices=np.asarray(merged.vertices, dtype=np.float32),
            faces=np.asarray(merged.faces, dtype=np.int32),
            scale=1.0,
            category=self.category,
            hulls=hulls,
            mass=OBJECT_MASS.get(self.category),
        )

    @property
    def bottom(self) -> float:
        """Height of the centre of mass above the object's lowest point [m]."""
        return float(-self.lo[2])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance [m] of object-frame points (..., 3) to the surface."""
        return np.min(np.stack([part.sdf(p) for part in self.parts]), axis=0)


def _box(width: float, depth: float, height: float) -> _Object:
    return _Object(
        "box", [_Part("box", np.array([0, 0, height / 2]), np.array([width, depth, height]) / 2)]
    )


def _cylinder(radius: float, height: float) -> _Object:
    return _Object(
        "cylinder",
        [_Part("cylinder", np.array([0, 0, height / 2]), np.array([radius, radius, height / 2]))],
    )


def _chair(width, depth, seat_height, seat_thickness, back_height, rng) -> _Object:
    """Chair-like object: seat slab, backrest at the rear (+y), four square legs; front is -y.
    Sizes [m]; leg and backrest thickness are drawn from ``rng``."""
    leg = rng.uniform(0.03, 0.045)
    back_t = rng.uniform(0.03, 0.05)
    leg_h = seat_height - seat_thickness
    parts = [
        _Part(
            "box",
            np.array([0, 0, seat_height - seat_thickness / 2]),
            np.array([width, depth, seat_thickness]) / 2,
        ),
        _Part(
            "box",
            np.array([0, depth / 2 - back_t / 2, seat_height + back_height / 2]),
            np.array([width, back_t, back_height]) / 2,
        ),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = [sx * (width / 2 - leg / 2), sy * (depth / 2 - leg / 2), leg_h / 2]
            parts.append(_Part("box", np.array(c), np.array([leg, leg, leg_h]) / 2))
    return _Object("chair", parts)


def _cart(width, depth, handle_z, rng) -> _Object:
    """Hand cart (a trolley): a deep solid basket on four caster wheels (short upright cylinders
    at its corners, the lowest points, on the floor), two short posts rising from its rear (+y,
    towards the body) corners to a horizontal handle bar at height ``handle_z`` (its centre)
    across the whole width; front is -y. Sizes [m]; wheel, gap and bar sizes are drawn from
    ``rng``. The bar's and posts' rear faces are flush with the basket's: the handle is the
    cart's rear extreme. The basket's top is 8-12 cm below the bar, in reach of the hands: a low
    basket half a metre below them is not what prompt-less detection, which looks next to the
    hands, finds (the bar and posts are a few pixels thin)."""
    wheel_r = rng.uniform(0.035, 0.05)
    wheel_h = rng.uniform(0.07, 0.1)  # basket bottom above the floor
    bar = rng.uniform(0.025, 0.035)  # bar and post thickness
    bar_lo = handle_z - bar / 2
    basket_top = bar_lo - rng.uniform(0.08, 0.12)  # posts this long between basket and bar
    basket_h = basket_top - wheel_h
    parts = [
        _Part(
            "box",
            np.array([0, 0, wheel_h + basket_h / 2]),
            np.array([width, depth, basket_h]) / 2,
        )
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = [sx * (width / 2 - wheel_r), sy * (depth / 2 - wheel_r), wheel_h / 2]
            parts.append(_Part("cylinder", np.array(c), np.array([wheel_r, wheel_r, wheel_h / 2])))
    post_h = bar_lo - basket_top
    for sx in (-1, 1):
        c = [sx * (width / 2 - bar / 2), depth / 2 - bar / 2, basket_top + post_h / 2]
        parts.append(_Part("box", np.array(c), np.array([bar, bar, post_h]) / 2))
    parts.append(
        _Part("box", np.array([0, depth / 2 - bar / 2, handle_z]), np.array([width, bar, bar]) / 2)
    )
    return _Object("cart", parts)


# --- grasping helpers ------------------------------------------------------------------------


def _palms(posed) -> tuple[np.ndarray, np.ndarray]:
    """Palm centres (T, 2, 3) (mean of wrist and finger MCPs) and palm normals (T, 2, 3)."""
    hand = posed.hand_pos.astype(np.float64)
    centre = hand[:, :, _MEDIAPIPE_PALM].mean(axis=2)
    return centre, _palm_frame(hand)[1]


def _grip_frame(centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame between the palms: origin (T, 3) at their midpoint, rotation (T, 4) with x from the
    right palm to the left one, z up (as level as x allows), y = z cross x (towards the body)."""
    x = _unit(centres[:, 0] - centres[:, 1])
    return centres.mean(axis=1), _align(_X, _Z, x, _Z)


def _follow(origin, quat, grasp: int, obj_pos, obj_quat):
    """Object poses (T, 3), (T, 4) moving rigidly with a frame (origin, quat) from frame ``grasp``
    on, where the object is at obj_pos (3,) / obj_quat (4,)."""
    inv = rot.conjugate(quat[grasp])
    offset = rot.rotate(inv, obj_pos - origin[grasp])
    rel = rot.multiply(inv, obj_quat)
    return origin + rot.rotate(quat, offset), rot.normalize(rot.multiply(quat, rel))


def _grip_width(rig: _Rig, vertices: np.ndarray, origin, quat) -> tuple[float, float]:
    """Distance between the palm surfaces along the grip x axis and the x of their midpoint, at
    one frame: vertices (V, 3), grip frame origin (3,), quat (4,)."""
    local = [
        rot.rotate(rot.conjugate(quat), vertices[rig.palm_patch[s]] - origin)[:, 0] for s in (0, 1)
    ]
    left, right = local[0].min(), local[1].max()
    return float(left - right), float((left + right) / 2)


def _keep_grip(
    rig: _Rig, plan: _Plan, frames: np.ndarray, target: float, iterations: int = 3
) -> None:
    """Adjust ``plan.spread`` on ``frames`` so the palm centres stay ``target`` [m] apart
    (Newton steps with a finite-difference slope)."""
    if len(frames) == 0:
        return
    sub = plan.subset(np.concatenate([frames, frames]))
    step = 0.01
    spread = plan.spread[frames].copy()
    for _ in range(iterations):
        sub.spread = np.concatenate([spread, spread + step])
        c = _palms(rig.forward(*_compose(rig, sub)))[0]
        d0, d1 = np.split(np.linalg.norm(c[:, 0] - c[:, 1], axis=1), 2)
        slope = np.where(np.abs(d1 - d0) > 1e-6, (d1 - d0) / step, 1.0)
        spread = spread - np.clip((d0 - target) / slope, -0.3, 0.3)
    plan.spread[frames] = spread


def _clear_shift(rig, obj: _Object, vertices, pos, quat, away: float, limit: float) -> float:
    """Smallest shift [m] of the object along its y axis, direction ``away`` (+1 or -1, pointing
    away from the body), that keeps the body out of the object's bounding box. Hands and
    forearms, which hold the object from its sides, are not checked.

    vertices (N, V, 3) and poses pos (N, 3), quat (N, 4) are the frames to check. Clipped to
    [0, limit].
    """
    arms = ("left_hand", "right_hand", "left_forearm", "right_forearm")
    keep = ~np.isin(rig.sample_part, [rig.body.contact_parts.index(p) for p in arms])
    local = rot.rotate(rot.conjugate(quat)[:, None], vertices[:, rig.sample[keep]] - pos[:, None])
    band = np.all(
        (local[..., [0, 2]] > obj.lo[[0, 2]]) & (local[..., [0, 2]] < obj.hi[[0, 2]]), axis=-1
    )
    if not band.any():
        return 0.0
    toward_body = -away * local[..., 1][band]  # distance of body points on the body side
    extent = obj.hi[1] if away < 0 else -obj.lo[1]  # how far the object reaches towards the body
    return float(np.clip(extent + 0.015 - toward_body.min(), 0.0, limit))


# --- motions ---------------------------------------------------------------------------------


@dataclass
class _Scene:
    """What a motion builder produces, in the task frame (body starts near the origin)."""

    plan: _Plan
    obj: _Object
    obj_pos: np.ndarray  # (T, 3)
    obj_quat: np.ndarray  # (T, 4)


def _pose(
    rig,
    drop=0.0,
    back=0.0,
    pitch=0.0,
    lean=0.0,
    neck=0.0,
    spread=0.0,
    arms=None,
    flat=0.0,
    knees_out=0.0,
) -> dict:
    """Channel values of one key pose (see ``_plan``); arms default to relaxed."""
    arms = _relaxed_arms(rig) if arms is None else arms
    return dict(
        drop=drop,
        back=back,
        pitch=pitch,
        lean=lean,
        neck=neck,
        spread=spread,
        arms=arms,
        flat=flat,
        knees_out=knees_out,
    )


def _keys(poses: list[tuple[float, dict]]) -> dict:
    """Channel keyframes from a list of (time, key pose)."""
    return {name: [(t, p[name]) for t, p in poses] for name in poses[0][1]}


def _static_plan(rig, poses: list[dict]) -> _Plan:
    """A plan with one frame per key pose, standing at the origin facing yaw 0."""
    t = np.arange(len(poses), dtype=np.float64)
    return _plan(rig, t, 1.0, _Feet(rig, np.zeros(2), 0.0), _keys(list(zip(t, poses))))


def _solve(rig, make_pose, lo, hi, target, n=13) -> float:
    """Parameter in [lo, hi] whose static pose puts the palm centres at height ``target`` [m]
    (interpolated on a grid; palm height must be monotonic in the parameter)."""
    values = np.linspace(lo, hi, n)
    posed = rig.forward(*_compose(rig, _static_plan(rig, [make_pose(v) for v in values])))
    height = _palms(posed)[0][:, :, 2].mean(axis=1)
    order = np.argsort(height)
    return float(np.interp(target, height[order], values[order]))


def _frame_at(t: np.ndarray, time: float) -> int:
    return int(min(np.searchsorted(t, time - 1e-9), len(t) - 1))


def _check_frames(T: int, *extra: int, count: int = 120) -> np.ndarray:
    """About ``count`` evenly spaced frames plus the given ones: the frames used for clearance
    checks."""
    return np.unique(
        np.concatenate([np.linspace(0, T - 1, min(T, count)).round(), extra]).astype(np.int64)
    )


def _hold_pose(rig, rng, abd) -> dict:
    """Object held in front at waist height, palms on its sides."""
    upper = rng.uniform(0.2, 0.4)
    arms = _arm_pose(rig, upper, abd, upper + rng.uniform(0.9, 1.15), -0.08, "grip")
    return _pose(rig, drop=0.02, lean=-0.04, neck=0.1, arms=arms, flat=0.85)


def _held_object(rig, rng, kind, plan, grasp, height_scale, on_floor) -> _Scene:
    """Size an object to the palms at frame ``grasp`` and attach it to them.

    The palm surfaces touch the object's sides (object width = their distance). ``on_floor``:
    the object stands on the floor up to the grasp (its grip height is the palm height);
    otherwise it is held for the whole clip.
    """
    posed = rig.forward(*_compose(rig, plan.subset([grasp])), with_vertices=True)
    centres = _palms(posed)[0]
    origin, quat = _grip_frame(centres)
    width, mid = _grip_width(rig, posed.vertices[0].astype(np.float64), origin[0], quat[0])
    width += 2 * GRIP_DEPTH
    palm_z = float(origin[0, 2])
    f = rng.uniform(0.45, 0.6)
    if kind == "chair":
        seat_t = rng.uniform(0.035, 0.05)
        seat_h = palm_z + seat_t / 2 if on_floor else rng.uniform(0.42, 0.48) * height_scale
        obj = _chair(width, rng.uniform(0.38, 0.45), seat_h, seat_t, rng.uniform(0.3, 0.45), rng)
        grip_z = seat_h - seat_t / 2 - obj.com_build[2]
        turn, away, limit = _qz(np.pi), 1.0, -obj.lo[1] - 0.06  # backrest away from the body
    else:
        height = palm_z / f if on_floor else rng.uniform(0.2, 0.4) * height_scale
        if kind == "box":
            obj = _box(width, rng.uniform(0.25, 0.4), height)
            limit = obj.hi[1] - 0.05
        else:
            obj = _cylinder(width / 2, height)
            limit = 0.0
        grip_z = f * height - obj.com_build[2]
        turn, away = rot.identity(), -1.0
    pos_g = origin[0] + rot.rotate(quat[0], np.array([mid, 0.0, 0.0])) - grip_z * _Z
    quat_g = rot.multiply(quat[0], turn)
    if on_floor:  # standing exactly on the floor, upright
        pos_g[2] = obj.bottom
        quat_g = rot.multiply(_qz(np.arctan2(*rot.rotate(quat[0], _X)[[1, 0]])), turn)

    all_posed = rig.forward(*_compose(rig, plan))
    origins, quats = _grip_frame(_palms(all_posed)[0])
    pos, qt = _follow(origins, quats, grasp, pos_g, quat_g)
    if on_floor:
        pos[:grasp], qt[:grasp] = pos_g, quat_g
    frames = _check_frames(len(pos), grasp)
    check = rig.forward(*_compose(rig, plan.subset(frames)), with_vertices=True)
    shift = _clear_shift(
        rig, obj, check.vertices.astype(np.float64), pos[frames], qt[frames], away, limit
    )
    pos = pos + rot.rotate(qt, np.array([0.0, away * shift, 0.0]))
    return _Scene(plan, obj, pos, qt)


def _lift(rig: _Rig, rng, kind: str, t: np.ndarray, fps: float) -> _Scene:
    """Stand, crouch and bend to an object on the floor, grasp it by its sides, stand up."""
    ph = _phases(
        t[-1],
        rng,
        [
            ("idle0", 0.3, False),
            ("down", 0.9, False),
            ("grip", 0.2, False),
            ("up", 1.0, False),
            ("idle1", 0.5, True),
        ],
    )
    scale = rig.leg_length / 0.8
    abd = rng.uniform(0.04, 0.18)

    def crouch(c, spread=0.0):
        torso = c * 1.05
        arms = _arm_pose(rig, 0.85 * torso + 0.35, abd, 0.85 * torso + 0.65, -0.05, "grip")
        return _pose(
            rig,
            drop=c * 0.5 * rig.leg_length,
            back=c * 0.18 * scale,
            pitch=c * 0.6,
            lean=c * 0.45,
            neck=0.15 * c,
            spread=spread,
            arms=arms,
            flat=0.85,
            knees_out=0.35 * c,
        )

    if kind == "chair":
        target = rng.uniform(0.40, 0.46) * scale  # seat height, about
    else:
        target = rng.uniform(0.45, 0.6) * rng.uniform(0.25, 0.45) * scale
    c = _solve(rig, crouch, 0.1, 1.0, target)
    down0, down1 = ph["down"]
    stand = _pose(rig)
    poses = [
        (0.0, stand),
        (down0, stand),
        (down0 + 0.75 * (down1 - down0), crouch(c, spread=0.15)),
        (down1, crouch(c)),
        (ph["grip"][1], crouch(c)),
        (ph["up"][1], _hold_pose(rig, rng, abd)),
    ]
    plan = _plan(rig, t, fps, _Feet(rig, np.zeros(2), 0.0), _keys(poses))
    grasp = _frame_at(t, down1)
    target_width = np.linalg.norm(
        np.subtract(*_palms(rig.forward(*_compose(rig, plan.subset([grasp]))))[0][0])
    )
    _keep_grip(rig, plan, np.arange(grasp + 1, len(t)), target_width)
    return _held_object(rig, rng, kind, plan, grasp, scale, on_floor=True)


def _carry(rig: _Rig, rng, kind: str, t: np.ndarray, fps: float) -> _Scene:
    """Hold an object in front with both hands and walk forward a few steps."""
    ph = _phases(t[-1], rng, [("idle0", 0.4, True), ("walk", 2.2, True), ("idle1", 0.4, True)])
    scale = rig.leg_length / 0.8
    feet = _Feet(rig, np.zeros(2), 0.0)
    _walk(
        feet, *ph["walk"], yaw=0.0, step=rng.uniform(0.28, 0.38) * scale, first=int(rng.integers(2))
    )
    hold = _hold_pose(rig, rng, rng.uniform(0.04, 0.18))
    plan = _plan(rig, t, fps, feet, _keys([(0.0, hold)]))
    return _held_object(rig, rng, kind, plan, 0, scale, on_floor=False)


def _push(rig: _Rig, rng, kind: str, t: np.ndarray, fps: float) -> _Scene:
    """Hands on the back of an object standing on the floor (a cart's handle bar, at the palms'
    height); walk and slide it forward."""
    ph = _phases(t[-1], rng, [("idle0", 0.5, True), ("walk", 2.2, True), ("idle1", 0.3, True)])
    scale = rig.leg_length / 0.8
    lean = rng.uniform(0.25, 0.4)
    pitch = 0.1

    def pose(flexion):
        arms = _arm_pose(rig, flexion, 0.1, flexion + 0.2, -0.05, "push", torso_pitch=pitch + lean)
        return _pose(
            rig,
            drop=0.03,
            back=0.06 * scale,
            pitch=pitch,
            lean=lean,
            neck=-0.15,
            arms=arms,
            flat=0.9,
        )

    margin = rng.uniform(0.08, 0.18)  # object top above the palm centres (box, cylinder) [m]
    flexion = rng.uniform(0.55, 0.8) if kind == "chair" else rng.uniform(0.75, 1.1)
    feet = _Feet(rig, np.zeros(2), 0.0)
    _walk(
        feet, *ph["walk"], yaw=0.0, step=rng.uniform(0.18, 0.26) * scale, first=int(rng.integers(2))
    )
    plan = _plan(rig, t, fps, feet, _keys([(0.0, pose(flexion))]))

    root_pos, joint_rot = _compose(rig, plan)
    first = rig.forward(root_pos[:1], joint_rot[:1], with_vertices=True)
    palm_c = _palms(first)[0][0]
    palm_z = float(palm_c[:, 2].mean())
    fwd = _forward(0.0)
    parts = rig.body.contact_parts
    hands = np.isin(
        rig.body.part_of_vertex(), [parts.index("left_hand"), parts.index("right_hand")]
    )
    front = float((first.vertices[0, hands] @ fwd).max()) - GRIP_DEPTH  # where the hands touch [m]
    half_spread = float(np.abs(palm_c[0, 0] - palm_c[1, 0]) / 2)
    if kind == "box":
        obj = _box(
            max(rng.uniform(0.45, 0.65), 2 * half_spread + 0.1),
            rng.uniform(0.4, 0.6),
            palm_z + margin,
        )
        ahead = front + obj.hi[1]
    elif kind == "cylinder":
        radius = max(rng.uniform(0.25, 0.32), half_spread + 0.08)
        obj = _cylinder(radius, palm_z + margin)
        hand_v = first.vertices[0, hands].astype(np.float64)
        across = np.abs(hand_v[:, 0] - palm_c[:, 0].mean())  # lateral offset from the axis
        reach = hand_v @ fwd + np.sqrt(np.maximum(radius**2 - across**2, 0.0))
        ahead = float(reach[across < radius].max()) - GRIP_DEPTH  # axis just clear of the hands
    elif kind == "cart":
        # handle bar at the palm centres' height, as long as the grip plus room on both sides;
        # its rear face where the palms are at that height (the fingers lean forward above it)
        obj = _cart(2 * half_spread + rng.uniform(0.16, 0.26), rng.uniform(0.5, 0.7), palm_z, rng)
        hand_v = first.vertices[0, hands].astype(np.float64)
        band = np.abs(hand_v[:, 2] - palm_z) < 0.02
        ahead = float((hand_v[band] @ fwd).max()) - GRIP_DEPTH + obj.hi[1]
    else:
        seat_h = rng.uniform(0.42, 0.48) * scale
        back_h = palm_z + rng.uniform(0.04, 0.08) - seat_h
        width = max(rng.uniform(0.42, 0.5), 2 * half_spread + 0.1)
        obj = _chair(width, rng.uniform(0.38, 0.45), seat_h, rng.uniform(0.035, 0.05), back_h, rng)
        ahead = front + obj.hi[1]
    start = np.array([palm_c[:, 0].mean(), 0.0, obj.bottom]) + ahead * fwd
    pos = np.repeat(start[None], len(t), axis=0)
    pos[:, :2] += root_pos[:, :2] - root_pos[:1, :2]
    return _Scene(plan, obj, pos, rot.identity(len(t)))


def _pull(rig: _Rig, rng, kind: str, t: np.ndarray, fps: float) -> _Scene:
    """Grip an object standing on the floor ahead by its sides (a chair by the sides of its
    backrest, which faces the body, a cart by the two ends of its handle bar, at the palms'
    height) and walk backwards a few steps, still facing it: the object slides along the floor
    with the pelvis, the palms stay where they grip."""
    ph = _phases(t[-1], rng, [("idle0", 0.5, True), ("walk", 2.2, True), ("idle1", 0.3, True)])
    scale = rig.leg_length / 0.8
    # arms reach well forward and down, out to the sides: the palms face each other on the
    # object's sides, far enough ahead of the toes for a backward step (a barrel, wide at the
    # grip, needs the longest reach and the narrowest grip)
    flexion = rng.uniform(1.05, 1.25) if kind == "cylinder" else rng.uniform(0.9, 1.1)
    abd = rng.uniform(0.05, 0.15) if kind == "cylinder" else rng.uniform(0.12, 0.3)
    arms = _arm_pose(rig, flexion, abd, flexion + 0.25, 0.0, "grip")
    # knees bent a little, the pelvis slightly behind the feet: the body hangs back on the load
    pose = _pose(
        rig,
        drop=rng.uniform(0.03, 0.1),
        back=0.02 * scale,
        pitch=0.05,
        lean=rng.uniform(0.15, 0.3),
        neck=-0.1,
        arms=arms,
        flat=0.85,
    )

    # the object between the palms of the first frame (the standing pose, feet together)
    first = rig.forward(*_compose(rig, _static_plan(rig, [pose])), with_vertices=True)
    vertices = first.vertices[0].astype(np.float64)
    origin, quat = _grip_frame(_palms(first)[0])
    width, mid = _grip_width(rig, vertices, origin[0], quat[0])
    width += 2 * GRIP_DEPTH  # palm surfaces pressed into the sides
    palm = origin[0] + rot.rotate(quat[0], np.array([mid, 0.0, 0.0]))  # between the palm surfaces
    palm_z = float(palm[2])
    if kind == "box":
        obj = _box(width, rng.uniform(0.35, 0.55), palm_z + rng.uniform(0.06, 0.14))
        grip_y = obj.hi[1] - rng.uniform(0.035, 0.05)  # palm centres in from the near face [m]
        limit = obj.hi[1] - grip_y - 0.02  # a shift away that keeps them on the sides [m]
    elif kind == "cylinder":
        obj = _cylinder(width / 2, palm_z + rng.uniform(0.06, 0.14))
        grip_y, limit = 0.0, 0.0  # the palms touch its widest section
    elif kind == "cart":
        obj = _cart(width, rng.uniform(0.45, 0.65), palm_z, rng)  # bar as long as the grip
        handle = obj.parts[-1]  # on the +y side, towards the body
        grip_y, limit = float(handle.centre[1]), float(handle.half[1])
    else:
        seat_h = rng.uniform(0.42, 0.48) * scale
        back_h = palm_z + rng.uniform(0.04, 0.1) - seat_h
        obj = _chair(width, rng.uniform(0.38, 0.45), seat_h, rng.uniform(0.035, 0.05), back_h, rng)
        backrest = obj.parts[1]  # on the +y side, towards the body
        grip_y, limit = float(backrest.centre[1]), float(backrest.half[1])
    offset = np.array([0.0, -grip_y, obj.bottom - palm_z])  # object centre from the palms [m]

    # Walking backwards, the front foot stays planted while the pelvis (and the object with it)
    # moves back over the other one: the object comes one step length closer to that foot. The
    # step is kept short of the gap between the body (but the arms) and the object's bounding box.
    parts = rig.body.contact_parts
    hands = [parts.index(p) for p in ("left_hand", "right_hand", "left_forearm", "right_forearm")]
    local = vertices - (palm + offset)
    band = ~np.isin(rig.body.part_of_vertex(), hands) & np.all(
        (local[:, [0, 2]] > obj.lo[[0, 2]]) & (local[:, [0, 2]] < obj.hi[[0, 2]]), axis=1
    )
    gap = float(local[band, 1].min() - obj.hi[1]) if band.any() else 1.0
    step = float(np.clip(rng.uniform(0.14, 0.22) * scale, 0.05, max(gap - 0.04, 0.05)))
    feet = _Feet(rig, np.zeros(2), 0.0)
    # a negative step walks backwards along the heading: the feet move to +y, still facing -y
    _walk(feet, *ph["walk"], yaw=0.0, step=-step, first=int(rng.integers(2)))
    plan = _plan(rig, t, fps, feet, _keys([(0.0, pose)]))

    root_pos, joint_rot = _compose(rig, plan)
    palm0 = _palms(rig.forward(root_pos[:1], joint_rot[:1]))[0][0].mean(axis=0)
    start = palm0 - origin[0] + palm + offset  # the same place relative to the real first frame
    pos = np.repeat(start[None], len(t), axis=0)
    pos[:, :2] += root_pos[:, :2] - root_pos[:1, :2]
    quat_o = rot.identity(len(t))
    frames = _check_frames(len(t))
    check = rig.forward(root_pos[frames], joint_rot[frames], with_vertices=True)
    shift = _clear_shift(
        rig, obj, check.vertices.astype(np.float64), pos[frames], quat_o[frames], -1.0, limit
    )
    pos[:, 1] -= shift
    return _Scene(plan, obj, pos, quat_o)


def _sit(rig: _Rig, rng, kind: str, t: np.ndarray, fps: float) -> _Scene:
    """Walk towards a seat (chair, box or cylinder), turn around, sit down on it."""
    ph = _phases(
        t[-1],
        rng,
        [("walk", 1.2, True), ("turn", 0.9, False), ("sit", 1.1, False), ("idle", 0.3, True)],
    )
    scale = rig.leg_length / 0.8
    seat_h = rng.uniform(0.42, 0.48) * scale if kind == "chair" else rng.uniform(0.4, 0.47) * scale
    J = rig.J

    # seated pose: thighs on the seat, shanks about vertical, feet flat
    knee_z = rig.ankle_height + np.linalg.norm(rig.leg_b[0])
    arms = _arm_pose(rig, 0.35, 0.12, 1.25, -0.15, None)
    root_z = seat_h + 0.12
    for _ in range(2):
        hip_z = root_z + J[rig.hip[0], 2] - J[0, 2]
        thigh = np.sqrt(max(np.sum(rig.leg_a[0] ** 2) - (hip_z - knee_z) ** 2, 0.04))
        back = thigh + 0.03
        seated = _pose(
            rig,
            drop=rig.stand_height - 0.01 - root_z,
            back=back,
            pitch=-0.05,
            lean=0.12,
            neck=0.05,
            arms=arms,
            flat=0.3,
        )
        posed = rig.forward(*_compose(rig, _static_plan(rig, [seated])), with_vertices=True)
        v = posed.vertices[0].astype(np.float64)
        parts = rig.body.contact_parts
        vpart = rig.body.part_of_vertex()
        seat_side = np.isin(
            vpart, [parts.index(p) for p in ("pelvis", "left_thigh", "right_thigh")]
        )
        root_z += seat_h - v[seat_side, 2].min() - 0.006  # buttocks sink a few mm into the seat

    # seat placement from the seated body (root at the origin facing -y: forward u = -y)
    root_xy = _static_plan(rig, [seated]).root_xy[0]
    u = -(v[:, 1] - root_xy[1])
    lateral = v[:, 0] - root_xy[0]
    rear = u[seat_side & (v[:, 2] < seat_h + 0.05)].min() - rng.uniform(0.0, 0.02)
    knee_u = float(-(posed.joints[0, rig.knee, 1] - root_xy[1]).mean())
    if kind == "chair":
        width = rng.uniform(0.44, 0.52)
        above = (v[:, 2] > seat_h + 0.03) & (np.abs(lateral) < width / 2 + 0.02)
        rear = min(rear, u[above].min() - 0.06)  # backrest (<= 5 cm thick) behind the back
        depth = float(np.clip(knee_u - 0.07 - rear, 0.3, 0.46))
        obj = _chair(width, depth, seat_h, rng.uniform(0.035, 0.05), rng.uniform(0.35, 0.5), rng)
        seat_front = rear + depth
    elif kind == "box":
        depth = float(np.clip(knee_u - 0.07 - rear, 0.3, 0.45))
        obj = _box(rng.uniform(0.4, 0.5), depth, seat_h)
        seat_front = rear + depth
    else:
        radius = float(np.clip(rng.uniform(0.19, 0.25), 0.15, (knee_u - 0.06 - rear) / 2))
        obj = _cylinder(radius, seat_h)
        seat_front = rear + 2 * radius
    centre_u = (rear + seat_front) / 2  # seat centre, ahead of the seated pelvis [m]
    pos = np.array([root_xy[0], root_xy[1] - centre_u, 0.0]) + obj.com_build
    front = seat_front - back  # seat front edge, ahead of the feet [m]

    # walk towards the seat facing it, stop with the toes clear of it, turn around in three
    # steps that end with the feet at their seated place, sit down with the feet in place
    turn = 1.0 if rng.random() < 0.5 else -1.0
    approach = -turn * np.pi
    feet_final = np.zeros(2)
    stop = feet_final + max(0.0, front + 0.03 + rig.toe) * _forward(0.0)[:2]
    step = rng.uniform(0.3, 0.4) * scale
    w0, w1 = ph["walk"]
    n = _step_count(w1 - w0)
    distance = (n - 1) * step if n >= 2 else 0.0
    feet = _Feet(rig, stop - distance * _forward(approach)[:2], approach)
    _walk(feet, w0, w1, yaw=approach, step=step, first=int(rng.integers(2)))
    t0, t1 = ph["turn"]
    first = 0 if turn > 0 else 1
    slot = (t1 - t0) / 3
    turn_steps = (
        (first, (stop + feet_final) / 2, approach + turn * np.pi / 2),
        (1 - first, feet_final, 0.0),
        (first, feet_final, 0.0),
    )
    for i, (side, centre, yaw) in enumerate(turn_steps):
        feet.step(side, t0 + i * slot, t0 + (i + 0.9) * slot, centre, yaw, lift=0.05)

    s0, s1 = ph["sit"]
    mid = _pose(
        rig,
        drop=0.45 * seated["drop"],
        back=0.55 * back,
        pitch=0.3,
        lean=0.55,
        neck=-0.1,
        arms=_arm_pose(rig, 0.6, 0.12, 1.0, 0.0, None),
    )
    poses = [(0.0, _pose(rig)), (s0, _pose(rig)), (s0 + 0.45 * (s1 - s0), mid), (s1, seated)]
    keys = _keys(poses)
    swings = [(w0, _relaxed_arms(rig))]
    for side_steps, sign in ((feet.steps[0], -1.0), (feet.steps[1], 1.0)):
        for a, b, *_ in side_steps:
            if b <= w1 + 1e-9:
                swings.append(((a + b) / 2, _relaxed_arms(rig, sign * 0.3)))
    swings = sorted(swings, key=lambda k: k[0]) + [(w1, _relaxed_arms(rig))]
    keys["arms"] = swings + [k for k in keys["arms"] if k[0] >= s0]
    plan = _plan(rig, t, fps, feet, keys)
    return _Scene(plan, obj, np.repeat(pos[None], len(t), 0), rot.identity(len(t)))


# --- contacts, camera, assembly --------------------------------------------------------------


def _contacts(rig: _Rig, obj: _Object, vertices: np.ndarray, pos, quat) -> np.ndarray:
    """(T, C) bool: per contact part, whether a (subsampled) vertex is within
    ``CONTACT_DISTANCE`` of the object surface. vertices (T, V, 3) world [m]."""
    points = vertices[:, rig.sample].astype(np.float64)  # (T, S, 3)
    radius = float(np.linalg.norm(np.maximum(np.abs(obj.lo), np.abs(obj.hi))))
    near_centre = np.linalg.norm(points - pos[:, None], axis=-1) < radius + CONTACT_DISTANCE
    frame, index = np.nonzero(near_centre)  # only these can touch the object
    local = rot.rotate(rot.conjugate(quat[frame]), points[frame, index] - pos[frame])
    touching = obj.sdf(local) < CONTACT_DISTANCE
    out = np.zeros((len(vertices), len(rig.body.contact_parts)), dtype=bool)
    out[frame[touching], rig.sample_part[index[touching]]] = True
    return out


def _camera(rng, spec: SynthSpec, focus: np.ndarray, heading: float) -> Camera:
    """Static pinhole camera 3-4 m in front of the person (farther when the action needs it),
    looking at the action from a seeded direction and height, with every focus point (N, 3)
    inside the image (5% margin)."""
    T, W, H = spec.frames, spec.width, spec.height
    hfov = np.deg2rad(rng.uniform(50.0, 65.0))
    fx = (W / 2) / np.tan(hfov / 2)
    intrinsic = np.array([fx, fx, W / 2, H / 2])
    lo, hi = focus.min(axis=0), focus.max(axis=0)
    target = (lo + hi) / 2
    direction = _forward(heading + rng.uniform(-1.1, 1.1))
    height = rng.uniform(1.0, 1.7)
    distance = rng.uniform(3.0, 4.0)
    for _ in range(40):
        eye = target + distance * direction
        eye[2] = height
        z = _unit(target - eye)
        x = _unit(np.cross(z, _Z))
        R = np.stack([x, np.cross(z, x), z])
        pc = (focus - eye) @ R.T
        depth = np.maximum(pc[:, 2], 1e-6)
        u = fx * pc[:, 0] / depth + W / 2
        v = fx * pc[:, 1] / depth + H / 2
        inside = (u > 0.05 * W) & (u < 0.95 * W) & (v > 0.05 * H) & (v < 0.95 * H)
        if np.all(pc[:, 2] > 1.0) and inside.all():
            break
        distance *= 1.08
    extrinsic = np.concatenate([R, (-R @ eye)[:, None]], axis=1)
    return Camera(
        intrinsics=np.repeat(intrinsic[None], T, 0).astype(np.float32),
        world_to_camera=np.repeat(extrinsic[None], T, 0).astype(np.float32),
        width=int(W),
        height=int(H),
    )


def _random_shape(body: AnnyBody, rng) -> np.ndarray:
    """(P,) phenotype of a random adult (about 1.5-1.9 m tall)."""
    ranges = {
        "gender": (0.0, 1.0),
        "age": (0.6, 0.9),
        "muscle": (0.3, 0.7),
        "weight": (0.3, 0.7),
        "height": (0.3, 0.45),
        "proportions": (0.3, 0.7),
    }
    return np.array(
        [rng.uniform(*ranges.get(k, (0.5, 0.5))) for k in body.shape_labels], dtype=np.float32
    )


def _to_world(
    scene: _Scene, yaw: float, offset: np.ndarray
) -> tuple[_Plan, np.ndarray, np.ndarray]:
    """Rotate the task frame by ``yaw`` about +z and move it by ``offset`` (2,) on the floor."""
    q = _qz(yaw)
    shift = np.append(offset, 0.0)
    p = scene.plan
    root = rot.rotate(q, np.concatenate([p.root_xy, np.zeros((len(p.root_xy), 1))], 1)) + shift
    plan = dataclasses.replace(
        p,
        root_xy=root[:, :2],
        yaw=p.yaw + yaw,
        ankle=rot.rotate(q, p.ankle) + shift,
        foot_yaw=p.foot_yaw + yaw,
    )
    pos = rot.rotate(q, scene.obj_pos) + shift
    quat = rot.normalize(rot.multiply(q, scene.obj_quat))
    return plan, pos, quat


_BUILDERS = {"lift": _lift, "carry": _carry, "push": _push, "sit": _sit, "pull": _pull}
_CHUNK = 256  # frames skinned at once


def generate(spec: SynthSpec, body: AnnyBody | None = None) -> Sequence:
    """The ground-truth sequence of a synthetic spec (a ``SynthSpec`` or its dict form),
    deterministic for a given spec.

    ``body`` defaults to the shared ``AnnyBody.load()``. The result has one ``kinematic``
    trajectory; ``source_uri`` / ``source_sha256`` are left empty for the caller to set, ``qc``
    is empty.
    """
    if isinstance(spec, dict):
        spec = SynthSpec.from_dict(spec)
    body = AnnyBody.load() if body is None else body
    rng = np.random.default_rng([spec.seed, MOTIONS.index(spec.motion), OBJECTS.index(spec.object)])
    rig = _Rig(body, _random_shape(body, rng))
    T = spec.frames
    t = np.arange(T, dtype=np.float64) / spec.fps
    scene = _BUILDERS[spec.motion](rig, rng, spec.object, t, float(spec.fps))
    plan, obj_pos, obj_quat = _to_world(
        scene, rng.uniform(-np.pi, np.pi), rng.uniform(-1.0, 1.0, 2)
    )
    root_pos, joint_rot = _compose(rig, plan)
    posed = rig.forward(root_pos, joint_rot)

    # contacts and camera framing need the skinned mesh: a bounded number of frames at a time
    contacts = np.zeros((T, len(body.contact_parts)), dtype=bool)
    focus = []
    step = max(1, T // 20)
    for start in range(0, T, _CHUNK):
        chunk = slice(start, min(start + _CHUNK, T))
        vertices = rig.forward(root_pos[chunk], joint_rot[chunk], with_vertices=True).vertices
        contacts[chunk] = _contacts(rig, scene.obj, vertices, obj_pos[chunk], obj_quat[chunk])
        focus.append(vertices[(-start) % step :: step, ::40].reshape(-1, 3))
    mesh = scene.obj.mesh.vertices
    focus.append(
        (rot.rotate(obj_quat[::step, None], mesh[None]) + obj_pos[::step, None]).reshape(-1, 3)
    )
    camera = _camera(rng, spec, np.concatenate(focus).astype(np.float64), float(plan.yaw[-1]))

    joint_rot = rot.normalize(joint_rot).astype(np.float32)
    frame_index = np.arange(T, dtype=np.int32)
    trajectory = Trajectory(
        kind="kinematic",
        frame_index=frame_index,
        source_frame_index=frame_index.copy(),
        source_time=frame_index.astype(np.float64) / float(spec.fps),
        body=BodyTrack(
            shape=rig.shape.copy(),
            root_pos=root_pos.astype(np.float32),
            root_quat=joint_rot[:, 0].copy(),
            joint_rot=joint_rot,
            joint_pos=posed.joints,
            hand_pos=posed.hand_pos,
        ),
        object=ObjectTrack(
            pos=obj_pos.astype(np.float32),
            quat=rot.normalize(obj_quat).astype(np.float32),
            health=np.ones(T, dtype=np.float32),
            mode=np.full(T, TRACKER_MODES.index("ground_truth"), dtype=np.int8),
        ),
        camera=camera,
        contacts=contacts,
    )
    return Sequence(
        sequence_id=spec.sequence_id,
        fps=float(spec.fps),
        source_uri="",
        source_sha256="",
        body_model=body.name,
        mesh=scene.obj.mesh,
        trajectories={"kinematic": trajectory},
    )


def ground_truth_vertices(
    seq: Sequence, body: AnnyBody | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World vertices of a sequence's kinematic trajectory: body (T, V, 3) and object (T, O, 3)
    float32 [m]."""
    body = AnnyBody.load() if body is None else body
    traj = seq.trajectories["kinematic"]
    posed = body.forward(
        traj.body.shape, traj.body.root_pos, traj.body.joint_rot, with_vertices=True
    )
    obj = rot.rotate(traj.object.quat[:, None], seq.mesh.vertices[None]) + traj.object.pos[:, None]
    return posed.vertices, obj.astype(np.float32)
