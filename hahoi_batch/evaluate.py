"""Score reconstructed human-object sequences against ground truth with the 4D HOI protocol.

The protocol follows VisTracker (Xie et al., CVPR'23), as read in its evaluation code
(``recon/eval/evaluate.py``, ``evaluate_video.py``, ``evalvideo_packed.py`` in xiexh20/VisTracker)
and in BEHAVE's challenge code (``challenges/lib/chamfer_distance.py`` in xiexh20/behave-dataset);
CARI4D reports the same figures (its code was not read here). CD-c is not in VisTracker's code
(a dummy 0 there): here it is the chamfer distance of the human + object mesh taken as one mesh.

* **Meshes.** Per frame, the human mesh (body-model vertices, ``body.forward(..., with_vertices=
  True)``) and the object mesh (canonical mesh posed by the object's pos / quat) of the prediction
  and of the ground truth.
* **Alignment.** The prediction is aligned to the ground truth by similarity transforms (Umeyama:
  scale, rotation, translation) fitted on corresponding vertices, applied to human and object alike:
  ``protocol="first-frame"``: one transform fitted on the first frame's human vertices, applied to
  the whole sequence; ``protocol="window"``: one transform per window of ``window`` frames (300 =
  10 s at 30 fps in VisTracker) fitted on the human + object vertices of the window's scored
  frames (see ``frame_stride``). When prediction and ground truth have object meshes with
  different vertex counts (no correspondence), the window fit uses the human vertices only.
* **CD-h, CD-o, CD-c** [cm]: chamfer distance (mean nearest-neighbour distance, both directions
  summed) between 10,000 seeded surface samples of the aligned predicted mesh and of the ground
  truth mesh: human, object, and the combined human + object mesh. Computed on every
  ``frame_stride``-th frame (default: at most ``MAX_SCORED_FRAMES`` frames per sequence) and
  averaged over those frames. Prediction and ground truth use the same random draws per frame, so
  identical meshes score exactly 0.
* **Acc-h, Acc-o** [cm/frame^2]: mean over frames and vertices of |a_pred - a_gt|, a = second
  difference x[t-1] - 2 x[t] + x[t+1] of the aligned vertices, over all frames (VisTracker's
  ``compute_accel_err``, which reports cm per frame^2 of 30 fps data; multiply by fps^2 for cm/s^2).
  Human: every human vertex. Object: every object vertex when the meshes correspond, else the
  posed mesh centroid. With the window protocol, accelerations are taken within windows only (the
  transform changes between windows).
* **Pen** [cm]: mean over all frames and all human vertices of max(0, -sdf_object(v)), on the
  prediction in its own (unaligned, metric) frame, with the exact mesh SDF of
  ``geometry.metrics.MeshSDF``. ``pen_gt`` is the same figure of the ground truth (a reference:
  captured or synthetic ground truth penetrates a little too).

Entry points: ``evaluate_sequences`` (two ``Sequence`` objects), ``evaluate_motion`` (any posed
meshes, e.g. SMPL-H from ``hahoi_batch.behave``), ``evaluate_datasets`` (two dataset roots,
sequences matched by id), ``format_table`` / ``to_json`` and ``main_evaluate`` for the CLI;
``compare_physics`` (tau_phys beside its kinematic reference) and ``compare_refinement`` (the
``coarse`` trajectory, tau0 before contact refinement, beside the ``kinematic`` one, tau*) score
two kinds side by side.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hahoi_batch.geometry import metrics
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import Sequence

PROTOCOLS = ("first-frame", "window")
DEFAULT_WINDOW = 300
"""Frames per alignment window of ``protocol="window"`` (VisTracker: 300 frames at 30 fps)."""
MAX_SCORED_FRAMES = 100
"""Default frame stride = ceil(T / MAX_SCORED_FRAMES): chamfer on at most this many frames."""
CHUNK_FRAMES = 128
"""Frames posed at once (bounds memory: ~21 MB per 128 frames of a 13,718-vertex body)."""
M_TO_CM = 100.0

METRICS = {
    "cd_h": ("CD-h", "cm"),
    "cd_o": ("CD-o", "cm"),
    "cd_c": ("CD-c", "cm"),
    "acc_h": ("Acc-h", "cm/frame^2"),
    "acc_o": ("Acc-o", "cm/frame^2"),
    "pen": ("Pen", "cm"),
}
"""Metric key -> (label, unit), in table order."""


# --- inputs ---------------------------------------------------------------------------------------


@dataclass
class PosedMotion:
    """The meshes of one sequence over time, posed on demand: what the evaluator reads.

    num_frames: T.
    human_vertices: callable, frame indices (n,) int -> (n, Vh, 3) world human vertices [m].
    human_faces: (Fh, 3) int triangles of the human mesh.
    object_vertices: (Vo, 3) object mesh in its own frame [m]; object_faces: (Fo, 3) int.
    object_pos: (T, 3) [m] and object_quat: (T, 4) xyzw, object frame -> world.
    """

    num_frames: int
    human_vertices: Callable[[np.ndarray], np.ndarray]
    human_faces: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray

    def posed_object(self, frames: np.ndarray) -> np.ndarray:
        """(n,) frame indices -> (n, Vo, 3) world object vertices [m]."""
        r = rot.to_matrix(self.object_quat[frames])  # (n, 3, 3)
        v = np.asarray(self.object_vertices, dtype=np.float64)
        return np.einsum("nij,vj->nvi", r, v) + np.asarray(self.object_pos, np.float64)[frames, None, :]

    def to_object_frame(self, frames: np.ndarray, points: np.ndarray) -> np.ndarray:
        """World points (n, N, 3) of frames (n,) -> the object's frame, (n, N, 3)."""
        r = rot.to_matrix(self.object_quat[frames])  # (n, 3, 3) object -> world
        return np.einsum("nji,nvj->nvi", r, points - np.asarray(self.object_pos, np.float64)[frames, None, :])


def motion_of_sequence(seq: Sequence, body, kind: str = "kinematic") -> PosedMotion:
    """A ``PosedMotion`` of one trajectory kind of a sequence, posed by ``body`` (its model)."""
    if seq.body_model != body.name:
        raise ValueError(f"sequence {seq.sequence_id!r} uses body model {seq.body_model!r}, not {body.name!r}")
    if kind not in seq.trajectories:
        raise KeyError(f"sequence {seq.sequence_id!r} has no {kind!r} trajectory (has {sorted(seq.trajectories)})")
    traj = seq.trajectories[kind]
    track = traj.body

    def human_vertices(frames: np.ndarray) -> np.ndarray:
        posed = body.forward(track.shape, track.root_pos[frames], track.joint_rot[frames], with_vertices=True)
        return posed.vertices

    return PosedMotion(
        num_frames=traj.num_frames,
        human_vertices=human_vertices,
        human_faces=np.asarray(body.faces),
        object_vertices=np.asarray(seq.mesh.vertices),
        object_faces=np.asarray(seq.mesh.faces),
        object_pos=np.asarray(traj.object.pos, np.float64),
        object_quat=np.asarray(traj.object.quat, np.float64),
    )


# --- results --------------------------------------------------------------------------------------


@dataclass
class SequenceScore:
    """Metrics of one sequence (units in ``METRICS``; NaN where undefined, e.g. Acc for T < 3)."""

    sequence_id: str
    num_frames: int
    scored_frames: int
    """Frames the chamfer distances were computed on."""
    cd_h: float
    cd_o: float
    cd_c: float
    acc_h: float
    acc_o: float
    pen: float
    pen_gt: float

    def metrics(self) -> dict[str, float]:
        return {key: getattr(self, key) for key in METRICS}


@dataclass
class EvaluationResult:
    """Per-sequence scores and their mean over sequences, with the settings that produced them."""

    protocol: str
    window: int
    kind: str
    gt_kind: str
    samples: int
    seed: int
    frame_stride: int | None
    """None = automatic (ceil(T / MAX_SCORED_FRAMES) per sequence)."""
    sequences: list[SequenceScore] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    """Ground-truth sequence ids with no prediction."""
    errors: dict[str, str] = field(default_factory=dict)
    """Sequence id -> why it could not be scored."""

    @property
    def mean(self) -> dict[str, float]:
        """Mean of every metric (and ``pen_gt``) over the scored sequences."""
        return mean_scores(self.sequences)

    def to_json(self) -> dict:
        return to_json(self)


def mean_scores(scores: list[SequenceScore]) -> dict[str, float]:
    """Mean of every metric (and ``pen_gt``) over ``scores``, ignoring NaN (NaN when none is finite)."""
    keys = [*METRICS, "pen_gt"]
    if not scores:
        return {key: math.nan for key in keys}
    with np.errstate(all="ignore"):
        values = np.array([[getattr(s, key) for key in keys] for s in scores], dtype=np.float64)
        means = [float(np.nanmean(col)) if np.isfinite(col).any() else math.nan for col in values.T]
    return dict(zip(keys, means))


def _finite_or_none(x):
    return None if isinstance(x, float) and not math.isfinite(x) else x


def to_json(result: EvaluationResult) -> dict:
    """A JSON-serialisable dict of the result (NaN written as null), with units."""
    return {
        "protocol": result.protocol,
        "window": result.window,
        "kind": result.kind,
        "gt_kind": result.gt_kind,
        "samples": result.samples,
        "seed": result.seed,
        "frame_stride": result.frame_stride,
        "units": {key: unit for key, (_, unit) in METRICS.items()} | {"pen_gt": "cm"},
        "mean": {k: _finite_or_none(v) for k, v in result.mean.items()},
        "sequences": [{k: _finite_or_none(v) for k, v in asdict(s).items()} for s in result.sequences],
        "missing": list(result.missing),
        "errors": dict(result.errors),
    }


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.3f}"


def _markdown(first: list[str], rows: list[list[str]], last: tuple[str, ...] = ()) -> list[str]:
    """Lines of a markdown table with columns ``first``, every metric of ``METRICS``, ``last``."""
    header = [*first, *(f"{label} [{unit}]" for label, unit in METRICS.values()), *last]
    return ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"] + ["| " + " | ".join(r) + " |" for r in rows]


def _protocol(protocol: str, window: int) -> str:
    align = f"window of {window} frames" if protocol == "window" else "first frame"
    return f"protocol: {protocol} ({align})"


def format_table(result: EvaluationResult) -> str:
    """A markdown table: one row per sequence and a mean row, then a line naming the settings."""
    rows = [
        [s.sequence_id, f"{s.scored_frames}/{s.num_frames}", *(_fmt(v) for v in s.metrics().values()), _fmt(s.pen_gt)]
        for s in result.sequences
    ]
    mean = result.mean
    rows.append(["**mean**", str(len(result.sequences)), *(_fmt(mean[k]) for k in METRICS), _fmt(mean["pen_gt"])])
    lines = _markdown(["sequence", "frames"], rows, ("Pen GT [cm]",))
    lines.append("")
    lines.append(
        f"{_protocol(result.protocol, result.window)}; prediction kind {result.kind!r} vs ground truth "
        f"{result.gt_kind!r}; {result.samples} samples per mesh; frames = scored (chamfer) / total; "
        "CD = chamfer, both directions summed; Acc per frame^2 at the sequence frame rate."
    )
    for sid in result.missing:
        lines.append(f"missing prediction: {sid}")
    for sid, why in result.errors.items():
        lines.append(f"not scored: {sid}: {why}")
    return "\n".join(lines)


# --- scoring ----------------------------------------------------------------------------------------


def _check_options(protocol: str, window: int) -> None:
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    if int(window) < 1:
        raise ValueError(f"window must be >= 1 frame, got {window}")


def _combined(h: np.ndarray, hf: np.ndarray, o: np.ndarray, of: np.ndarray):
    """Human (V, 3) + object (W, 3) as one mesh: (vertices (V+W, 3), faces)."""
    return np.concatenate([h, o]), np.concatenate([hf, np.asarray(of) + len(h)])


def evaluate_motion(
    pred: PosedMotion,
    gt: PosedMotion,
    protocol: str = "first-frame",
    window: int = DEFAULT_WINDOW,
    frame_stride: int | None = None,
    samples: int = metrics.DEFAULT_SAMPLES,
    seed: int = 0,
    sequence_id: str = "",
) -> SequenceScore:
    """Score one predicted motion against its ground truth (see the module docstring).

    The human meshes must correspond vertex by vertex (same body model); the object meshes may
    differ. frame_stride: chamfer on frames 0, s, 2s, ... (None: ceil(T / MAX_SCORED_FRAMES)).
    samples: surface samples per mesh and frame; seed: base seed of the sampling.
    """
    _check_options(protocol, window)
    T = int(gt.num_frames)
    if pred.num_frames != T:
        raise ValueError(f"prediction has {pred.num_frames} frames, ground truth {T}")
    if T < 1:
        raise ValueError("empty sequence")
    stride = int(frame_stride) if frame_stride else max(1, math.ceil(T / MAX_SCORED_FRAMES))
    same_object = np.shape(pred.object_vertices) == np.shape(gt.object_vertices)
    pred_sdf = metrics.MeshSDF(pred.object_vertices, pred.object_faces)
    gt_sdf = metrics.MeshSDF(gt.object_vertices, gt.object_faces)
    scored = np.arange(0, T, stride)

    def posed(motion: PosedMotion, frames: np.ndarray):
        return np.asarray(motion.human_vertices(frames), np.float64), motion.posed_object(frames)

    def object_track(o: np.ndarray) -> np.ndarray:
        return o if same_object else o.mean(axis=1, keepdims=True)

    ph0, _ = posed(pred, np.array([0]))
    gh0, _ = posed(gt, np.array([0]))
    if ph0.shape != gh0.shape:
        raise ValueError(f"human meshes do not correspond: {ph0.shape[1]} vs {gh0.shape[1]} vertices")
    if protocol == "first-frame":
        segments = [(0, T)]
        fixed = metrics.similarity_transform(ph0[0], gh0[0])
    else:
        segments = [(lo, min(T, lo + int(window))) for lo in range(0, T, int(window))]

    cd = {"h": [], "o": [], "c": []}
    acc_sum = {"h": 0.0, "o": 0.0}
    acc_count = {"h": 0, "o": 0}
    pen_sum = {"pred": 0.0, "gt": 0.0}
    pen_count = 0
    for lo, hi in segments:
        if protocol == "first-frame":
            sim = fixed
        else:
            fit = scored[(scored >= lo) & (scored < hi)]
            fit = fit if len(fit) else np.array([lo])
            ph, po = posed(pred, fit)
            gh, go = posed(gt, fit)
            if same_object:
                src = np.concatenate([ph.reshape(-1, 3), po.reshape(-1, 3)])
                dst = np.concatenate([gh.reshape(-1, 3), go.reshape(-1, 3)])
            else:
                src, dst = ph.reshape(-1, 3), gh.reshape(-1, 3)
            sim = metrics.similarity_transform(src, dst)
        for start in range(lo, hi, CHUNK_FRAMES):
            end = min(hi, start + CHUNK_FRAMES)
            first = max(lo, start - 2)  # two earlier frames, for accelerations across chunks
            frames = np.arange(first, end)
            ph, po = posed(pred, frames)
            gh, go = posed(gt, frames)
            new = frames >= start
            # Penetration of the prediction (own frame) and of the ground truth, every frame.
            for key, motion, sdf, h in (("pred", pred, pred_sdf, ph), ("gt", gt, gt_sdf, gh)):
                local = motion.to_object_frame(frames[new], h[new])
                pen_sum[key] += float(np.maximum(0.0, -sdf(local, clamp=0.0)).sum())
            pen_count += int(new.sum()) * ph.shape[1]
            ph, po = sim.apply(ph), sim.apply(po)
            # Accelerations centred on frames first+1 .. end-2 (each centre counted once).
            if len(frames) >= 3:
                for key, a, b in (("h", ph, gh), ("o", object_track(po), object_track(go))):
                    err = np.linalg.norm(metrics.acceleration(a) - metrics.acceleration(b), axis=-1)
                    acc_sum[key] += float(err.sum())
                    acc_count[key] += err.size
            for i in np.flatnonzero(new & (frames % stride == 0)):
                f = int(frames[i])
                pairs = {
                    "h": ((ph[i], pred.human_faces), (gh[i], gt.human_faces)),
                    "o": ((po[i], pred.object_faces), (go[i], gt.object_faces)),
                    "c": (
                        _combined(ph[i], pred.human_faces, po[i], pred.object_faces),
                        _combined(gh[i], gt.human_faces, go[i], gt.object_faces),
                    ),
                }
                for j, (key, ((pv, pf), (gv, gf))) in enumerate(pairs.items()):
                    # The same seed for prediction and ground truth: identical meshes, identical samples.
                    sp = metrics.sample_surface(pv, pf, samples, np.random.default_rng((seed, f, j)))
                    sg = metrics.sample_surface(gv, gf, samples, np.random.default_rng((seed, f, j)))
                    cd[key].append(metrics.chamfer_distance(sp, sg))

    def acc(key: str) -> float:
        return acc_sum[key] / acc_count[key] * M_TO_CM if acc_count[key] else math.nan

    return SequenceScore(
        sequence_id=sequence_id,
        num_frames=T,
        scored_frames=len(cd["h"]),
        cd_h=float(np.mean(cd["h"])) * M_TO_CM,
        cd_o=float(np.mean(cd["o"])) * M_TO_CM,
        cd_c=float(np.mean(cd["c"])) * M_TO_CM,
        acc_h=acc("h"),
        acc_o=acc("o"),
        pen=pen_sum["pred"] / pen_count * M_TO_CM,
        pen_gt=pen_sum["gt"] / pen_count * M_TO_CM,
    )


def evaluate_sequences(
    pred: Sequence,
    gt: Sequence,
    body,
    kind: str = "kinematic",
    gt_kind: str = "kinematic",
    protocol: str = "first-frame",
    window: int = DEFAULT_WINDOW,
    frame_stride: int | None = None,
    samples: int = metrics.DEFAULT_SAMPLES,
    seed: int = 0,
) -> SequenceScore:
    """Score the ``kind`` trajectory of ``pred`` against the ``gt_kind`` trajectory of ``gt``.

    body: the body model both sequences use (``load_body(seq.body_model)``). Other arguments as in
    ``evaluate_motion``.
    """
    return evaluate_motion(
        motion_of_sequence(pred, body, kind),
        motion_of_sequence(gt, body, gt_kind),
        protocol=protocol,
        window=window,
        frame_stride=frame_stride,
        samples=samples,
        seed=seed,
        sequence_id=gt.sequence_id,
    )


def _dataset(path_or_dataset):
    """An opened ``Dataset`` of a dataset root (or the ``Dataset`` itself)."""
    from hahoi_batch.dataset import Dataset, open_dataset

    return path_or_dataset if isinstance(path_or_dataset, Dataset) else open_dataset(path_or_dataset)


def evaluate_datasets(
    pred,
    gt,
    kind: str = "kinematic",
    gt_kind: str = "kinematic",
    protocol: str = "first-frame",
    window: int = DEFAULT_WINDOW,
    frame_stride: int | None = None,
    samples: int = metrics.DEFAULT_SAMPLES,
    seed: int = 0,
    body=None,
) -> EvaluationResult:
    """Score every ground-truth sequence that has a prediction (matched by ``sequence_id``).

    pred, gt: dataset roots or opened ``Dataset`` objects. body: defaults to the datasets' body
    model (both must use the same one). A sequence that cannot be scored (frame counts differ, a
    kind is absent, ...) is listed in ``errors``; ground truth without prediction in ``missing``.
    """
    from hahoi_batch.bodies import load_body

    _check_options(protocol, window)
    pred_ds, gt_ds = _dataset(pred), _dataset(gt)
    pred_body, gt_body = pred_ds.body_model.name, gt_ds.body_model.name
    if pred_body != gt_body:
        raise ValueError(f"prediction uses body model {pred_body!r}, ground truth {gt_body!r}: vertices do not correspond")
    body = body if body is not None else load_body(gt_body)
    result = EvaluationResult(protocol, int(window), kind, gt_kind, int(samples), int(seed), frame_stride)
    predicted = set(pred_ds.sequence_ids)
    for sid in gt_ds.sequence_ids:
        if sid not in predicted:
            result.missing.append(sid)
            continue
        try:
            score = evaluate_sequences(
                pred_ds.load_sequence(sid),
                gt_ds.load_sequence(sid),
                body,
                kind=kind,
                gt_kind=gt_kind,
                protocol=protocol,
                window=window,
                frame_stride=frame_stride,
                samples=samples,
                seed=seed,
            )
        except (KeyError, ValueError) as e:
            result.errors[sid] = str(e.args[0]) if e.args else repr(e)
            continue
        result.sequences.append(score)
    return result


def main_evaluate(
    pred_path: str | Path,
    gt_path: str | Path,
    protocol: str = "first-frame",
    window: int = DEFAULT_WINDOW,
    as_json: bool = False,
    kind: str = "kinematic",
    body=None,
) -> int:
    """CLI body: print the table (or JSON) of ``evaluate_datasets(pred_path, gt_path)``; ``kind``
    is the predicted trajectory kind scored against the ground truth's kinematic one; ``body``
    the body model (default: the datasets' own, loaded by name).

    Exit codes: 0 all ground-truth sequences scored; 1 some missing or not scored (or none
    matched); 2 usage error (a path is not a hahoi dataset, bad protocol or window).
    """
    from hahoi_batch.dataset import open_dataset

    try:
        _check_options(protocol, window)
        pred_ds = open_dataset(pred_path)
        gt_ds = open_dataset(gt_path)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        result = evaluate_datasets(pred_ds, gt_ds, kind=kind, protocol=protocol, window=window, body=body)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if as_json:
        print(json.dumps(to_json(result), indent=1))
    else:
        print(format_table(result))
    return 0 if result.sequences and not result.missing and not result.errors else 1


PHYSICS_TOLERANCE_CM = 2.0
"""tau_phys may be this much worse than its kinematic reference in CD-h and CD-o [cm] on a
simulation-ready sequence."""


def _side_by_side(first, second, gt, kinds: tuple[str, str], body, options: dict):
    """Score kind ``kinds[0]`` of the dataset ``first`` and kind ``kinds[1]`` of ``second`` (both
    opened, ``second`` a subset of the same predictions) against the ground truth ``gt``. Returns
    (first result, second result or None when ``second`` is empty, [(first score, second score)]
    of the sequences scored in both, in ``first``'s order)."""
    from hahoi_batch.bodies import load_body

    body = body if body is not None else load_body(gt.body_model.name)
    a = evaluate_datasets(first, gt, kind=kinds[0], body=body, **options)
    b = evaluate_datasets(second, gt, kind=kinds[1], body=body, **options) if len(second) else None
    by_id = {s.sequence_id: s for s in (b.sequences if b else [])}
    return a, b, [(s, by_id[s.sequence_id]) for s in a.sequences if s.sequence_id in by_id]


def compare_physics(pred, gt, body=None, **options) -> dict:
    """What physics did to the reconstruction: the simulation-ready share of the scored sequences
    and, on the simulation-ready ones, CD-h / CD-o of tau_phys beside its kinematic reference's
    (tau*, or tau0 where no contact stage ran; the ``*_tau0`` keys), both against the ground
    truth's kinematic trajectory, same protocol.

    Returns {"sim_ready": k, "scored": n, "sequences": [{sequence_id, cd_h_tau0, cd_h_phys,
    cd_o_tau0, cd_o_phys}], "within_tolerance": bool (every delta <= PHYSICS_TOLERANCE_CM),
    "mean": {...}}; options go to ``evaluate_datasets``.
    """
    pred_ds, gt_ds = _dataset(pred), _dataset(gt)
    kin, _, pairs = _side_by_side(pred_ds, pred_ds.filter(sim_ready=True), gt_ds, ("kinematic", "physics"), body, options)
    rows = [{"sequence_id": s.sequence_id, "cd_h_tau0": s.cd_h, "cd_h_phys": p.cd_h, "cd_o_tau0": s.cd_o, "cd_o_phys": p.cd_o} for s, p in pairs]
    ok = all(r["cd_h_phys"] <= r["cd_h_tau0"] + PHYSICS_TOLERANCE_CM and r["cd_o_phys"] <= r["cd_o_tau0"] + PHYSICS_TOLERANCE_CM for r in rows)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("cd_h_tau0", "cd_h_phys", "cd_o_tau0", "cd_o_phys")} if rows else {}
    return {"sim_ready": len(rows), "scored": len(kin.sequences), "sequences": rows, "within_tolerance": bool(rows) and ok, "mean": mean}


def format_physics(cmp: dict) -> str:
    """The ``compare_physics`` result as a short table."""
    lines = [f"physics: simulation-ready {cmp['sim_ready']}/{cmp['scored']} scored sequences"]
    if cmp["sequences"]:
        lines.append(f"  {'sequence':<28} {'CD-h kin':>9} {'tau_phys':>9} {'CD-o kin':>9} {'tau_phys':>9}  [cm]")
        for r in cmp["sequences"]:
            lines.append(f"  {r['sequence_id']:<28} {r['cd_h_tau0']:9.2f} {r['cd_h_phys']:9.2f} {r['cd_o_tau0']:9.2f} {r['cd_o_phys']:9.2f}")
        verdict = "within" if cmp["within_tolerance"] else "NOT within"
        lines.append(f"  tau_phys is {verdict} its kinematic reference + {PHYSICS_TOLERANCE_CM:g} cm (CD-h and CD-o) on every simulation-ready sequence")
    return "\n".join(lines)


REFINEMENT_ROWS = {"coarse": "without contact refinement (coarse)", "kinematic": "with (kinematic)"}
"""Trajectory kind -> row label of ``format_refinement``, in row order."""


def compare_refinement(pred, gt, body=None, **options) -> dict:
    """What contact refinement did: every metric of the ``coarse`` trajectory (tau0) beside the
    ``kinematic`` one (tau*) on the predicted sequences that have both, against the ground truth's
    kinematic trajectory (same protocol); options go to ``evaluate_datasets``.

    Returns {"with_coarse": sequences with both kinds, "compared": sequences scored in both,
    "protocol", "window", "samples", "units", "mean": {kind: {metric: value}}, "sequences":
    [{"sequence_id", "coarse": {...}, "kinematic": {...}}], "errors": {sequence_id: why}};
    NaN is written as None.
    """
    _check_options(options.get("protocol", "first-frame"), options.get("window", DEFAULT_WINDOW))
    pred_ds, gt_ds = _dataset(pred), _dataset(gt)
    both = pred_ds.filter(predicate=lambda r: "coarse" in r["kinds"] and "kinematic" in r["kinds"])
    out = {"with_coarse": len(both), "compared": 0, "protocol": options.get("protocol", "first-frame"),
           "window": int(options.get("window", DEFAULT_WINDOW)), "samples": int(options.get("samples", metrics.DEFAULT_SAMPLES)),
           "units": {key: unit for key, (_, unit) in METRICS.items()}, "mean": {}, "sequences": [], "errors": {}}
    if not len(both):
        return out
    coarse, kin, pairs = _side_by_side(both, both, gt_ds, tuple(REFINEMENT_ROWS), body, options)

    def plain(d: dict) -> dict:
        return {k: _finite_or_none(v) for k, v in d.items() if k in METRICS}

    out["compared"] = len(pairs)
    out["mean"] = {kind: plain(mean_scores([pair[i] for pair in pairs])) for i, kind in enumerate(REFINEMENT_ROWS)}
    out["sequences"] = [{"sequence_id": c.sequence_id, "coarse": plain(c.metrics()), "kinematic": plain(r.metrics())} for c, r in pairs]
    for kind, result in zip(REFINEMENT_ROWS, (coarse, kin)):
        for sid, why in result.errors.items():
            out["errors"][sid] = f"{out['errors'][sid]}; {kind}: {why}" if sid in out["errors"] else f"{kind}: {why}"
    return out


def format_refinement(cmp: dict) -> str:
    """The ``compare_refinement`` result as one markdown table: a row without and a row with
    contact refinement (means over the compared sequences)."""
    lines = [f"contact refinement: {cmp['compared']}/{cmp['with_coarse']} sequences with a coarse trajectory scored in both kinds"]
    if cmp["compared"]:
        rows = [[label, *(_fmt(math.nan if cmp["mean"][kind][k] is None else cmp["mean"][kind][k]) for k in METRICS)]
                for kind, label in REFINEMENT_ROWS.items()]
        lines += ["", *_markdown(["trajectory"], rows), "",
                  f"{_protocol(cmp['protocol'], cmp['window'])} against the ground truth's kinematic trajectory; "
                  f"{cmp['samples']} samples per mesh; means over the compared sequences."]
    for sid, why in cmp["errors"].items():
        lines.append(f"not scored: {sid}: {why}")
    return "\n".join(lines)
