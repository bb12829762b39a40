"""Typed config of the contact stage (``stages.contact``): contact proposals and the seed paper's
four-stage interaction optimisation. Every number of the paper's appendix is a default here."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from hahoi_batch.configbase import StageConfig, Strict


class ProposalConfig(Strict):
    """Contact proposals per interaction segment, from the evidence in tau0 (``contact.proposals``)."""

    near_m: float = Field(0.03, gt=0, description="A body region touches the object in a frame when one of its vertices is this close to the surface [m].")
    reach_m: float = Field(0.15, gt=0, description="A hand whose image overlaps the object's, or that moves with the object, proposes a contact up to this far from the surface [m] (tau0's depth along the viewing ray is the least certain coordinate).")
    overlap_px: float = Field(0.02, gt=0, description="A hand overlaps the object in the image when one of its keypoints projects this close to the object's projected vertices [share of the image diagonal].")
    moving_m_s: float = Field(0.05, ge=0, description="The object moves when its speed is above this [m/s]; a hand that moves with it (relative speed below this) is holding it.")
    min_frames: int = Field(5, ge=1, description="Shortest interaction segment [frames]; shorter runs of evidence are dropped.")
    max_gap: int = Field(5, ge=0, description="Gaps of at most this many frames inside a segment are closed [frames].")
    facing_m: float = Field(0.015, gt=0, description="A proposed region's contact vertices: those within this of its nearest vertex's distance to the object (median over the segment) [m].")
    object_points: int = Field(2000, ge=16, description="Surface points sampled on the object mesh for its contact sets.")
    max_body_vertices: int = Field(48, ge=4, description="Body contact vertices kept per region and segment (evenly subsampled beyond this).")
    max_object_points: int = Field(128, ge=4, description="Object contact points kept per segment (evenly subsampled beyond this).")


class DepthStageConfig(Strict):
    """Stage 1: the object's depth along the viewing ray, the human fixed."""

    iterations: int = 100
    lr: float = 0.005
    w_contact: float = 50.0
    w_penetration: float = 20.0
    w_temporal: float = 3.0
    w_drift: float = Field(100.0, ge=0, description="Not in the paper. How fast the object's correction from tau0 may change: squared first differences of its offset [cm] and turn (at the object's radius, cm), per frame. A tracker's error is a slowly varying bias, and contact leaves the directions along the touched faces unconstrained, where the correction would otherwise wander.")
    fingers: bool = Field(False, description="Not in the paper. tau0's finger vertices enter this stage's contact and penetration terms; off, the stage sees the other contact vertices, the object points nearest them and the penetration of all but the fingers. The object is the only thing that moves here, and fingers left open or clenched by the hand estimate would push it.")
    w_floor: float = Field(100.0, ge=0, description="Not in the paper. The object's hull below the floor (world z = 0): sum of squared depths [cm^2]. tau0 keeps the object above the floor; contacts alone pushed pushed boxes and chairs up to 20 cm into it, and at 20 (the penetration term's weight) they still held a pushed chair 10 cm in it.")


class ObjectStageConfig(Strict):
    """Stage 2: the object's full 6-DoF pose, the human anchored."""

    iterations: int = 150
    lr_trans: float = 0.003
    lr_rot: float = 0.001
    w_contact: float = 50.0
    w_penetration: float = 20.0
    w_temporal_trans: float = 3.0
    w_temporal_rot: float = 2.0
    w_anchor: float = Field(1.0, description="Keeps the object where the video saw it: squared image-plane displacement of its points (depth is free).")
    w_drift: float = Field(100.0, ge=0, description="Not in the paper. How fast the object's correction from tau0 may change: squared first differences of its offset [cm] and turn (at the object's radius, cm), per frame. A tracker's error is a slowly varying bias, and contact leaves the directions along the touched faces unconstrained, where the correction would otherwise wander.")
    fingers: bool = Field(False, description="Not in the paper. tau0's finger vertices enter this stage's contact and penetration terms; off, the stage sees the other contact vertices, the object points nearest them and the penetration of all but the fingers. The object is the only thing that moves here, and fingers left open or clenched by the hand estimate would push it.")
    w_floor: float = Field(100.0, ge=0, description="Not in the paper. The object's hull below the floor (world z = 0): sum of squared depths [cm^2]. tau0 keeps the object above the floor; contacts alone pushed pushed boxes and chairs up to 20 cm into it, and at 20 (the penetration term's weight) they still held a pushed chair 10 cm in it.")


class JointStageConfig(Strict):
    """Stage 3: object pose, hand pose and the arms' joints together (SDF contact from here on)."""

    iterations: int = 300
    lr_body: float = Field(0.0005, description="Arm and wrist rotations [rad].")
    lr_hand: float = Field(0.01, description="Not in the paper's table (whose body rate is the arms'): the hand-pose PCA coefficients, at stage 4's rate. At the body's rate the fingers hardly move in this stage, and tau0's open fingers push the object away instead of closing on it.")
    lr_trans: float = 0.003
    lr_rot: float = 0.001
    w_contact: float = 50.0
    w_penetration: float = 20.0
    w_temporal_trans: float = 3.0
    w_temporal_rot: float = 2.0
    w_anchor: float = Field(1.0, description="Object image-plane anchor as in stage 2.")
    w_drift: float = Field(100.0, ge=0, description="Not in the paper. How fast the object's correction from tau0 may change: squared first differences of its offset [cm] and turn (at the object's radius, cm), per frame. A tracker's error is a slowly varying bias, and contact leaves the directions along the touched faces unconstrained, where the correction would otherwise wander.")
    w_body_anchor: float = Field(1.0, description="Keeps the refined joints near tau0's (squared joint displacement [cm^2]): the keypoint fit stays the human anchor.")
    w_body_temporal: float = Field(3.0, description="Squared second differences of the refined joints' positions.")
    w_floor: float = Field(100.0, ge=0, description="Not in the paper. The object's hull below the floor (world z = 0): sum of squared depths [cm^2]. tau0 keeps the object above the floor; contacts alone pushed pushed boxes and chairs up to 20 cm into it, and at 20 (the penetration term's weight) they still held a pushed chair 10 cm in it.")


class HandStageConfig(Strict):
    """Stage 4: hands and wrists with the object fixed."""

    iterations: int = 200
    lr: float = 0.01
    pca_components: int = Field(12, ge=1, le=45, description="Hand-pose PCA components (MANO's where the model file has them, else fitted to the grasp taxonomy).")
    w_pca: float = 3.0
    w_contact: float = 50.0
    w_coverage: float = Field(10.0, description="The object's proposed contact points each have a hand vertex near (one-sided nearest neighbour).")
    w_penetration: float = 20.0
    w_repulsion: float = Field(5.0, description="Hand vertices outside the proposed contact set are kept ``repulsion_m`` off the surface.")
    repulsion_m: float = Field(0.005, ge=0, description="Clearance of non-contact hand vertices [m].")
    w_temporal: float = Field(3.0, description="Squared second differences of the hand-pose coefficients and wrist rotations.")


class ContactConfig(StageConfig):
    """Contact stage: proposals, then the four optimisation stages (``contact.optimize``)."""

    proposals: ProposalConfig = ProposalConfig()
    source: Literal["auto", "evidence", "precomputed"] = Field(
        "auto", description="Where contact proposals come from: auto = the sidecar's precomputed.contacts when given, else the evidence in tau0.")
    depth: DepthStageConfig = DepthStageConfig()
    object_pose: ObjectStageConfig = ObjectStageConfig()
    joint: JointStageConfig = JointStageConfig()
    hands: HandStageConfig = HandStageConfig()
    sdf_cells: int = Field(64, ge=8, le=256, description="Cells of the object's signed-distance grid along its longest side.")
    sdf_margin_m: float = Field(0.10, ge=0, description="The grid covers the object's box grown by this [m].")
    penetration_band_m: float = Field(0.03, gt=0, description="Body vertices within this of the object in some tau0 frame enter the penetration term [m].")
    penetration_vertices: int = Field(800, ge=16, description="At most this many of them: the deepest (smallest signed distance over the clip) first within each body region, the regions taking turns (open fingers would otherwise take every place).")
    blend_frames: int = Field(10, ge=0, description="The object's refined pose fades back to tau0's over this many frames before and after each segment [frames]; frames farther from every segment keep tau0's pose.")
    device: str = Field("cpu", description="torch device ('cpu', 'cuda', 'cuda:1'); 'cuda' falls back to the CPU with a warning when no GPU is visible.")
    threads: int | None = Field(None, ge=1, description="torch threads (None: torch's default).")
