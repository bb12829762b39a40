"""A low-dimensional hand-pose prior: per hand, K principal components of the finger rotations.

A ``HandPrior`` decodes K coefficients into the local axis-angle rotations of the 15 finger joints
of one hand (5 fingers x 3 joints, as ``BodyModel.forward``'s ``joint_rot`` uses them):
``pose = mean + coeffs @ components``. A contact optimisation can then pose the fingers through
the coefficients and penalise ``||coeffs / stdev||^2``.

Where the components come from (``hand_priors``):

* **SMPL-X / SMPL-H** model files carry MANO's hand PCA (``hands_components{l,r}`` (45, 45),
  rows are components, and ``hands_mean{l,r}`` (45,), in SMPL's y-up axes and MANO's joint order
  index, middle, pinky, ring, thumb). The first K rows are used, turned into the body frame
  (``bodies.smplx_body.C``: an axis-angle vector ``w`` becomes ``C w``). The per-component
  standard deviation is that of MANO's training coefficients (``hands_coeffs{l,r}``) when the
  file has them, else that of the grasp taxonomy below projected onto the components.
* **Anny** (or a model file without MANO's arrays): PCA fitted to the grasp taxonomy below,
  generated from the body's own rest hand.

Grasp taxonomy (``grasp_taxonomy``)
-----------------------------------

Every pose is built from the rest geometry of each hand, so it works for any body whose finger
joints follow Anny's (``finger1-1.L`` .. ``finger5-3.R``, ``wrist.L``) or SMPL's
(``left_thumb1`` .. ``right_pinky3``, ``left_wrist``) naming, and left and right are mirror
images because each is derived from its own hand:

* palm frame: the palm normal ``n`` is ``(index knuckle - wrist) x (pinky knuckle - wrist)`` for
  a right hand and its opposite for a left hand (the chirality of a hand, whatever its pose), so
  ``n`` points out of the palm; ``r`` points from the pinky knuckle to the index knuckle (radial);
* finger flexion of a joint is a rotation about ``u x n`` (``u``: its bone's rest direction,
  towards the next joint or the fingertip): a positive angle curls the bone towards the palm.
  Angles below are absolute: the rest curl of each joint (the angle between its bone and the
  parent bone, metacarpal = knuckle - wrist) is removed first, so 0 is a straight finger;
* finger spread rotates the knuckle joint about ``n``, away from the middle finger (index by the
  spread angle, middle 0, ring 0.7x, pinky 1.4x);
* thumb: at the base joint (CMC), palmar abduction about ``u1 x n`` (lifts the thumb off the palm
  plane), then opposition about ``n`` (swings it across the palm towards the pinky; negative
  spreads it radially); thumb MCP / IP flexion about ``u x m`` with ``m`` the rest direction from
  the joint to the palm centre (mean of the wrist and the four knuckles).

Angles in degrees (fingers: MCP / PIP / DIP; thumb: abduction / opposition / MCP / IP). In the
precision and lateral grasps the thumb is solved instead (``ik``): a grid search over the thumb's
four angles puts its tip at the target point moved ``gap`` towards the thumb's rest tip (the
object between the pads), preferring small angles.

=====================  ==================================  ======  ==========================  ==
grasp (name prefix)    fingers index..pinky                spread  thumb                       n
=====================  ==================================  ======  ==========================  ==
flat_spread{S}_thumb*  0 / 0 / 0                           0, 10,  in 0/0/0/0,                  6
                                                           20      out 0/-25/0/0
flat_relaxed           15 / 25 / 15                        5       15/10/10/10                  1
power_cylindrical_c*   c x 75/90/60,                       0       c x 40/55/30/40              5
                       c = 0.4, 0.55, 0.7, 0.85, 1
power_adducted_c*      c x 75/90/60, c = 0.55, 0.85        0       10/10/10/10                  2
power_spherical_c*_s*  c x 70/75/45,                       12, 20  c x 75/70/20/25              8
                       c = 0.35, 0.5, 0.65, 0.8
precision_pinch_g*_*   index 40/50/25 .. 25/20/10 (gap     5       ik: index tip,               8
                       0 .. 60 mm); middle..pinky curled           gap 0, 20, 40, 60 mm
                       60/80/50 or relaxed 15/25/15
precision_tripod_g*_*  index, middle as the pinch index;   5       ik: mean of index and        8
                       ring, pinky curled or relaxed               middle tips, gap as pinch
precision_4finger_g*_  index..ring 35/35/20 .. 20/15/10;   5, 15   ik: mean of index..ring      8
s*                     pinky relaxed                               tips, gap 10 .. 70 mm
lateral_c*_g*          c x 70/90/50, c = 0.8, 1            0       ik: index middle phalanx,    4
                                                                   gap 10, 25 mm, abd <= 20
hook_m*_c*             MCP 0, 15; PIP / DIP c x 90/60,     0       straight 0/0/0/0             6
                       c = 0.5, 0.75, 1
=====================  ==================================  ======  ==========================  ==

56 poses per hand. Everything is deterministic (no randomness). With 12 components the taxonomy
is reconstructed to an RMS error of 0.014 rad per joint on Anny (0.013 on the synthetic SMPL-X
hand; largest single joint 0.073 rad; checked in ``tests/bodies/test_hand_prior.py``). Building
it takes ~0.7 s per body (the thumb solves); it is cached per body.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hahoi_batch.geometry import rotations as rot

DEFAULT_COMPONENTS = 12
"""Principal components per hand."""

MIN_STDEV = 0.02
"""Floor of a component's standard deviation [rad]: directions the data barely span stay
penalised, but not infinitely."""

_SIDES = ("left", "right")
_ANNY_FINGERS = ("finger1", "finger2", "finger3", "finger4", "finger5")  # thumb..pinky
_SMPL_FINGERS = ("thumb", "index", "middle", "ring", "pinky")
_MANO_ORDER = ("index", "middle", "pinky", "ring", "thumb")  # MANO's (and SMPL-X's) joint order
_SPREAD_PATTERN = np.array([1.0, 0.0, 0.7, 1.4])  # index..pinky, away from the middle finger


@dataclass(frozen=True, eq=False)
class HandPrior:
    """PCA prior of one hand's finger pose.

    side: ``"left"`` / ``"right"``.
    joints: (H,) body-model joint indices of the finger joints it poses (H = 15): Anny's
        thumb..pinky, base to tip; SMPL's in MANO's order (index, middle, pinky, ring, thumb).
    mean: (3H,) mean pose: axis-angle [rad] local rotations (as ``joint_rot`` uses, relative to
        the parent and the rest pose, in the body frame's rest axes), joint after joint.
    components: (K, 3H) orthonormal rows (principal directions) [rad per unit coefficient].
    stdev: (K,) standard deviation of each coefficient over the data the prior came from [rad].
    source: ``"mano"`` (the model file's components) or ``"grasp-taxonomy"``.
    """

    side: str
    joints: np.ndarray
    mean: np.ndarray
    components: np.ndarray
    stdev: np.ndarray
    source: str

    def __post_init__(self):
        H = len(self.joints)
        K = len(self.stdev)
        if np.shape(self.mean) != (3 * H,) or np.shape(self.components) != (K, 3 * H):
            raise ValueError(f"HandPrior: mean {np.shape(self.mean)} / components "
                             f"{np.shape(self.components)} do not fit {H} joints and "
                             f"{K} components")
        for name, dtype in (("joints", np.int64), ("mean", np.float64),
                            ("components", np.float64), ("stdev", np.float64)):
            value = np.array(getattr(self, name), dtype=dtype)  # a private, read-only copy
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def num_components(self) -> int:
        """K."""
        return len(self.stdev)

    def decode(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(..., K) coefficients -> (..., H, 3) axis-angle [rad]; differentiable, in the dtype and
        on the device of ``coeffs``."""
        # copies: the arrays are read-only, which torch cannot wrap
        comp = torch.from_numpy(self.components.copy()).to(coeffs.device, coeffs.dtype)
        mean = torch.from_numpy(self.mean.copy()).to(coeffs.device, coeffs.dtype)
        return (mean + coeffs @ comp).reshape(*coeffs.shape[:-1], len(self.joints), 3)

    def encode(self, axis_angle: np.ndarray) -> np.ndarray:
        """(..., H, 3) axis-angle [rad] -> (..., K) least-squares coefficients (for orthonormal
        components, the projection onto them)."""
        x = np.asarray(axis_angle, dtype=np.float64)
        if x.shape[-2:] != (len(self.joints), 3):
            raise ValueError(f"axis_angle must be (..., {len(self.joints)}, 3), got {x.shape}")
        flat = x.reshape(*x.shape[:-2], -1) - self.mean
        return flat @ np.linalg.pinv(self.components)


# --- hand layout and rest geometry -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Hand:
    """Rest geometry of one hand (body frame, metres).

    chains: (5, 3) joint indices, thumb..pinky x (base, middle, distal).
    slots: (5, 3) position of each chain joint in the prior's joint order.
    points: (5, 4, 3) rest positions of each finger's three joints and its tip.
    wrist: (3,); centre: (3,) palm centre; n: (3,) palm normal (out of the palm); r: (3,) radial.
    flex_axes: (5, 3, 3) unit flexion axes; rest_curl: (5, 3) rest flexion [rad] (thumb CMC 0).
    spread_axes: (4, 3) per finger index..pinky, +-n signed to spread away from the middle finger.
    abd_axis, opp_axis: (3,) the thumb's CMC palmar-abduction and opposition axes.
    """

    chains: np.ndarray
    slots: np.ndarray
    points: np.ndarray
    wrist: np.ndarray
    centre: np.ndarray
    n: np.ndarray
    r: np.ndarray
    flex_axes: np.ndarray
    rest_curl: np.ndarray
    spread_axes: np.ndarray
    abd_axis: np.ndarray
    opp_axis: np.ndarray


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _layout(names: tuple[str, ...], side: str) -> tuple[str, np.ndarray, np.ndarray, int]:
    """(naming, chains (5, 3) thumb..pinky, joints (15,) in the prior's order, wrist joint) of
    one hand; ``naming`` is ``"anny"`` or ``"smpl"``."""
    index = {name: j for j, name in enumerate(names)}
    code = side[0].upper()
    anny = [[f"{f}-{k}.{code}" for k in (1, 2, 3)] for f in _ANNY_FINGERS]
    smpl = [[f"{side}_{f}{k}" for k in (1, 2, 3)] for f in _SMPL_FINGERS]
    if all(n in index for row in anny for n in row) and f"wrist.{code}" in index:
        chains = np.array([[index[n] for n in row] for row in anny])
        return "anny", chains, chains.reshape(-1), index[f"wrist.{code}"]
    if all(n in index for row in smpl for n in row) and f"{side}_wrist" in index:
        chains = np.array([[index[n] for n in row] for row in smpl])
        order = np.array([index[f"{side}_{f}{k}"] for f in _MANO_ORDER for k in (1, 2, 3)])
        return "smpl", chains, order, index[f"{side}_wrist"]
    raise ValueError(
        f"hand prior: unknown finger joint naming for the {side} hand; expected Anny's "
        f"({anny[1][0]!r} .. {anny[4][2]!r}, 'wrist.{code}') or SMPL's ({smpl[1][0]!r} .. "
        f"{smpl[4][2]!r}, '{side}_wrist'); the body has {', '.join(names[:8])}, ...")


def _signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle [rad] from a to b about ``axis`` (vectors (..., 3), compared in the axis' plane)."""
    return np.arctan2(np.sum(np.cross(a, b) * axis, axis=-1), np.sum(a * b, axis=-1))


def _hand_geometry(body, side: str) -> _Hand:
    """The palm frame, flexion / spread / thumb axes and rest curl of one hand (module docstring),
    from the body's default shape."""
    _, chains, joints, wrist_j = _layout(tuple(body.joint_names), side)
    s = _SIDES.index(side)
    shape = body.default_shape()
    J = len(body.joint_names)
    rest = body.rest(shape).joints.astype(np.float64)
    # fingertips are points on the mesh, which only forward gives (the identity pose is the rest)
    tips = body.forward(shape, np.zeros((1, 3)), rot.identity(1, J)).hand_pos[0, s, 4::4]
    points = np.concatenate([rest[chains], np.asarray(tips, np.float64)[:, None]], axis=1)
    wrist = rest[wrist_j]
    knuckles = points[1:, 0]  # index..pinky base joints
    normal = np.cross(knuckles[0] - wrist, knuckles[3] - wrist)
    n = _unit(normal if side == "right" else -normal)
    distal = _unit(knuckles[1] - wrist)
    n = _unit(n - (n @ distal) * distal)
    r = _unit(knuckles[0] - knuckles[3])
    centre = np.vstack([wrist, knuckles]).mean(axis=0)

    u = _unit(points[:, 1:] - points[:, :-1])  # (5, 3, 3) bone direction of each joint
    parent_u = np.concatenate([_unit(points[:, :1] - wrist), u[:, :-1]], axis=1)
    flex = np.empty((5, 3, 3))
    flex[1:] = _unit(np.cross(u[1:], n))
    towards_centre = centre - points[0, :3]  # thumb joints curl towards the palm centre
    towards_centre -= np.sum(towards_centre * u[0], axis=-1, keepdims=True) * u[0]
    flex[0] = _unit(np.cross(u[0], towards_centre))
    flex[0, 0] = _unit(np.cross(u[0, 0], n))  # CMC: palmar abduction
    curl = _signed_angle(parent_u, u, flex)
    curl[0, 0] = 0.0  # the thumb base has no straight reference: its angles are relative to rest

    lateral = np.stack([r, np.zeros(3), -r, -r])  # index..pinky spread directions
    spread = np.where((np.cross(n, u[1:, 0]) * lateral).sum(-1, keepdims=True) >= 0, n, -n)
    opp = n if np.cross(n, u[0, 0]) @ r < 0 else -n  # swing the thumb towards the pinky
    position = {int(j): i for i, j in enumerate(joints)}
    slots = np.array([[position[int(j)] for j in row] for row in chains])
    return _Hand(chains=chains, slots=slots, points=points, wrist=wrist, centre=centre, n=n, r=r,
                 flex_axes=flex, rest_curl=curl, spread_axes=spread, abd_axis=flex[0, 0],
                 opp_axis=opp)


# --- grasp taxonomy --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Grasp:
    """One taxonomy pose: fingers (4, 3) index..pinky MCP/PIP/DIP flexion [deg], spread [deg],
    thumb (abduction, opposition, MCP, IP) [deg] or, with ``target`` set, solved: tip at the
    target (``"index"``, ``"tripod"``, ``"four"``: mean of those fingertips; ``"lateral"``: the
    index middle phalanx) moved ``gap`` [m] towards the thumb's rest tip, its abduction at most
    ``abd_max`` [deg]."""

    name: str
    fingers: tuple
    spread: float = 0.0
    thumb: tuple = (0.0, 0.0, 0.0, 0.0)
    target: str | None = None
    gap: float = 0.0
    abd_max: float = 80.0


_FIST = np.array([75.0, 90.0, 60.0])
_SPHERE = np.array([70.0, 75.0, 45.0])
_RELAXED = (15.0, 25.0, 15.0)
_CURLED = (60.0, 80.0, 50.0)


def _taxonomy_spec() -> list[_Grasp]:
    """The grasps of the module docstring's table, in its order."""
    g: list[_Grasp] = []
    four = lambda row: (tuple(row),) * 4  # noqa: E731  same flexion on index..pinky
    for spread in (0, 10, 20):
        for thumb, label in (((0, 0, 0, 0), "in"), ((0, -25, 0, 0), "out")):
            g.append(_Grasp(f"flat_spread{spread:02d}_thumb_{label}", four((0, 0, 0)), spread,
                            thumb))
    g.append(_Grasp("flat_relaxed", four(_RELAXED), 5, (15, 10, 10, 10)))
    for c in (0.4, 0.55, 0.7, 0.85, 1.0):
        g.append(_Grasp(f"power_cylindrical_c{c * 100:03.0f}", four(c * _FIST), 0,
                        tuple(c * np.array([40, 55, 30, 40]))))
    for c in (0.55, 0.85):
        g.append(_Grasp(f"power_adducted_c{c * 100:03.0f}", four(c * _FIST), 0, (10, 10, 10, 10)))
    for c in (0.35, 0.5, 0.65, 0.8):
        for spread in (12, 20):
            g.append(_Grasp(f"power_spherical_c{c * 100:03.0f}_s{spread}", four(c * _SPHERE),
                            spread, tuple(c * np.array([75, 70, 20, 25]))))
    pinch_index = ((40, 50, 25), (35, 40, 20), (30, 30, 15), (25, 20, 10))
    for gap, index in zip((0.0, 0.02, 0.04, 0.06), pinch_index):
        for rest, label in ((_CURLED, "curled"), (_RELAXED, "relaxed")):
            mm = f"g{gap * 1000:02.0f}"
            g.append(_Grasp(f"precision_pinch_{mm}_{label}", (index, rest, rest, rest), 5,
                            target="index", gap=gap))
            g.append(_Grasp(f"precision_tripod_{mm}_{label}", (index, index, rest, rest), 5,
                            target="tripod", gap=gap))
    quad = ((35, 35, 20), (30, 28, 16), (25, 21, 13), (20, 15, 10))
    for gap, row in zip((0.01, 0.03, 0.05, 0.07), quad):
        for spread in (5, 15):
            g.append(_Grasp(f"precision_4finger_g{gap * 1000:02.0f}_s{spread:02d}",
                            (row, row, row, _RELAXED), spread, target="four", gap=gap))
    for c in (0.8, 1.0):
        for gap in (0.01, 0.025):
            g.append(_Grasp(f"lateral_c{c * 100:03.0f}_g{gap * 1000:02.0f}",
                            four(c * np.array([70, 90, 50])), 0, target="lateral", gap=gap,
                            abd_max=20.0))
    for mcp in (0, 15):
        for c in (0.5, 0.75, 1.0):
            g.append(_Grasp(f"hook_m{mcp:02d}_c{c * 100:03.0f}", four((mcp, 90 * c, 60 * c))))
    return g


def _aa_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3) unit axes, (...) angles [rad] -> (..., 4) xyzw."""
    return rot.from_axis_angle(axis * np.asarray(angle, np.float64)[..., None])


def _finger_quats(hand: _Hand, fingers: np.ndarray, spread: float) -> np.ndarray:
    """(4, 3) index..pinky flexion [rad], spread [rad] -> (4, 3, 4) local rotations."""
    q = _aa_quat(hand.flex_axes[1:], fingers - hand.rest_curl[1:])
    q[:, 0] = rot.multiply(_aa_quat(hand.spread_axes, spread * _SPREAD_PATTERN), q[:, 0])
    return q


def _thumb_quats(hand: _Hand, thumb: np.ndarray) -> np.ndarray:
    """(..., 4) abduction, opposition, MCP, IP [rad] -> (..., 3, 4) thumb local rotations."""
    thumb = np.asarray(thumb, np.float64)
    cmc = rot.multiply(_aa_quat(hand.opp_axis, thumb[..., 1]),
                       _aa_quat(hand.abd_axis, thumb[..., 0]))
    rest = _aa_quat(hand.flex_axes[0, 1:], thumb[..., 2:] - hand.rest_curl[0, 1:])
    return np.concatenate([cmc[..., None, :], rest], axis=-2)


def _chain_points(points: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """Forward kinematics of one finger from its rest ``points`` (4, 3) (three joints and the
    tip) and local rotations (..., 3, 4) -> (..., 4, 3) posed points (the knuckle's parent at
    rest, as in ``BodyModel.forward``)."""
    out = np.empty((*quats.shape[:-2], 4, 3))
    out[..., 0, :] = points[0]
    world = rot.identity(*quats.shape[:-2])
    for k in range(3):
        world = rot.multiply(world, quats[..., k, :])
        out[..., k + 1, :] = out[..., k, :] + rot.rotate(world, points[k + 1] - points[k])
    return out


_THUMB_LOW = np.radians([-10.0, -25.0, -10.0, -10.0])  # abduction, opposition, MCP, IP
_THUMB_HIGH = np.radians([80.0, 90.0, 60.0, 70.0])


def _thumb_tips(hand: _Hand, grid: np.ndarray) -> np.ndarray:
    """(N, 4) thumb angles [rad] -> (N, 3) thumb tip positions."""
    return _chain_points(hand.points[0], _thumb_quats(hand, grid))[:, 3]


_THUMB_REG = 1e-5
"""Weight [m^2 / rad^2] of the thumb angles in the solve: 1 rad^2 weighs like ~3 mm of tip error."""


def _thumb_grid(hand: _Hand) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The coarse grid of thumb angles (N, 4) [rad] (5 degree steps), its tips (N, 3) and the
    target-free part of the solve's cost (N,)."""
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(_THUMB_LOW, _THUMB_HIGH, (19, 24, 15, 17))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
    tips = _thumb_tips(hand, grid)
    return grid, tips, np.sum(tips**2, axis=1) + _THUMB_REG * np.sum(grid**2, axis=1)


def _solve_thumb(hand: _Hand, coarse: tuple[np.ndarray, np.ndarray, np.ndarray],
                 target: np.ndarray, abd_max: float) -> np.ndarray:
    """Thumb angles (4,) [rad] putting its tip at ``target`` (3,), preferring small angles: the
    best point of the coarse grid, then of a fine grid (1 degree steps) around it."""
    high = _THUMB_HIGH.copy()
    high[0] = min(high[0], np.radians(abd_max))
    grid, tips, base = coarse
    # |tip - target|^2 + reg, less the constant |target|^2
    cost = np.where(grid[:, 0] <= high[0] + 1e-9, base - 2.0 * tips @ target, np.inf)
    offsets = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 4, indexing="ij"), axis=-1)
    fine = np.clip(grid[np.argmin(cost)] + np.radians(1.0) * offsets.reshape(-1, 4),
                   _THUMB_LOW, high)
    tips = _thumb_tips(hand, fine)
    cost = np.sum((tips - target) ** 2, axis=1) + _THUMB_REG * np.sum(fine**2, axis=1)
    return fine[np.argmin(cost)]


def _grasp_pose(hand: _Hand, grasp: _Grasp, coarse: tuple) -> np.ndarray:
    """(15, 3) axis-angle [rad] of one hand in the prior's joint order."""
    fingers = np.radians(np.asarray(grasp.fingers, np.float64))
    q = np.empty((5, 3, 4))
    q[1:] = _finger_quats(hand, fingers, np.radians(grasp.spread))
    if grasp.target is None:
        thumb = np.radians(np.asarray(grasp.thumb, np.float64))
    else:
        posed = np.stack([_chain_points(hand.points[f], q[f]) for f in range(1, 5)])  # (4, 4, 3)
        goal = {"index": posed[0, 3], "tripod": posed[:2, 3].mean(0),
                "four": posed[:3, 3].mean(0), "lateral": posed[0, 1:3].mean(0)}[grasp.target]
        goal = goal + grasp.gap * _unit(hand.points[0, 3] - goal)
        thumb = _solve_thumb(hand, coarse, goal, grasp.abd_max)
    q[0] = _thumb_quats(hand, thumb)
    out = np.empty((15, 3))
    out[hand.slots.reshape(-1)] = rot.to_axis_angle(q).reshape(-1, 3)
    return out


@functools.lru_cache(maxsize=4)
def _taxonomy(body) -> dict[str, np.ndarray]:
    hands = [_hand_geometry(body, side) for side in _SIDES]
    grids = [_thumb_grid(h) for h in hands]
    poses = {g.name: np.stack([_grasp_pose(h, g, grid) for h, grid in zip(hands, grids)])
             for g in _taxonomy_spec()}
    for pose in poses.values():
        pose.setflags(write=False)
    return poses


def grasp_taxonomy(body) -> dict[str, np.ndarray]:
    """The grasp taxonomy of the module docstring on ``body``'s hands (its default shape):
    name -> (2, H, 3) axis-angle [rad] local rotations of the left / right finger joints
    (``HandPrior.joints`` order). Computed once per body (~0.7 s)."""
    return {name: pose.copy() for name, pose in _taxonomy(body).items()}


# --- priors ----------------------------------------------------------------------------------


def _pca(side: str, joints: np.ndarray, data: np.ndarray, num_components: int) -> HandPrior:
    """PCA of (N, 3H) poses: mean, the first K right-singular vectors, their coefficients' std."""
    mean = data.mean(axis=0)
    _, sing, vt = np.linalg.svd(data - mean, full_matrices=True)
    comps = vt[:num_components]
    # a fixed sign per component (largest entry positive), whatever LAPACK returns
    big = np.argmax(np.abs(comps), axis=1)
    comps = comps * np.sign(comps[np.arange(len(comps)), big])[:, None]
    var = np.zeros(num_components)
    var[: min(num_components, len(sing))] = sing[:num_components] ** 2 / max(len(data) - 1, 1)
    return HandPrior(side=side, joints=joints, mean=mean, components=comps,
                     stdev=np.maximum(np.sqrt(var), MIN_STDEV), source="grasp-taxonomy")


def _read_mano(path: Path) -> dict[str, np.ndarray] | None:
    """MANO's hand arrays of an SMPL-X / SMPL-H ``.npz`` (None when it has none)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: hand prior model file not found")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    if not hasattr(data, "files"):
        raise ValueError(f"{path}: not an .npz archive (a single array)")
    with data:
        keys = [f"hands_{kind}{s}" for kind in ("components", "mean") for s in "lr"]
        present = [k for k in keys if k in data.files]
        if not present:
            return None
        if len(present) < len(keys):
            missing = sorted(set(keys) - set(present))
            raise ValueError(f"{path}: has {', '.join(present)} but not {', '.join(missing)}")
        out = {}
        for key in keys + [f"hands_coeffs{s}" for s in "lr"]:
            if key not in data.files:
                continue
            try:
                out[key] = np.asarray(data[key], dtype=np.float64)
            except (ValueError, TypeError) as exc:  # object (pickled) or non-numeric arrays
                raise ValueError(f"{path}: key {key!r} is not a numeric array ({exc})") from exc
    return out


def _mano_prior(path: Path, arrays: dict, body, side: str, joints: np.ndarray,
                num_components: int) -> HandPrior:
    """MANO's first K components of one hand, in the body frame's axes."""
    from hahoi_batch.bodies.smplx_body import C

    s = side[0]
    comps, mean = arrays[f"hands_components{s}"], arrays[f"hands_mean{s}"]
    H = len(joints)
    if comps.ndim != 2 or comps.shape[1] != 3 * H or comps.shape[0] < num_components:
        raise ValueError(f"{path}: hands_components{s} has shape {comps.shape}, expected "
                         f"(>= {num_components}, {3 * H})")
    if mean.shape != (3 * H,):
        raise ValueError(f"{path}: hands_mean{s} has shape {mean.shape}, expected ({3 * H},)")
    if not (np.all(np.isfinite(comps)) and np.all(np.isfinite(mean))):
        raise ValueError(f"{path}: hands_components{s} / hands_mean{s} are not finite")
    # SMPL local rotation L becomes C L C^T in the body frame: axis-angle w -> C w, per joint
    comps = (comps[:num_components].reshape(num_components, H, 3) @ C.T).reshape(num_components, -1)
    mean = (mean.reshape(H, 3) @ C.T).reshape(-1)
    coeffs = arrays.get(f"hands_coeffs{s}")
    if coeffs is not None:  # MANO's training poses in component space
        if coeffs.ndim != 2 or coeffs.shape[1] < num_components or len(coeffs) < 2:
            raise ValueError(f"{path}: hands_coeffs{s} has shape {coeffs.shape}, expected "
                             f"(>= 2, >= {num_components})")
        stdev = coeffs[:, :num_components].std(axis=0, ddof=1)
    else:  # no training coefficients in the file: the taxonomy's spread along these directions
        poses = np.stack(list(_taxonomy(body).values()))[:, _SIDES.index(side)]
        proj = (poses.reshape(len(poses), -1) - mean) @ np.linalg.pinv(comps)
        stdev = proj.std(axis=0, ddof=1)
    return HandPrior(side=side, joints=joints, mean=mean, components=comps,
                     stdev=np.maximum(stdev, MIN_STDEV), source="mano")


def hand_priors(body, num_components: int = DEFAULT_COMPONENTS,
                model_file: str | os.PathLike | None = None) -> tuple[HandPrior, HandPrior]:
    """(left, right) hand priors of ``num_components`` components for ``body``.

    SMPL-X / SMPL-H (SMPL joint names): MANO's own components from ``model_file`` (default: the
    file the body was loaded from, ``body.source``) when it holds ``hands_components{l,r}`` and
    ``hands_mean{l,r}`` (first K rows, turned into the body frame's axes). Anny, or a file
    without them: PCA fitted to ``grasp_taxonomy(body)``. A model file that cannot be read, or
    whose hand arrays have the wrong shapes, raises ValueError (FileNotFoundError when missing)
    naming it; unknown finger joint names raise ValueError.
    """
    H = 15
    if not 1 <= int(num_components) <= 3 * H:
        raise ValueError(f"num_components must be in 1..{3 * H}, got {num_components}")
    K = int(num_components)
    names = tuple(body.joint_names)
    naming = _layout(names, "left")[0]
    joints = [_layout(names, side)[2] for side in _SIDES]
    if model_file is None and naming == "smpl":
        source = getattr(body, "source", None)
        if isinstance(source, (str, os.PathLike)) and Path(source).suffix == ".npz" \
                and Path(source).is_file():
            model_file = source
    arrays = None
    if model_file is not None:
        path = Path(model_file)
        if naming != "smpl":
            raise ValueError(f"{path}: MANO hand components need SMPL finger joints "
                             f"(left_index1, ...); this body names them like Anny")
        arrays = _read_mano(path)
    if arrays is not None:
        left, right = (_mano_prior(path, arrays, body, side, joints[s], K)
                       for s, side in enumerate(_SIDES))
        return left, right
    data = np.stack(list(_taxonomy(body).values()))  # (N, 2, H, 3)
    left, right = (_pca(side, joints[s], data[:, s].reshape(len(data), -1), K)
                   for s, side in enumerate(_SIDES))
    return left, right
