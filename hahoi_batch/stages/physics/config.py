"""Typed configuration of the physics stage (humanoid building, collision geometry, simulation,
residual PD controller, PPO, termination).

Defaults are the seed paper's numbers where the paper gives them (DESIGN.md section 2, physics
bullet, and section 6, physics success) and documented engineering choices elsewhere; each field's
``description`` says which. Units: metres, seconds, radians, kilograms, newtons.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, model_validator

from hahoi_batch.configbase import StageConfig, Strict
from hahoi_batch.structures import DEFAULT_OBJECT_DENSITY


class HumanoidConfig(Strict):
    """How the simulated humanoid is built from a body-model shape (``mjcf.build_humanoid_mjcf``)."""

    density: float = Field(1000.0, gt=0, description="Human body density [kg/m^3] (soft tissue ~1000-1060); link masses = part volume x density, so mass follows the shape.")
    mass_grid_pitch: float = Field(0.0125, gt=0.002, le=0.05, description="Grid spacing [m] of the interior samples that give each link's volume, centre of mass and inertia.")
    min_link_samples: int = Field(40, ge=1, description="Links with fewer interior samples (fingers, thumb, toes) take mass and inertia from their fitted collision geometry instead.")
    friction: float = Field(2.0, gt=0, description="Sliding friction coefficient of the humanoid's geoms (MuJoCo takes the max of the two geoms of a contact). Above skin's ~1 because the hands are flat boxes: the grip that wrapping fingers give a real hand has to come from friction (at 1.0 carried boxes slid out of the palms; synthetic set, docs/benchmarks.md).")
    self_collisions: bool = Field(False, description="Collide the humanoid's links with each other (off: reference motions often graze, and contact-rich self-collision slows the solver).")
    kp_load_per_kg: float = Field(15.0, gt=0, description="PD stiffness of load-bearing joints (legs, spine, chest) per kg of total body mass [N m/rad/kg]: ~1000 N m/rad at 70 kg, enough to stand on PD alone.")
    kp_free_per_kg: float = Field(60.0, gt=0, description="PD stiffness of the other joints (neck, head, arms, hands) per kg of the mass they carry (subtree mass) [N m/rad/kg].")
    kp_min: float = Field(2.0, gt=0, description="Lower bound of any joint's PD stiffness [N m/rad] (finger joints).")
    kd_ratio: float = Field(0.1, gt=0, description="PD damping / stiffness [s] (kd = kd_ratio x kp), a critically-damped-ish time constant for the links' inertias plus armature.")
    armature_per_kg: float = Field(0.002, ge=0, description="Joint armature (reflected rotor inertia) per kg of subtree mass [kg m^2/kg]; keeps small links stable at the simulation step.")
    armature_min: float = Field(0.0005, ge=0, description="Lower bound of a joint's armature [kg m^2].")
    armature_dt: float = Field(1.0 / 120.0, gt=0, description="Step [s] the PD drives must be stable at: armature >= kp x armature_dt^2, so sqrt(kp / I) x dt <= 1 for dt <= armature_dt (MuJoCo integrates PD stiffness explicitly). Keep >= sim.sim_dt.")
    joint_damping: float = Field(0.5, ge=0, description="Passive viscous joint damping [N m s/rad] on every hinge (in addition to the PD damping).")
    effort_limit_per_kp: float = Field(0.5, gt=0, description="Actuator torque limit = effort_limit_per_kp x kp [N m], i.e. the torque at 0.5 rad of target error.")


class CollisionConfig(Strict):
    """Convex decomposition of the object mesh (CoACD, ``collision.decompose``)."""

    max_hulls: int = Field(32, ge=1, description="At most this many convex pieces per object (paper: <= 32 hulls).")
    max_hull_vertices: int = Field(64, ge=4, description="At most this many vertices per hull (paper: <= 64).")
    threshold: float = Field(0.05, gt=0, le=1, description="CoACD concavity threshold (its default; lower = more, finer pieces).")
    resolution: int = Field(2000, ge=100, description="CoACD sampling resolution (its default).")
    preprocess_resolution: int = Field(50, ge=10, description="CoACD manifold pre-processing voxel resolution (its default).")
    seed: int = Field(0, ge=0, description="CoACD random seed, fixed so the decomposition is reproducible.")
    min_coverage: float = Field(0.9, gt=0, le=1, description="Volume share of the mesh the hull union must cover for the object to pass QC.")
    coverage_samples: int = Field(200_000, ge=1000, description="Points sampled in the mesh bounding box to estimate coverage.")


class ObjectConfig(Strict):
    """Rigid object dynamics."""

    density: float = Field(DEFAULT_OBJECT_DENSITY, gt=0, description="Density [kg/m^3] for objects whose mass is unknown (wood / hollow plastic 300-700).")
    friction: float = Field(0.8, gt=0, description="Sliding friction coefficient of the object's hulls.")


class SimConfig(Strict):
    """Newton model and MuJoCo-Warp solver settings."""

    control_fps: float = Field(30.0, gt=0, description="Policy / reference rate [Hz]: one action per reference frame (references are resampled to this rate).")
    substeps: int = Field(4, ge=1, description="Physics steps per control step: sim dt = 1 / (control_fps x substeps) (1/120 s by default).")
    ground_friction: float = Field(1.0, gt=0, description="Sliding friction coefficient of the ground plane.")
    iterations: int = Field(50, ge=1, description="Maximum MuJoCo constraint solver iterations per step (Newton solver; exits early at tolerance, so the cap costs little).")
    ls_iterations: int = Field(25, ge=1, description="Maximum MuJoCo line-search iterations per solver iteration (10 overflowed when a dropped box hit the ground).")
    integrator: Literal["implicitfast", "euler"] = Field("implicitfast", description="MuJoCo integrator; implicitfast treats the PD damping implicitly (stable with stiff gains).")
    cone: Literal["pyramidal", "elliptic"] = Field("elliptic", description="Friction cone model (elliptic: less creep of feet and grasped objects under sustained tangential load).")
    impratio: float = Field(10.0, ge=1, description="MuJoCo frictional-to-normal impedance ratio (> 1 makes friction stiffer, reducing slip of held objects).")
    nconmax: int = Field(160, ge=8, description="Contact points per world the solver can hold (overflow is dropped silently: size generously).")
    njmax: int = Field(800, ge=32, description="Constraint rows per world (contacts x 3 for elliptic / x 4 for pyramidal cones, + joint limits).")
    hand_contact_timeconst: float | None = Field(None, gt=0, description="MuJoCo contact time constant [s] (solref[0]) of the hand links' geoms (MuJoCo's default 0.02 elsewhere). Softer hand contacts stop a penetrating fingertip from kicking a light object away at depth / timeconst m/s. Applied by the mujoco engine only (controller mpc).")
    use_cuda_graph: bool = Field(True, description="Capture the substep loop in a CUDA graph on CUDA devices.")
    device: str | None = Field(None, description="Warp device ('cpu', 'cuda:0'); None = Warp's default device.")

    def solver_options(self) -> dict:
        """Keyword arguments of ``newton.solvers.SolverMuJoCo`` (both engines get these)."""
        return {"solver": "newton", "integrator": self.integrator, "cone": self.cone, "impratio": self.impratio,
                "iterations": self.iterations, "ls_iterations": self.ls_iterations, "njmax": self.njmax, "nconmax": self.nconmax}

    @property
    def sim_dt(self) -> float:
        """Physics step [s]."""
        return 1.0 / (self.control_fps * self.substeps)

    @property
    def control_dt(self) -> float:
        """Control step [s]."""
        return 1.0 / self.control_fps


class RewardConfig(Strict):
    """Imitation reward r = w_pose r_pose + w_vel r_vel + w_contact r_contact + w_obj r_obj, each term
    r_x = exp(-scale_x * e_x) with e_x the mean squared error of that term (paper: exp(-||.||^2)
    kernels; the scales normalise the errors' units)."""

    w_pose: float = Field(0.5, ge=0, description="Weight of the body pose term (paper: 0.5).")
    w_vel: float = Field(0.1, ge=0, description="Weight of the body velocity term (paper: 0.1).")
    w_contact: float = Field(0.2, ge=0, description="Weight of the hand-object contact term (paper: 0.2).")
    w_obj: float = Field(0.2, ge=0, description="Weight of the object pose term (paper: 0.2).")
    scale_pose: float = Field(10.0, gt=0, description="Scale of the mean squared joint position error [1/m^2] (0.1 m RMS -> exp(-0.1)).")
    scale_vel: float = Field(0.1, gt=0, description="Scale of the mean squared joint velocity error [s^2/rad^2].")
    scale_contact: float = Field(1.0, gt=0, description="Scale of the mean squared contact-flag mismatch (flags in {0, 1}).")
    scale_obj: float = Field(20.0, gt=0, description="Scale of the squared object position error [1/m^2] plus rotation error [1/rad^2] / 10.")
    contact_warmup_steps: int = Field(3, ge=0, description="Control steps after a reset before the contact term counts (paper: 3-step warm-up).")


class PPOConfig(Strict):
    """PPO with GAE and separate actor / critic MLPs (paper numbers)."""

    num_envs: int = Field(512, ge=1, description="Parallel environments (Newton worlds) per sequence (paper: 512); a batch of S sequences trains S x num_envs worlds in one model.")
    episode_length: int = Field(150, ge=1, description="Maximum control steps per episode (paper: 150).")
    horizon: int = Field(8, ge=1, description="Rollout steps per environment between updates (paper: 8).")
    minibatch_size: int = Field(256, ge=1, description="Transitions per gradient minibatch (paper: 256).")
    epochs: int = Field(5, ge=1, description="Optimisation epochs per rollout (paper: 5).")
    gamma: float = Field(0.95, gt=0, le=1, description="Discount factor (paper: 0.95).")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda (paper: 0.95).")
    actor_hidden: tuple[int, ...] = Field((2048, 2048, 1024, 1024, 512), description="Actor MLP hidden widths (paper: 2048-2048-1024-1024-512).")
    critic_hidden: tuple[int, ...] = Field((2048, 2048, 1024, 1024, 512), description="Critic MLP hidden widths (paper: same as the actor, separate network).")
    activation: Literal["gelu", "elu", "relu", "tanh"] = Field("gelu", description="Hidden activation (paper: GELU).")
    actor_lr: float = Field(5e-6, gt=0, description="Adam learning rate of the actor (paper: 5e-6).")
    critic_lr: float = Field(1e-4, gt=0, description="Adam learning rate of the critic (paper: 1e-4).")
    action_alpha: float = Field(0.5, gt=0, description="Residual action scale alpha [rad]: q_target = q_ref + alpha * a with a in [-1, 1] (paper: q_ref + alpha a; value not given there).")
    clip_ratio: float = Field(0.2, gt=0, description="PPO probability-ratio clip (standard value).")
    max_grad_norm: float = Field(1.0, gt=0, description="Gradient norm clip per network.")
    init_log_std: float = Field(-2.9, description="Initial log standard deviation of the Gaussian policy (exp(-2.9) ~ 0.055).")
    max_iterations: int = Field(2000, ge=1, description="PPO updates per sequence batch before the final rollout.")
    max_env_steps: int | None = Field(None, ge=1, description="Stop training after this many control steps summed over all worlds (None: no limit).")
    max_wall_seconds: float | None = Field(None, gt=0, description="Stop training after this much wall time [s] in this call (None: no limit).")
    stop_on_success: bool = Field(True, description="Stop training once a deterministic episode (policy mean) from the first frame of every sequence reaches the end without termination (checked on one monitor world per sequence, then confirmed by a full rollout).")
    entropy_coef: float = Field(0.0, ge=0, description="Weight of the policy entropy bonus (0: exploration set by the learnable log-std alone).")
    obs_clip: float = Field(5.0, gt=0, description="Normalised observations are clipped to +-obs_clip standard deviations.")
    checkpoint_interval: int = Field(50, ge=1, description="Write a checkpoint every this many PPO updates (and at the end of training) when a checkpoint directory is given.")
    checkpoint_keep: int = Field(2, ge=1, description="Checkpoints kept in the directory (older ones are deleted).")
    seed: int = Field(0, ge=0, description="Seed of network initialisation and action sampling.")


class FeedForwardConfig(Strict):
    """Feed-forward PD targets from contact-aware inverse dynamics of the reference
    (``inverse.feed_forward``), the nominal controls of the ``mpc`` controller."""

    enabled: bool = Field(True, description="Add the inverse-dynamics torques and the PD damping compensation to the reference targets (off: nominal = q_ref).")
    contact_margin: float = Field(0.03, ge=0, le=0.05, description="Geoms closer than this [m] in the reference may carry contact force: covers the gap between the body mesh's hands, which the reference puts on the object, and the fitted hand boxes that are simulated (1-2 cm on the synthetic pushes).")
    friction: float = Field(0.8, gt=0, description="Friction-pyramid coefficient of the planned contact forces (kept below the simulated friction for margin).")
    regularization: float = Field(1e-3, ge=0, description="Weight of the squared contact forces (in body weights) against the force balance.")
    grip: float = Field(0.5, ge=0, description="Each hand in contact with a held object (off the floor in the reference) presses with at least this many times the object's weight (normal force), so the grasp holds against slip: at 0.5 the object errors of lift / cylinder, carry / box and carry / cylinder fell from 5.6 / 5.4 / 6.7 to 4.5 / 3.9 / 5.3 cm (300 frames, docs/benchmarks.md); pressing a pushed box tipped it.")


class MPCConfig(Strict):
    """Receding-horizon sampling over residual PD targets on MuJoCo's C engine (the ``mpc``
    controller, ``mpc.track``): each control step rolls out ``samples`` perturbations of the
    current plan for ``horizon`` control steps from the simulated state, moves the plan to the mean
    of the ``elite`` cheapest and applies its first step; a drifting or failed simulation rewinds
    and plans again. Defaults: measured on the synthetic set (docs/benchmarks.md)."""

    samples: int = Field(48, ge=1, description="Rollouts per control step (the current plan is one of them).")
    horizon: int = Field(15, ge=1, description="Planning horizon [control steps] (0.5 s at 30 Hz).")
    knots: int = Field(3, ge=1, description="Spline knots of a perturbation over the horizon (linear in between): fewer = smoother, lower-dimensional search.")
    noise_body: float = Field(0.05, ge=0, description="Standard deviation [rad] of the residual perturbation of trunk and leg hinges.")
    noise_arms: float = Field(0.05, ge=0, description="Standard deviation [rad] of the residual perturbation of neck, head, clavicle, arm and wrist hinges (fingers, thumbs and toes follow the nominal).")
    max_residual: float = Field(0.5, gt=0, description="Residuals are clipped to +-max_residual [rad] around the nominal targets.")
    w_body: float = Field(1.0, ge=0, description="Cost weight of the mean squared link position error [1/m^2].")
    w_root: float = Field(10.0, ge=0, description="Cost weight of the root position error [1/m^2] plus root orientation error (1 - <q, q_ref>^2).")
    w_object: float = Field(1.0, ge=0, description="Cost weight of the squared object position error [1/m^2].")
    elite: int = Field(8, ge=1, description="The new plan is the mean of this many cheapest candidates (1: the cheapest, predictive sampling; > 1: a cross-entropy step).")
    w_residual: float = Field(30.0, ge=0, description="Cost weight of the mean squared residual [1/rad^2] per horizon step: without it the plan random-walks in the hinges the tracking cost cannot see, until the posture fails (0 on the synthetic set: lifts fell after 80-260 frames).")
    rewinds: int = Field(10, ge=0, description="Times per sequence the controller may go back ``rewind_frames`` and plan again with new samples, when the simulation fails or drifts past the rewind errors (the kept trajectory is still one continuous simulation: its controls replay exactly).")
    rewind_frames: int = Field(15, ge=1, description="How far back [control steps] a rewind goes.")
    rewind_body_error: float = Field(0.12, gt=0, description="Rewind (while rewinds are left) when the mean body position error exceeds this [m].")
    rewind_object_error: float = Field(0.12, gt=0, description="Rewind (while rewinds are left) when the object position error exceeds this [m].")
    rewind_drift_tries: int = Field(3, ge=0, description="Drift rewinds (past the rewind errors, not failed) per rewind_frames-long stretch of the sequence; then that stretch's drift is accepted, so the rewinds left serve failures (a drift that returns however the stretch is planned comes from the reference).")
    threads: int = Field(2, ge=1, description="Threads of ``mujoco.rollout`` (match the task's CPUs).")
    seed: int = Field(0, ge=0, description="Seed of the perturbations.")


class TerminationConfig(Strict):
    """Early termination and physics success (InterMimic / CLoSD criteria, DESIGN section 6)."""

    max_body_error: float = Field(0.5, gt=0, description="Fail when the mean body position error exceeds this [m].")
    max_object_error: float = Field(0.5, gt=0, description="Fail when the object position error exceeds this [m].")
    min_root_height: float = Field(0.15, ge=0, description="Fail when the root (pelvis) falls below this height [m].")
    max_initial_penetration: float = Field(0.03, gt=0, description="A reference whose first frame puts the humanoid deeper than this [m] into the floor or the object cannot be simulated (not simulation-ready, not retried).")


class ContactSensingConfig(Strict):
    """Hand-object contact flags from the simulation."""

    force_threshold: float = Field(1.0, ge=0, description="A hand link is in contact when the normal force between it and the object exceeds this [N].")


class PhysicsConfig(StageConfig):
    """Physics stage: humanoid from body shape + object hulls -> residual PD controller -> one
    rollout (tau_phys). ``controller`` picks the method: ``ppo`` (the paper's: a policy trained
    with PPO over many parallel Newton / MuJoCo Warp worlds; wants a GPU) or ``mpc`` (inverse-
    dynamics feed-forward + predictive sampling on MuJoCo's C engine; one sequence at a time on
    the CPU, minutes per 300 frames on 2 cores)."""

    scheduling_fields: ClassVar[frozenset[str]] = frozenset({"resources", "enabled", "batch_size"})

    batch_size: int = Field(1, ge=1, description="Sequences per physics task. With ppo they train together: one policy over all their worlds in one Newton model, so a GPU holds batch_size x ppo.num_envs worlds (the paper's cross-sequence batching); with mpc they run one after another in the task. Not part of the cache key: a sequence projected in another batch is reused.")
    controller: Literal["ppo", "mpc"] = Field("ppo", description="ppo: residual PD policy trained with PPO on Newton worlds (GPU method, paper); mpc: feed-forward + predictive sampling on MuJoCo's C engine (CPU method).")
    humanoid: HumanoidConfig = HumanoidConfig()
    collision: CollisionConfig = CollisionConfig()
    object: ObjectConfig = ObjectConfig()
    sim: SimConfig = SimConfig()
    reward: RewardConfig = RewardConfig()
    ppo: PPOConfig = PPOConfig()
    termination: TerminationConfig = TerminationConfig()
    feedforward: FeedForwardConfig = FeedForwardConfig()
    mpc: MPCConfig = MPCConfig()
    contact: ContactSensingConfig = ContactSensingConfig()

    @model_validator(mode="after")
    def _minibatch_fits(self):
        rollout = self.ppo.num_envs * self.ppo.horizon
        if self.ppo.minibatch_size > rollout:
            raise ValueError(f"ppo.minibatch_size {self.ppo.minibatch_size} exceeds the rollout size num_envs x horizon = {rollout}")
        return self
