"""Plain data types that flow between the stages and into the dataset contract.

Conventions (the same as schema hahoi-v1): metres, seconds, radians; z-up world with the ground
plane at z = 0 and gravity along -z; quaternions are **xyzw** and unit length; every array is
float32 unless stated otherwise. ``T`` is the number of frames of a sequence, ``J`` the number of
body joints of the body model, ``P`` the number of shape parameters, ``C`` the number of contact
parts.

These are data, not behaviour: stages build them, writers serialise them, readers rebuild them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hahoi_batch.layout import TRAJECTORY_KINDS  # noqa: F401 - the values of Trajectory.kind

DEFAULT_OBJECT_DENSITY = 500.0
"""kg/m^3 for objects whose mass is unknown (wood / hollow plastic is 300-700)."""

TRACKER_MODES = ("healthy", "degraded", "reregister", "interpolated", "ground_truth", "simulated")
"""Per-frame object tracking mode, stored as a dictionary-encoded string."""


@dataclass
class Camera:
    """Pinhole camera per frame.

    intrinsics: (T, 4) fx, fy, cx, cy [pixels] of the *original* (upright, unresized) video frame.
    world_to_camera: (T, 3, 4) [R | t] with x_cam = R @ x_world + t; camera looks along +z,
        x right, y down (OpenCV convention).
    width, height: image size [pixels] of the upright video.
    """

    intrinsics: np.ndarray
    world_to_camera: np.ndarray
    width: int
    height: int


@dataclass
class BodyTrack:
    """Body-model motion over a sequence.

    shape: (P,) shape parameters of the body model (one per sequence).
    root_pos: (T, 3) world position of joint 0 [m].
    root_quat: (T, 4) world orientation of joint 0, xyzw.
    joint_rot: (T, J, 4) joint rotations, xyzw, each relative to its parent joint and to the rest
        pose (identity = rest); entry 0 is the root's world rotation, equal to ``root_quat``.
    joint_pos: (T, J, 3) world joint positions [m] (forward kinematics of the above).
    hand_pos: (T, 2, 21, 3) left and right hand keypoints in MediaPipe hand order [m], world.
    """

    shape: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_rot: np.ndarray
    joint_pos: np.ndarray
    hand_pos: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])


@dataclass
class ObjectMesh:
    """Metric object mesh in its canonical (object) frame, centred at its centre of mass.

    vertices: (V, 3) float32 [m], already multiplied by ``scale``.
    faces: (F, 3) int32 triangle indices.
    scale: metric scale s* applied to the canonical template (1.0 for a metric template).
    category: free-form object category ("box", "chair", ...).
    hulls: convex pieces for collision, each a (vertices (H, 3), faces (G, 3)) pair in the object
        frame; empty when not decomposed yet.
    mass: [kg]; None = volume x ``DEFAULT_OBJECT_DENSITY``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    scale: float = 1.0
    category: str = "object"
    mass: float | None = None
    hulls: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


@dataclass
class ObjectTrack:
    """Object pose per frame in the world frame.

    pos: (T, 3) world position of the object frame origin [m].
    quat: (T, 4) world orientation, xyzw.
    health: (T,) tracker health h in [0, 1] (1.0 for ground truth).
    mode: (T,) int8 index into ``TRACKER_MODES``.
    """

    pos: np.ndarray
    quat: np.ndarray
    health: np.ndarray
    mode: np.ndarray


@dataclass
class Trajectory:
    """One kind of trajectory (kinematic, physics or coarse) of one sequence: what one set of
    ``frames.parquet`` rows holds.

    kind: one of ``TRAJECTORY_KINDS``.
    frame_index: (T,) int32 0..T-1, contiguous; timestamp = frame_index / fps.
    source_frame_index: (T,) int32 index of the frame in the decoded source video.
    source_time: (T,) float64 presentation time of that frame in the source video [s].
    contacts: (T, C) bool per body part (part names in the body model), in contact with the object.
    """

    kind: str
    frame_index: np.ndarray
    source_frame_index: np.ndarray
    source_time: np.ndarray
    body: BodyTrack
    object: ObjectTrack
    camera: Camera
    contacts: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.frame_index.shape[0])


SIMULATION_STATUS = ("success", "failed", "infeasible")
"""``Simulation.status``: the rollout tracked the whole reference; it met a failure criterion
(body / object error, fallen root); the reference could not be simulated at all."""


@dataclass
class Simulation:
    """What the physics stage simulated for one sequence: enough to replay tau_phys exactly.

    status: one of ``SIMULATION_STATUS``; reason: why the sequence is not simulation-ready (None on
    success); controller / engine: e.g. ``mpc`` / ``mujoco`` or ``ppo`` / ``newton``;
    model_mjb: (n,) uint8, the compiled MuJoCo model (``mujoco.MjModel.from_binary_path``; written
    by ``mujoco_version``), humanoid + object hulls + ground, empty where none was built;
    mjcf: the humanoid's MJCF (without actuators; PD gains are in the model); control_fps [Hz]
    and substeps: one PD target per control step, held for ``substeps`` physics steps of
    ``1 / (control_fps * substeps)`` s; initial_state: (nstate,) float64 ``mjSTATE_FULLPHYSICS``
    state at the first frame; controls: (Tc - 1, D) PD targets [rad] of the D hinges (actuator
    order), empty when not recorded; qpos: (Tc, nq) MuJoCo ``qpos`` the engine computed at every
    control step, stored where MuJoCo's C engine would not replay it bit for bit (MuJoCo Warp
    worlds); empty: ``dataset.replay`` reproduces it; settings: the simulation settings as plain
    values.
    """

    status: str
    reason: str | None
    controller: str
    engine: str
    mujoco_version: str = ""
    model_mjb: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    mjcf: str = ""
    control_fps: float = 30.0
    substeps: int = 1
    initial_state: np.ndarray = field(default_factory=lambda: np.zeros(0))
    controls: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    settings: dict = field(default_factory=dict)

    @property
    def sim_ready(self) -> bool:
        return self.status == "success"

    @staticmethod
    def mjb_of(model) -> np.ndarray:
        """(n,) uint8 MJB bytes of a ``mujoco.MjModel`` (for ``model_mjb``)."""
        import mujoco

        buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        return buf

    def mj_model(self):
        """The stored ``mujoco.MjModel`` (needs ``mujoco``; ``mujoco_version`` for bit-identical steps)."""
        import mujoco

        if not self.model_mjb.size:
            raise ValueError(f"this simulation record ({self.controller} on {self.engine}) holds no MuJoCo model")
        return mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": np.asarray(self.model_mjb, np.uint8).tobytes()})


@dataclass
class Sequence:
    """Everything the dataset stores of one converted sequence.

    ``qc`` maps the QC figure names of ``sequences.parquet`` (without the ``qc_`` prefix) to values;
    absent figures are written as null.
    """

    sequence_id: str
    fps: float
    source_uri: str
    source_sha256: str
    body_model: str
    mesh: ObjectMesh
    trajectories: dict[str, Trajectory]
    qc: dict[str, float | bool | int | None] = field(default_factory=dict)
    config_hash: str = ""
    code_version: str = ""
    simulation: Simulation | None = None

    @property
    def sim_ready(self) -> bool:
        """A physics trajectory that tracked the whole reference exists (the USD scene animates it)."""
        return self.simulation is not None and self.simulation.sim_ready and "physics" in self.trajectories

    @property
    def num_frames(self) -> int:
        return next(iter(self.trajectories.values())).num_frames


def replace(obj, **changes):
    """``dataclasses.replace`` re-exported, so stages need one import for their types."""
    return dataclasses.replace(obj, **changes)
