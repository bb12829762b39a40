"""A synthetic body-model file in the official SMPL-X / SMPL-H ``.npz`` layout.

This is **not** the SMPL-X (or SMPL-H) model: it is a crude, procedurally built human that only
shares the file layout, the joint tree and the vertex count with the licensed models, so that tests
and demos can exercise the SMPL-X code path (``bodies.smplx_body``, ``smplx.SMPLX``) without the
licensed files, which must never be downloaded here.

What it holds (SMPL axes: y up, facing +z, the body's left along +x, metres):

* a T-pose skeleton of the 55 SMPL-X (52 SMPL-H) joints with adult proportions, ~1.72 m tall,
  pelvis at y = -0.35 as in SMPL-X;
* a mesh of exactly 10,475 (6,890) vertices made of closed capsule-like tubes (torso, head, jaw,
  eyeballs, arms, palms, fingers, legs, feet), so that ``smplx.vertex_ids[kind]`` indices are
  meaningful: the vertices with those indices are renumbered to lie at the nose, eyes, ears,
  fingertips (the tube tip of each finger), heels and big/small toes;
* skinning weights on the bone each vertex belongs to (SMPL convention: a joint's bone is the
  segment from it to its child), blended smoothly near joints;
* ``J_regressor`` rows averaging the ring of vertices around each joint (so joints follow shape);
* ``shapedirs``: column 0 scales the body about the pelvis (+4 % per unit, taller), column 1 adds
  girth (+8 % radius per unit), the rest (SMPL-X: 10 shape + 10 expression columns, SMPL-H: 16
  shape) are small smooth seeded displacements (expressions move the head only);
* small pose-corrective ``posedirs`` (radial bulges near each joint), hand PCA arrays
  (``hands_components*`` orthonormal, ``hands_mean*`` a slight curl) and, for SMPL-X, face
  landmark arrays (``lmk_*``, ``dynamic_lmk_*``) on the front of the head.

Everything is deterministic from ``seed`` (the seed only affects the small random parts); writing
takes under a second (~0.8 s for SMPL-X, mostly compressing the 10475 x 3 x 486 ``posedirs``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from smplx.joint_names import JOINT_NAMES, SMPLH_JOINT_NAMES
from smplx.vertex_ids import vertex_ids as VERTEX_IDS

NUM_VERTICES = {"smplx": 10475, "smplh": 6890}
_Y_SHIFT = -1.30  # heights above the floor -> SMPL y (pelvis at 0.95 -> -0.35)
_FINGERS = {  # left hand, wrist frame: MCP offset, sideways spread, phalanx lengths, radius [m]
    "index": ((0.088, -0.004, 0.024), 0.08, (0.040, 0.024, 0.021), 0.0095),
    "middle": ((0.092, -0.003, 0.005), 0.0, (0.045, 0.027, 0.023), 0.0100),
    "ring": ((0.087, -0.004, -0.014), -0.06, (0.042, 0.026, 0.022), 0.0092),
    "pinky": ((0.078, -0.006, -0.031), -0.14, (0.032, 0.019, 0.019), 0.0080),
}
_THUMB = ((0.025, -0.012, 0.025), (0.75, -0.15, 0.65), (0.038, 0.032, 0.027), 0.0110)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _parent(name: str) -> str:
    """Parent of an SMPL-X joint (``left_knee`` -> ``left_hip``), as in the SMPL-X tree."""
    spine = {"left_hip": "pelvis", "right_hip": "pelvis", "spine1": "pelvis", "spine2": "spine1",
             "spine3": "spine2", "neck": "spine3", "head": "neck", "jaw": "head"}
    if name in spine:
        return spine[name]
    side, _, base = name.partition("_")
    limb = {"knee": "hip", "ankle": "knee", "foot": "ankle", "shoulder": "collar",
            "elbow": "shoulder", "wrist": "elbow"}
    if base in ("collar", "eye_smplhf"):
        return "spine3" if base == "collar" else "head"
    if base in limb:
        return f"{side}_{limb[base]}"
    k = int(base[-1])
    return f"{side}_wrist" if k == 1 else f"{side}_{base[:-1]}{k - 1}"


def _skeleton() -> dict[str, np.ndarray]:
    """Joint positions (heights above the floor), left side mirrored to the right."""
    left = {
        "hip": (0.085, 0.87, -0.005), "knee": (0.095, 0.50, 0.005), "ankle": (0.10, 0.085, -0.025),
        "foot": (0.11, 0.025, 0.11), "collar": (0.075, 1.38, -0.01),
        "shoulder": (0.175, 1.40, -0.015), "elbow": (0.43, 1.40, -0.025),
        "wrist": (0.68, 1.40, -0.02), "eye_smplhf": (0.032, 1.625, 0.088),
    }
    wrist = np.array(left["wrist"])
    for finger, (mcp, spread, lengths, _) in _FINGERS.items():
        d, p = _unit((1.0, 0.0, spread)), wrist + mcp
        for k in range(3):
            left[f"{finger}{k + 1}"] = p
            p = p + lengths[k] * d
    base, d, lengths, _ = _THUMB
    p = wrist + base
    for k in range(3):
        left[f"thumb{k + 1}"] = p
        p = p + lengths[k] * _unit(d)
    joints = {
        "pelvis": (0, 0.95, 0), "spine1": (0, 1.06, -0.01), "spine2": (0, 1.19, -0.005),
        "spine3": (0, 1.25, 0.0), "neck": (0, 1.47, -0.015), "head": (0, 1.55, 0.005),
        "jaw": (0, 1.545, 0.035),
    }
    for name, p in left.items():
        joints[f"left_{name}"] = p
        joints[f"right_{name}"] = np.array(p) * (-1, 1, 1)
    return {k: np.asarray(v, dtype=np.float64) for k, v in joints.items()}


def _tube(points, radii, caps, bones, rings, segs, ref, axis=None):
    """A closed tube along a polyline: ``rings`` rings of ``segs`` vertices plus two end poles.

    points (n+1, 3), radii (n+1, 2) (along the frame axes u, w), caps (2,) end-cap lengths,
    bones (n+2,) joint of each piece (start cap, segments, end cap). Returns vertices (N, 3),
    faces (F, 3), skinning weights as (N, n+2) over ``bones``, ring centres (N, 3) and the vertex
    indices of the ring at each point (n+1, segs).
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    radii = np.atleast_2d(np.asarray(radii, dtype=np.float64))
    dirs = _unit(np.diff(points, axis=0)) if len(points) > 1 else _unit(axis)[None]
    knots = np.vstack([points[0] - caps[0] * dirs[0], points, points[-1] + caps[1] * dirs[-1]])
    kdirs = np.vstack([dirs[:1], dirs, dirs[-1:]])  # direction of each of the m = n+2 pieces
    lengths = np.linalg.norm(np.diff(knots, axis=0), axis=1)
    m, intervals = len(lengths), rings + 1
    ideal = intervals * lengths / lengths.sum()
    count = np.maximum(1, np.floor(ideal)).astype(int)
    while count.sum() < intervals:
        count[np.argmax(ideal - count)] += 1
    while count.sum() > intervals:
        count[np.argmax(np.where(count > 1, count - ideal, -np.inf))] -= 1
    piece = np.concatenate([np.full(c, i) for i, c in enumerate(count)] + [[m - 1]])
    frac = np.concatenate([np.arange(c) / c for c in count] + [[1.0]])
    start = np.concatenate([[0.0], np.cumsum(lengths)])
    arc = start[piece] + frac * lengths[piece]
    centre = knots[piece] + frac[:, None] * (knots[piece + 1] - knots[piece])
    at_knot = (frac == 0) & (piece > 0)
    d = np.where(at_knot[:, None], _unit(kdirs[piece] + kdirs[np.maximum(piece - 1, 0)]),
                 kdirs[piece])
    lo, hi = np.clip(piece - 1, 0, len(points) - 1), np.clip(piece, 0, len(points) - 1)
    r = (1 - frac[:, None]) * radii[lo] + frac[:, None] * radii[hi]
    r[piece == 0] = radii[0] * np.sqrt(np.clip(1 - (1 - frac[piece == 0]) ** 2, 0, 1))[:, None]
    r[piece == m - 1] = radii[-1] * np.sqrt(np.clip(1 - frac[piece == m - 1] ** 2, 0, 1))[:, None]
    u = _unit(ref - (d @ ref)[:, None] * d)
    w = np.cross(d, u)
    theta = 2 * np.pi * np.arange(segs) / segs
    ring_v = (centre[1:-1, None] + r[1:-1, None, :1] * np.cos(theta)[:, None] * u[1:-1, None]
              + r[1:-1, None, 1:] * np.sin(theta)[:, None] * w[1:-1, None])
    verts = np.vstack([ring_v.reshape(-1, 3), centre[[0, -1]]])
    centres = np.vstack([np.repeat(centre[1:-1], segs, axis=0), centre[[0, -1]]])

    # piece weights: smooth steps H_k at each interior knot, w_i = H_i - H_{i+1}
    half = 0.3 * np.minimum(lengths[:-1], lengths[1:])
    x = np.clip((arc[:, None] - start[None, 1:-1]) / (2 * half) + 0.5, 0, 1)
    steps = np.hstack([np.ones((len(arc), 1)), x * x * (3 - 2 * x), np.zeros((len(arc), 1))])
    pw = steps[:, :-1] - steps[:, 1:]
    weights = np.vstack([np.repeat(pw[1:-1], segs, axis=0), pw[[0, -1]]])

    j = np.arange(segs)
    jn = (j + 1) % segs
    k = np.arange(rings - 1)[:, None] * segs
    a, b, c, dd = k + j, k + jn, k + segs + jn, k + segs + j
    p0, p1, last = rings * segs, rings * segs + 1, (rings - 1) * segs
    faces = np.vstack([
        np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, dd], -1).reshape(-1, 3),
        np.stack([np.full(segs, p0), jn, j], -1), np.stack([np.full(segs, p1), last + j,
                                                            last + jn], -1),
    ])
    tri = verts[faces]
    if np.einsum("fi,fi->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) < 0:
        faces = faces[:, ::-1]
    knot_ring = np.cumsum(count)[: len(points)] - 1
    return verts, faces, weights, centres, knot_ring[:, None] * segs + j


def write_smplx_model(path, kind: str = "smplx", seed: int = 0, gender: str = "neutral") -> Path:
    """Write a synthetic SMPL-X (``kind="smplx"``) or SMPL-H (``"smplh"``) model ``.npz``.

    ``path`` is the file to write (ending in ``.npz``) or a folder, which then receives
    ``SMPLX_<GENDER>.npz`` / ``SMPLH_<GENDER>.npz``. Returns the file written. See the module
    docstring: the file is synthetic, not the licensed model.
    """
    if kind not in NUM_VERTICES:
        raise ValueError(f"kind must be 'smplx' or 'smplh', got {kind!r}")
    path = Path(path)
    if path.suffix != ".npz":
        path = path / f"{kind.upper()}_{gender.upper()}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    names = list(JOINT_NAMES[:55] if kind == "smplx" else SMPLH_JOINT_NAMES[:52])
    jid = {n: i for i, n in enumerate(names)}
    sk = _skeleton()

    def bone(name):  # SMPL-H has no jaw or eye joints: those parts go to the head
        return jid.get(name, jid["head"])

    big = kind == "smplx"
    n_arm, n_palm, n_finger, n_leg, n_foot = (56, 12, 26, 56, 24) if big else (36, 8, 16, 36, 16)
    tubes = []  # (label, verts, faces, weights over J, centres, {joint: ring vertices})

    def add(label, joints, points, radii, caps, bone_names, rings, segs, ref, axis=None):
        v, f, pw, c, knot_ring = _tube(points, radii, caps, bone_names, rings, segs, ref, axis)
        w = np.zeros((len(v), len(names)))
        for i, b in enumerate(bone_names):
            w[:, bone(b)] += pw[:, i]
        tubes.append((label, v, f, w, c, {jn: knot_ring[i] for i, jn in joints.items()
                                          if jn in jid}))

    X, Y, Z = np.eye(3)
    for s in ("left", "right"):
        q = {k[len(s) + 1:]: v for k, v in sk.items() if k.startswith(s + "_")}
        mx = np.array([1.0 if s == "left" else -1.0, 1, 1])
        add(f"{s}_eye", {0: f"{s}_eye_smplhf"}, [q["eye_smplhf"]], [(0.013, 0.013)],
            (0.013, 0.013), [f"{s}_eye_smplhf"] * 2, 7 if big else 5, 10 if big else 8, Y, Z)
        add(f"{s}_arm", {0: f"{s}_collar", 1: f"{s}_shoulder", 2: f"{s}_elbow", 3: f"{s}_wrist"},
            [q["collar"], q["shoulder"], q["elbow"], q["wrist"]],
            [(0.045, 0.045), (0.055, 0.05), (0.04, 0.042), (0.024, 0.03)], (0.03, 0.02),
            [f"{s}_{b}" for b in ("collar", "collar", "shoulder", "elbow", "wrist")], n_arm, 16, Y)
        add(f"{s}_palm", {}, [q["wrist"], q["wrist"] + mx * (0.082, -0.004, 0.0)],
            [(0.016, 0.03), (0.014, 0.043)], (0.01, 0.012), [f"{s}_wrist"] * 3, n_palm, 16, Y)
        specs = [("thumb", _THUMB[1], _THUMB[2], _THUMB[3])] + [
            (f, (1.0, 0.0, sp), ln, r) for f, (_, sp, ln, r) in _FINGERS.items()]
        for finger, direction, lengths, radius in specs:
            d = _unit(direction) * mx
            chain = [q[f"{finger}{k}"] for k in (1, 2, 3)]
            tip_r = 0.75 * radius
            points = [chain[0] - 0.015 * d, *chain, chain[2] + (lengths[2] - tip_r) * d]
            radii = [(0.8 * radius * t, radius * t) for t in (1.05, 1.0, 0.92, 0.85, 0.75)]
            bones = [f"{s}_wrist", f"{s}_wrist"] + [f"{s}_{finger}{k}" for k in (1, 2, 3, 3)]
            add(f"{s}_{finger}", {k: f"{s}_{finger}{k}" for k in (1, 2, 3)}, points, radii,
                (0.005, tip_r), bones, n_finger, 10, Y)
        add(f"{s}_leg", {0: f"{s}_hip", 1: f"{s}_knee", 2: f"{s}_ankle"},
            [q["hip"], q["knee"], q["ankle"]], [(0.085, 0.085), (0.055, 0.055), (0.035, 0.038)],
            (0.06, 0.03), ["pelvis", f"{s}_hip", f"{s}_knee", f"{s}_ankle"], n_leg, 20, X)
        heel = np.array([q["ankle"][0], 0.04, q["ankle"][2] - 0.045])
        toe = np.array([q["foot"][0], 0.025, q["foot"][2] + 0.05])
        add(f"{s}_foot", {1: f"{s}_foot"}, [heel, q["foot"], toe],
            [(0.03, 0.035), (0.045, 0.025), (0.04, 0.018)], (0.025, 0.02),
            [f"{s}_ankle", f"{s}_ankle", f"{s}_foot", f"{s}_foot"], n_foot, 16, X)
    add("jaw", {0: "jaw"}, [sk["jaw"], (0, 1.515, 0.09)], [(0.035, 0.03), (0.025, 0.02)],
        (0.015, 0.02), ["head", "jaw", "jaw"], 10 if big else 8, 12, X)

    # torso (32 segments) and head (31) take the remaining vertices: 32 a + 31 b = rest
    rest = NUM_VERTICES[kind] - sum(len(t[1]) for t in tubes) - 4
    head_rings = 20 + (-(rest - 31 * 20)) % 32
    torso_rings = (rest - 31 * head_rings) // 32
    assert torso_rings >= 25 and 32 * torso_rings + 31 * head_rings == rest
    add("torso", {0: "pelvis", 1: "spine1", 2: "spine2", 3: "spine3"},
        [sk["pelvis"], sk["spine1"], sk["spine2"], sk["spine3"], (0, 1.43, -0.01)],
        [(0.165, 0.11), (0.15, 0.10), (0.155, 0.105), (0.165, 0.11), (0.17, 0.09)],
        (0.10, 0.05), ["pelvis", "pelvis", "spine1", "spine2", "spine3", "spine3"],
        torso_rings, 32, X)
    add("head", {0: "neck", 1: "head"}, [sk["neck"], sk["head"], (0, 1.64, 0.01)],
        [(0.055, 0.055), (0.068, 0.085), (0.08, 0.10)], (0.03, 0.085),
        ["neck", "neck", "head", "head"], head_rings, 31, X)

    # assemble
    offsets = np.cumsum([0] + [len(t[1]) for t in tubes])
    part = {t[0]: np.arange(offsets[i], offsets[i + 1]) for i, t in enumerate(tubes)}
    verts = np.vstack([t[1] for t in tubes])
    faces = np.vstack([t[2] + offsets[i] for i, t in enumerate(tubes)])
    face_part = np.concatenate([np.full(len(t[2]), i) for i, t in enumerate(tubes)])
    weights = np.vstack([t[3] for t in tubes])
    centres = np.vstack([t[4] for t in tubes])
    rings = {jn: r + offsets[i] for i, t in enumerate(tubes) for jn, r in t[5].items()}
    assert len(verts) == NUM_VERTICES[kind] and sorted(rings) == sorted(names)

    # the vertex_ids landmarks: renumber the vertex nearest each target to that index
    ids = VERTEX_IDS[kind]
    targets = []
    for s, c in (("left", "l"), ("right", "r")):
        mx = 1.0 if s == "left" else -1.0
        ankle, foot = sk[f"{s}_ankle"], sk[f"{s}_foot"]
        targets += [
            (ids[f"{c}eye"], f"{s}_eye", sk[f"{s}_eye_smplhf"] + (0, 0, 0.013), False),
            (ids[f"{c}ear"], "head", np.array([0.085 * mx, 1.61, 0.0]), False),
            (ids[f"{c.upper()}Heel"], f"{s}_foot", np.array([ankle[0], 0.0, ankle[2] - 0.08]),
             False),
            (ids[f"{c.upper()}BigToe"], f"{s}_foot", foot + (-0.025 * mx, -0.005, 0.075), False),
            (ids[f"{c.upper()}SmallToe"], f"{s}_foot", foot + (0.03 * mx, -0.01, 0.05), False),
        ]
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            tip = part[f"{s}_{finger}"][-1]  # the far pole of the finger tube
            targets.append((ids[f"{c}{finger}"], f"{s}_{finger}", verts[tip], False))
    targets.append((ids["nose"], "head", np.array([0.0, 1.595, 0.118]), True))
    order, chosen = np.arange(len(verts)), set()
    for index, label, point, move in targets:
        cand = np.array([i for i in part[label] if i not in chosen])
        old = cand[np.argmin(np.linalg.norm(verts[cand] - point, axis=1))]
        chosen.add(old)
        if move:
            verts[old] = point
        p = int(np.flatnonzero(order == old)[0])
        order[p], order[index] = order[index], order[p]
    new_of_old = np.argsort(order)
    verts, weights, centres = verts[order], weights[order], centres[order]
    faces = new_of_old[faces]
    verts[:, 1] += _Y_SHIFT
    centres[:, 1] += _Y_SHIFT
    labels = np.empty(len(order), dtype=object)
    for label, idx in part.items():
        labels[new_of_old[idx]] = label

    J = len(names)
    regressor = np.zeros((J, len(verts)))
    for jn, ring in rings.items():
        regressor[jid[jn], new_of_old[ring]] = 1.0 / len(ring)

    # shape space
    n_shape = 10 if big else 16
    n_cols = n_shape + (10 if big else 0)
    pelvis = regressor[0] @ verts
    radial = verts - centres
    head = np.isin(labels, ["head", "jaw", "left_eye", "right_eye"])
    shapedirs = np.zeros((len(verts), 3, n_cols))
    shapedirs[:, :, 0] = 0.04 * (verts - pelvis)
    shapedirs[:, :, 1] = 0.08 * radial * ~np.isin(labels, ["left_eye", "right_eye"])[:, None]
    for col in range(2, n_cols):
        freq = rng.normal(0.0, 1.5, (3, 3))
        amp = rng.normal(0.0, 0.003, (3, 3))
        phase = rng.uniform(0, 2 * np.pi, 3)
        field = np.sin(2 * np.pi * verts @ freq.T + phase) @ amp
        shapedirs[:, :, col] = field * (head[:, None] if col >= n_shape else 1.0)

    # pose correctives: radial bulges near each joint, per rotation-matrix entry
    unit_radial = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    coef = rng.normal(0.0, 0.004, (J - 1, 9))
    posedirs = np.einsum("vj,jk,vc->vcjk", *(a.astype(np.float32) for a in
                                             (weights[:, 1:], coef, unit_radial)))
    posedirs = posedirs.reshape(len(verts), 3, -1)

    kintree = np.array([[2**32 - 1] + [jid[_parent(n)] for n in names[1:]], list(range(J))],
                       dtype=np.int64)

    basis, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    mean = np.tile([0.0, 0.0, -0.15], 15) + rng.normal(0.0, 0.02, 45)  # left fingers curl
    arrays = dict(
        v_template=verts, f=faces.astype(np.uint32), shapedirs=shapedirs.astype(np.float32),
        posedirs=posedirs, J_regressor=regressor, weights=weights, kintree_table=kintree,
        hands_componentsl=basis.T, hands_componentsr=basis.T.copy(), hands_meanl=mean,
        hands_meanr=mean * np.tile([1.0, -1.0, -1.0], 15),
    )
    if big:
        front = np.flatnonzero((face_part == len(tubes) - 1)
                               & (verts[faces].mean(1)[:, 2] > 0.06))
        arrays.update(
            lmk_faces_idx=np.sort(rng.choice(front, 51, replace=False)).astype(np.int64),
            lmk_bary_coords=rng.dirichlet(np.ones(3), 51),
            dynamic_lmk_faces_idx=rng.choice(front, (79, 17)).astype(np.int64),
            dynamic_lmk_bary_coords=rng.dirichlet(np.ones(3), (79, 17)),
        )
    np.savez_compressed(path, **arrays)
    return path
