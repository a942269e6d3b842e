"""Random SMPL-family model files in the real formats (no licensed data).

``make_model(kind, seed)`` returns a dict of arrays laid out like a real SMPL (6,890 vertices,
24 joints), SMPL-H (6,890 / 52) or SMPL-X (10,475 / 55) file: a blob of vertices around
plausible joint positions (metres, +y up, +z forward, +x left), sparse positive ``J_regressor``
rows summing to 1 over nearby vertices, sparse normalised skinning weights (every kept weight
≥ 0.02), small smooth ``shapedirs``, ``posedirs`` (random or zero), the real kinematic tree and
random faces, as float32 arrays like the released files.

``write_model(data, path, fmt)`` writes it as ``npz``, a plain-numpy ``pkl`` (loadable by
smplx) or ``pkl_chumpy``: a Python-2-era pickle whose arrays are ``chumpy.ch.Ch`` objects
(state ``{'x': array, ...}``) and whose ``J_regressor`` is a ``scipy.sparse.csc_matrix``,
written through a throwaway fake ``chumpy`` module that is removed again afterwards.
"""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse as sp

# Plausible SMPL-like rest joints (metres): (x left, y up, z forward) of the left side and centre.
_SMPL_J = {
    "pelvis": (0.0, -0.23, 0.02), "left_hip": (0.06, -0.32, 0.01), "spine1": (0.0, -0.12, -0.005),
    "left_knee": (0.10, -0.70, 0.0), "spine2": (0.0, 0.02, 0.01), "left_ankle": (0.09, -1.12, -0.04),
    "spine3": (0.0, 0.08, 0.03), "left_foot": (0.12, -1.17, 0.08), "neck": (0.0, 0.29, -0.01),
    "left_collar": (0.08, 0.20, 0.0), "head": (0.0, 0.38, 0.04), "left_shoulder": (0.18, 0.23, -0.01),
    "left_elbow": (0.44, 0.21, -0.03), "left_wrist": (0.70, 0.22, -0.03), "left_hand": (0.79, 0.21, -0.04),
}
SMPL_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # the SMPL-H / SMPL-X / MANO order
_FINGER_DIR = {"index": (0.1, 0.0, 0.03), "middle": (0.1, 0.0, 0.0), "pinky": (0.08, 0.0, -0.045),
               "ring": (0.09, 0.0, -0.022), "thumb": (0.04, -0.02, 0.05)}


def _pos(name: str) -> np.ndarray:
    if name.startswith("right_"):
        x, y, z = _SMPL_J["left_" + name[6:]]
        return np.array([-x, y, z])
    return np.array(_SMPL_J[name])


def skeleton(kind: str) -> tuple[list[str], list[int], np.ndarray]:
    """Joint names, parents and plausible rest positions (J×3) of a SMPL / SMPL-H / SMPL-X file."""
    names = list(SMPL_NAMES[:22])
    parents = list(SMPL_PARENTS[:22])
    pos = [_pos(n) for n in names]
    if kind == "smpl":
        return list(SMPL_NAMES), list(SMPL_PARENTS), np.array([_pos(n) for n in SMPL_NAMES])
    if kind == "smplx":
        head = np.array(_SMPL_J["head"])
        for n, off in (("jaw", (0.0, -0.04, 0.03)), ("left_eye_smplhf", (0.03, 0.06, 0.07)),
                       ("right_eye_smplhf", (-0.03, 0.06, 0.07))):
            names.append(n), parents.append(15), pos.append(head + off)
    for side, sign, wrist in (("left", 1.0, 20), ("right", -1.0, 21)):
        for f in _FINGERS:
            d = np.array(_FINGER_DIR[f]) * (sign, 1.0, 1.0)
            for k in (1, 2, 3):
                names.append(f"{side}_{f}{k}")
                parents.append(wrist if k == 1 else len(names) - 2)
                pos.append(pos[wrist] + d * (0.9 + 0.35 * (k - 1)))
    return names, parents, np.array(pos)


#: Anatomical places of the keypoint vertices (left side; right mirrors x): joint and offset (m),
#: deliberately not the built-in body's numbers.
_KEYPOINT_PLACES = {
    "nose": ("head", (0.0, 0.03, 0.11)), "left_eye": ("head", (0.034, 0.065, 0.085)),
    "left_ear": ("head", (0.078, 0.04, 0.0)), "left_big_toe": ("left_foot", (-0.015, -0.03, 0.085)),
    "left_small_toe": ("left_foot", (0.035, -0.03, 0.045)), "left_heel": ("left_ankle", (0.005, -0.075, -0.055)),
    "left_thumb": ("left_wrist", (0.05, -0.02, 0.055)), "left_index": ("left_hand", (0.07, 0.0, 0.02)),
    "left_pinky": ("left_hand", (0.05, 0.0, -0.04)),
}


def _keypoint_vertices(kind: str) -> dict[int, tuple[str, np.ndarray]]:
    """Vertex id → (joint name, offset) of every keypoint vertex of ``kind``'s topology."""
    from trophies_graph.body.smpl import SMPL_VERTEX_IDS, SMPLX_VERTEX_IDS

    ids = SMPLX_VERTEX_IDS if kind == "smplx" else SMPL_VERTEX_IDS
    out = {}
    for name, (joint, off) in _KEYPOINT_PLACES.items():
        for side, sx in (("left", 1.0), ("right", -1.0)):
            n = name.replace("left", side)
            j = joint.replace("left", side)
            if n in ids:
                out[ids[n]] = (j, np.array(off) * (sx, 1.0, 1.0))
    return out


def make_model(kind: str = "smpl", seed: int = 0, *, n_shape: int = 10, posedirs: str = "random",
               n_expression: int = 10, anatomical_keypoints: bool = False) -> dict:
    """Arrays of a random model file of ``kind`` ('smpl', 'smplh', 'smplx').

    ``anatomical_keypoints``: the vertices that the body models read as keypoints (nose, eyes,
    ears, toes, heels, finger tips: ``trophies_graph.body.smpl`` vertex ids) sit at anatomical
    places near their joint (``_KEYPOINT_PLACES``), skinned to it and its parent like the other
    vertices and left out of the joint regressor, so the file's people are believable bodies of a
    model that is not the built-in one. Default False: every vertex is random (the file layout
    tests)."""
    rng = np.random.default_rng(seed)
    names, parents, J = skeleton(kind)
    nJ = len(J)
    V = 10475 if kind == "smplx" else 6890
    # vertices: a blob around each joint (more around the body than around finger joints)
    size = np.array([0.3 if "1" in n or "2" in n or "3" in n or "eye" in n or n == "jaw" else 1.0
                     for n in names])
    home = rng.choice(nJ, size=V, p=size / size.sum())
    home[:nJ] = np.arange(nJ)  # every joint owns vertices
    spread = np.where(size[home] < 1.0, 0.012, 0.045)[:, None]
    v = J[home] + rng.normal(size=(V, 3)) * spread
    placed = _keypoint_vertices(kind) if anatomical_keypoints else {}
    for vid, (joint, off) in placed.items():
        home[vid] = names.index(joint)
        v[vid] = J[home[vid]] + off
    # sparse skinning: home joint, its parent, sometimes a third joint
    W = np.zeros((V, nJ))
    W[np.arange(V), home] = rng.uniform(0.5, 1.0, V)
    par = np.array([parents[h] if parents[h] >= 0 else h for h in home])
    W[np.arange(V), par] += rng.uniform(0.05, 0.5, V)
    third = rng.random(V) < 0.3
    W[np.flatnonzero(third), rng.integers(0, nJ, third.sum())] += rng.uniform(0.05, 0.2, third.sum())
    for vid in placed:  # a keypoint vertex follows its joint and that joint's parent only
        keep = W[vid, [home[vid], par[vid]]]
        W[vid] = 0.0
        W[vid, [home[vid], par[vid]]] = keep
    W /= W.sum(axis=1, keepdims=True)
    # J_regressor: 8–16 vertices of each joint's blob, positive, rows summing to 1
    Jreg = np.zeros((nJ, V))
    for j in range(nJ):
        own = np.flatnonzero(home == j)
        if placed:
            own = own[~np.isin(own, list(placed))]
        pick = rng.choice(own, size=min(len(own), int(rng.integers(8, 17))), replace=False)
        w = rng.uniform(0.2, 1.0, len(pick))
        Jreg[j, pick] = w / w.sum()
    # shape space: a scale mode plus smooth random linear fields and small noise (metres per unit β)
    n_dirs = n_shape + (n_expression if kind == "smplx" else 0)
    c = v.mean(axis=0)
    sd = np.empty((V, 3, n_dirs))
    for k in range(n_dirs):
        A = rng.normal(size=(3, 3)) * (0.03 if k == 0 else 0.012)
        if k == 0:
            A = np.eye(3) * 0.03
        sd[:, :, k] = (v - c) @ A.T + rng.normal(size=(V, 3)) * 0.002
    P = 9 * (nJ - 1)
    pd = rng.normal(size=(V, 3, P)) * 0.004 if posedirs == "random" else np.zeros((V, 3, P))
    kintree = np.array([[4294967295] + list(parents[1:]), list(range(nJ))], dtype=np.int64)
    faces = rng.integers(0, V, size=(2 * V - 4, 3)).astype(np.int64)
    # float32 like the released files (smplx also rounds every array to float32 when loading)
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    W = f32(W)
    W /= W.sum(axis=1, keepdims=True, dtype=np.float64).astype(np.float32)
    data = {
        "v_template": f32(v), "shapedirs": f32(sd), "posedirs": f32(pd), "J_regressor": f32(Jreg),
        "weights": W, "kintree_table": kintree, "f": faces,
    }
    if kind in ("smplh", "smplx"):
        for s in "lr":
            q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
            data[f"hands_components{s}"] = f32(q)
            data[f"hands_mean{s}"] = f32(rng.normal(size=45) * 0.1)
    if kind == "smplx":
        data["lmk_faces_idx"] = rng.integers(0, len(faces), 51).astype(np.int64)
        b = rng.uniform(0.1, 1.0, (51, 3))
        data["lmk_bary_coords"] = f32(b / b.sum(axis=1, keepdims=True))
    return data


class _FakeCh:
    """Pickles like a leaf ``chumpy.ch.Ch``: class chumpy.ch.Ch, state = its __dict__ with 'x'."""

    def __init__(self, x):
        self.__dict__.update({"x": np.asarray(x), "_dirty_vars": set(), "_itr": None,
                              "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False})

    def __reduce_ex__(self, protocol):
        import copyreg

        return copyreg.__newobj__, (type(self),), dict(self.__dict__)


def _dump_chumpy(data: dict, path: Path) -> None:
    mods = {name: types.ModuleType(name) for name in ("chumpy", "chumpy.ch")}
    Ch = type("Ch", (_FakeCh,), {"__module__": "chumpy.ch"})
    Ch.__qualname__ = "Ch"
    mods["chumpy.ch"].Ch = Ch
    mods["chumpy"].ch = mods["chumpy.ch"]
    saved = {n: sys.modules.get(n) for n in mods}
    sys.modules.update(mods)
    try:
        out = {}
        for k, val in data.items():
            if k in ("v_template", "shapedirs", "posedirs", "weights"):
                out[k] = Ch(val)
            elif k == "J_regressor":
                out[k] = sp.csc_matrix(val)
            else:
                out[k] = val
        out["J"] = Ch(np.asarray(data["J_regressor"]) @ np.asarray(data["v_template"]))
        out["bs_style"], out["bs_type"] = "lbs", "lrotmin"
        with open(path, "wb") as fh:
            pickle.dump(out, fh, protocol=2)
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m


def write_model(data: dict, path, fmt: str) -> Path:
    """Write ``data`` as ``fmt``: 'npz', 'pkl' (plain numpy) or 'pkl_chumpy'; returns the path."""
    path = Path(path)
    if fmt == "npz":
        np.savez(path, **data)
    elif fmt == "pkl":
        with open(path, "wb") as fh:
            pickle.dump(dict(data), fh, protocol=2)
    elif fmt == "pkl_chumpy":
        _dump_chumpy(data, path)
    else:
        raise ValueError(fmt)
    return path
