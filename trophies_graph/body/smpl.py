"""SMPL, SMPL-H and SMPL-X bodies loaded from the user's own model file (never shipped).

``SMPLBody.from_file(path, n_betas=10)`` reads a ``.npz`` or ``.pkl`` model file with the standard
keys ``v_template (V×3), shapedirs (V×3×S), J_regressor (J×V, dense or scipy.sparse), weights
(V×J), kintree_table (2×J)`` (``posedirs`` and ``f`` are checked when present but not needed).
Pickles are read **without chumpy and without executing anything**: a restricted unpickler
resolves only numpy, ``scipy.sparse`` matrices (rebuilt from their pickled state by plain
numpy), a few builtins, and chumpy classes, which become inert stand-ins whose pickled state
yields the array (a leaf ``chumpy.Ch`` keeps it under ``'x'``). Anything else raises
:class:`InputError` naming the file and the class.

Frames and units: SMPL's canonical frame is the project's (+y up, +z forward, +x the body's
left), metres. Rest joints are exact and linear in β::

    J_abs(β) = J_regressor · (v_template + shapedirs[..., :B] · β)       (file joints)
    J(β)     = J_abs(β)[skeleton] − J_abs(β)[0]                         (root at the origin)

Skeleton: every model exposes SMPL-24 (``SMPL24_JOINTS``). SMPL files map one to one. SMPL-H
(52 joints) and SMPL-X (55 joints) share their first 22 joints with SMPL; ``left_hand`` /
``right_hand`` are the **middle-finger base joints** (``left_middle1`` / ``right_middle1``,
children of the wrists). For skinned keypoints their skinning weights are merged onto the
24-joint skeleton: finger joints onto that side's hand joint, jaw and eyes (SMPL-X) onto
``head``. With the 24-joint θ_hand = 0 this is exactly SMPL-H/SMPL-X with flat fingers
(``flat_hand_mean=True``, zero hand pose) and zero jaw/eye pose.

Keypoints (``attachments()``), all without pose correctives (``posedirs`` are ignored):

- joints: shoulders, elbows, wrists, hips, knees, ankles are the SMPL joints (rigid, offset 0);
  ``neck`` is the midpoint of the two shoulder joints and ``mid_hip`` that of the two hip joints
  (OpenPose's definitions).
- skinned vertices (files of SMPL/SMPL-H topology, 6,890 vertices, or SMPL-X, 10,475): nose,
  eyes, ears, big/small toes, heels, and the pinky/index/thumb **fingertips**, at the vertex ids
  of ``smplx.vertex_ids`` (tables below). ``foot_index`` is 0.75·big toe + 0.25·small toe (about
  the second toe tip). ``head_top`` is the highest template vertex (max y at β = 0) skinned
  mostly to ``head``. A vertex keypoint is ``Σ_j w_vj G_j (v(β) − J_abs_j(β))``: one attachment
  per joint with offset ``v(β) − J_abs_j(β)`` (linear in β). Skinning weights are renormalised
  to sum 1, those below ``MIN_WEIGHT`` = 1e-4 are dropped and the rest renormalised again (moves
  a point by at most ≈ 1e-4 × its distance to the dropped joint).
- eye inner/outer corners and mouth corners (MediaPipe): for SMPL-X files with the landmark
  embedding (``lmk_faces_idx``, ``lmk_bary_coords``, 51 static iBUG-68 points 17–67) they are the
  exact mesh landmarks 36/39/42/45 and 48/54. Otherwise they are **approximate** affine
  combinations of the eye, nose and ear vertices from average face proportions (about 1–2 cm
  off; listed in ``SMPLBody.approximate_keypoints``; pass ``approximate_face=False`` to leave
  them out).

A file whose vertex count matches neither topology gets the joint keypoints only;
``keypoints(layout)`` then raises the model error listing what is available.

SMPL parameters: smplx poses the pelvis at ``transl + J_abs_0(β)`` with rotation
``Exp(global_orient)`` (it rotates about the pelvis joint), so ``w_T_root = [Exp(global_orient)
| transl + J_abs_0(β)]`` and θ = ``body_pose``; see :meth:`SMPLBody.from_smpl_params` and
:meth:`SMPLBody.to_smpl_params`. The world frame is whatever frame the parameters are in: no
axis conversion happens here.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS, LinearBodyModel, check_parents
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import check_poses, exp_so3, log_so3

#: Skinning weights below this (after renormalising) are dropped from vertex keypoints.
MIN_WEIGHT = 1e-4

#: Keys a model file must have (``posedirs`` and ``f`` are validated when present).
REQUIRED_KEYS = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table")

#: Vertex ids on the SMPL / SMPL-H topology (6,890 vertices), from ``smplx.vertex_ids['smplh']``.
SMPL_VERTEX_IDS: dict[str, int] = {
    "nose": 332, "left_eye": 2800, "right_eye": 6260, "left_ear": 583, "right_ear": 4071,
    "left_big_toe": 3216, "left_small_toe": 3226, "left_heel": 3387,
    "right_big_toe": 6617, "right_small_toe": 6624, "right_heel": 6787,
    "left_thumb": 2746, "left_index": 2319, "left_pinky": 2673,
    "right_thumb": 6191, "right_index": 5782, "right_pinky": 6133,
}
#: Vertex ids on the SMPL-X topology (10,475 vertices), from ``smplx.vertex_ids['smplx']``.
SMPLX_VERTEX_IDS: dict[str, int] = {
    "nose": 9120, "left_eye": 9448, "right_eye": 9929, "left_ear": 6, "right_ear": 616,
    "left_big_toe": 5770, "left_small_toe": 5780, "left_heel": 8846,
    "right_big_toe": 8463, "right_small_toe": 8474, "right_heel": 8635,
    "left_thumb": 5361, "left_index": 4933, "left_pinky": 5286,
    "right_thumb": 8079, "right_index": 7669, "right_pinky": 8022,
}
TOPOLOGIES: dict[int, tuple[str, dict[str, int]]] = {
    6890: ("smpl", SMPL_VERTEX_IDS),
    10475: ("smplx", SMPLX_VERTEX_IDS),
}

#: SMPL-X static landmark index (iBUG-68 numbering minus 17) of the MediaPipe face points.
SMPLX_STATIC_LANDMARKS: dict[str, int] = {
    "right_eye_outer": 36 - 17, "right_eye_inner": 39 - 17,
    "left_eye_inner": 42 - 17, "left_eye_outer": 45 - 17,
    "mouth_right": 48 - 17, "mouth_left": 54 - 17,
}

#: Approximate face points as affine combinations of vertex keypoints (coefficients sum to 1):
#: eye corners at ±0.22 of the inter-eye vector from each eye; mouth corners at
#: m + 1.6 (nose − m) + 0.3 (ear_mid − m) ± 0.4 (left_eye − right_eye), m the eye midpoint.
APPROXIMATE_FACE: dict[str, dict[str, float]] = {
    "left_eye_inner": {"left_eye": 0.78, "right_eye": 0.22},
    "left_eye_outer": {"left_eye": 1.22, "right_eye": -0.22},
    "right_eye_inner": {"right_eye": 0.78, "left_eye": 0.22},
    "right_eye_outer": {"right_eye": 1.22, "left_eye": -0.22},
    "mouth_left": {"nose": 1.6, "left_ear": 0.15, "right_ear": 0.15, "left_eye": -0.05, "right_eye": -0.85},
    "mouth_right": {"nose": 1.6, "left_ear": 0.15, "right_ear": 0.15, "right_eye": -0.05, "left_eye": -0.85},
}

_JOINT_KEYPOINTS = (
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
_MIDPOINTS = {"neck": ("left_shoulder", "right_shoulder"), "mid_hip": ("left_hip", "right_hip")}

# Per file kind: number of file joints, source joint of each SMPL-24 joint, and the SMPL-24 joint
# each file joint's skinning weight is merged onto.
_N_BODY = 22  # joints 0..21 are shared by SMPL, SMPL-H and SMPL-X


def _kind_tables(n_joints: int):
    if n_joints == 24:
        return "smpl", np.arange(24), np.arange(24)
    if n_joints == 52:  # 22 body + 15 left hand + 15 right hand (index, middle, pinky, ring, thumb)
        merge = np.r_[np.arange(_N_BODY), np.full(15, 22), np.full(15, 23)]
        return "smplh", np.r_[np.arange(_N_BODY), 22 + 3, 37 + 3], merge
    if n_joints == 55:  # 22 body + jaw, left eye, right eye + 15 + 15 hand joints
        merge = np.r_[np.arange(_N_BODY), np.full(3, 15), np.full(15, 22), np.full(15, 23)]
        return "smplx", np.r_[np.arange(_N_BODY), 25 + 3, 40 + 3], merge
    raise InputError(
        f"J_regressor: {n_joints} joints; supported: 24 (SMPL), 52 (SMPL-H), 55 (SMPL-X)"
    )


# --------------------------------------------------------------------------- restricted unpickling


class _ChumpyStandIn:
    """Inert stand-in for any chumpy class: records constructor args and pickled state."""

    chumpy_class = "chumpy"

    def __init__(self, *args, **kwargs):
        self.args, self.state = args, None

    def __setstate__(self, state):
        self.state = state


class _SparseStandIn:
    """Inert stand-in for a scipy.sparse matrix: records its pickled state."""

    sparse_class = "scipy.sparse"

    def __init__(self, *args, **kwargs):
        self.args, self.state = args, None

    def __setstate__(self, state):
        self.state = state


_SPARSE_NAMES = {"csc_matrix", "csr_matrix", "coo_matrix", "csc_array", "csr_array", "coo_array"}
_BUILTINS = {"set", "frozenset", "object", "list", "dict", "tuple", "bytearray", "bytes", "complex",
             "int", "float", "bool", "str"}


def _numpy_core(sub: str):
    import importlib

    try:
        return importlib.import_module(f"numpy._core.{sub}")
    except ImportError:  # numpy < 2
        return importlib.import_module(f"numpy.core.{sub}")


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only numpy, scipy.sparse (as stand-ins), chumpy (as stand-ins) and safe builtins."""

    def __init__(self, file, source: str):
        super().__init__(file, encoding="latin1")
        self.source = source
        self._stand_ins: dict[tuple[str, str], type] = {}

    def find_class(self, module, name):
        import _compat_pickle

        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if module == "chumpy" or module.startswith("chumpy."):
            return self._stand_in(_ChumpyStandIn, "chumpy_class", module, name)
        if module.startswith("scipy.sparse") and name in _SPARSE_NAMES:
            return self._stand_in(_SparseStandIn, "sparse_class", module, name)
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in (
                "_reconstruct", "scalar"):
            return getattr(_numpy_core("multiarray"), name)
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            return getattr(_numpy_core("numeric"), name)
        if module == "builtins" and name in _BUILTINS:
            import builtins

            return getattr(builtins, name)
        if (module, name) in (("copyreg", "_reconstructor"), ("_codecs", "encode"),
                              ("collections", "OrderedDict")):
            return super().find_class(module, name)
        raise InputError(
            f"{self.source}: the pickle references {module}.{name}, which is not an allowed "
            "class (only numpy arrays, scipy.sparse matrices and chumpy arrays are read)"
        )

    def _stand_in(self, base, attr, module, name):
        key = (module, name)
        if key not in self._stand_ins:
            self._stand_ins[key] = type(name, (base,), {attr: f"{module}.{name}"})
        return self._stand_ins[key]


def _densify(obj: _SparseStandIn, where: str) -> np.ndarray:
    st = obj.state if isinstance(obj.state, dict) else {}
    shape = st.get("_shape", st.get("shape"))
    kind = obj.sparse_class.rsplit(".", 1)[-1][:3]
    try:
        n_rows, n_cols = (int(s) for s in shape)
        data = np.asarray(st["data"], dtype=np.float64).ravel()
        if kind in ("csc", "csr"):
            indices = np.asarray(st["indices"], dtype=np.int64).ravel()
            indptr = np.asarray(st["indptr"], dtype=np.int64).ravel()
            n_major = n_cols if kind == "csc" else n_rows
            if len(indptr) != n_major + 1 or len(indices) != len(data) or indptr[-1] != len(data):
                raise ValueError("inconsistent index arrays")
            major = np.repeat(np.arange(n_major), np.diff(indptr))
            rows, cols = (indices, major) if kind == "csc" else (major, indices)
        else:  # coo
            if "coords" in st:
                rows, cols = (np.asarray(c, dtype=np.int64).ravel() for c in st["coords"])
            else:
                rows = np.asarray(st["row"], dtype=np.int64).ravel()
                cols = np.asarray(st["col"], dtype=np.int64).ravel()
            if not len(rows) == len(cols) == len(data):
                raise ValueError("inconsistent index arrays")
        if len(data) and (rows.min() < 0 or rows.max() >= n_rows or cols.min() < 0 or cols.max() >= n_cols):
            raise ValueError("indices out of range")
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: cannot read the pickled {obj.sparse_class} ({exc})") from None
    dense = np.zeros((n_rows, n_cols))
    np.add.at(dense, (rows, cols), data)
    return dense


def _to_array(value, where: str):
    """Resolve stand-ins (chumpy, sparse) and size-1 object arrays to plain numpy values."""
    if isinstance(value, _ChumpyStandIn):
        state = value.state
        if isinstance(state, dict) and "x" in state:
            return _to_array(state["x"], where)
        if not isinstance(state, dict) and value.args:
            return _to_array(value.args[0], where)
        keys = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise InputError(
            f"{where}: a {value.chumpy_class} object without array data 'x' (state: {keys}); "
            "only leaf chumpy arrays can be read without chumpy"
        )
    if isinstance(value, _SparseStandIn):
        return _densify(value, where)
    if isinstance(value, np.ndarray) and value.dtype == object:
        if value.size == 1:
            return _to_array(value.reshape(-1)[0], where)
        items = [np.asarray(_to_array(v, where)) for v in value.reshape(-1)]
        return np.stack(items).reshape(value.shape + items[0].shape)
    return value


def _restricted_load(fh, source: str):
    try:
        return _RestrictedUnpickler(fh, source).load()
    except InputError:
        raise
    except Exception as exc:  # corrupt or truncated pickle
        raise InputError(f"{source}: cannot be read as a pickle ({type(exc).__name__}: {exc})") from None


_WANTED_KEYS = REQUIRED_KEYS + ("posedirs", "f", "lmk_faces_idx", "lmk_bary_coords")


def _read_npz(path: Path) -> dict:
    out = {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            for key in _WANTED_KEYS:
                if key not in npz.files:
                    continue
                try:
                    out[key] = npz[key]
                except ValueError:  # an object array: read its pickle through the restricted unpickler
                    out[key] = _read_npz_object(path, key)
    except InputError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise InputError(f"{path}: cannot be read as a .npz archive ({exc})") from None
    return out


def _read_npz_object(path: Path, key: str):
    with zipfile.ZipFile(path) as zf, zf.open(key + ".npy") as fh:
        raw = fh.read()
    if raw[:6] != b"\x93NUMPY":
        raise InputError(f"{path}: key {key!r} is not a .npy array")
    major = raw[6]
    if major == 1:
        start = 10 + int.from_bytes(raw[8:10], "little")
    else:
        start = 12 + int.from_bytes(raw[8:12], "little")
    return _restricted_load(io.BytesIO(raw[start:]), f"{path} (key {key!r})")


def read_model_file(path) -> dict:
    """Arrays of a SMPL-family ``.npz`` / ``.pkl`` file as a plain dict (no code is executed)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"SMPL model file {path}: not found")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _read_npz(path)
    if suffix == ".pkl":
        with open(path, "rb") as fh:
            data = _restricted_load(fh, str(path))
        if not isinstance(data, Mapping):
            raise InputError(f"{path}: expected a pickled dict of arrays, got {type(data).__name__}")
        return {k: v for k, v in data.items() if k in _WANTED_KEYS}
    raise InputError(f"SMPL model file {path}: unknown extension {path.suffix!r}; expected .npz or .pkl")


# --------------------------------------------------------------------------- validation


class _ModelArrays:
    """The arrays of one model file, read key by key; errors name ``source`` and the key."""

    def __init__(self, arrays: Mapping, source: str):
        self.arrays, self.source = arrays, source

    def error(self, key: str, msg: str) -> InputError:
        return InputError(f"{self.source}: {key}: {msg}")

    def raw(self, key: str):
        """``arrays[key]`` with chumpy / sparse stand-ins resolved (:func:`_to_array`)."""
        return _to_array(self.arrays[key], f"{self.source}: {key}")

    def array(self, key: str, dtype=np.float64) -> np.ndarray:
        """``arrays[key]`` as a contiguous ``dtype`` array."""
        v = self.raw(key)
        try:
            return np.ascontiguousarray(v, dtype=dtype)
        except (TypeError, ValueError) as exc:
            raise self.error(key, f"cannot be read as a {np.dtype(dtype).name} array ({exc})") from None

    def shaped(self, key: str, x: np.ndarray, shape) -> np.ndarray:
        return check_array(x, f"{self.source}: {key}", shape)


def _template_and_regressor(m: _ModelArrays):
    """``v_template`` (V, 3) m and ``J_regressor`` (J, V) → ``(v0, Jreg, tables)``, ``tables`` the
    kind tables of J joints (:func:`_kind_tables`: kind, SMPL-24 source joints, merge map)."""
    v0 = m.shaped("v_template", m.array("v_template"), (None, 3))
    V = len(v0)
    Jreg = m.array("J_regressor")
    if Jreg.ndim != 2 or Jreg.shape[1] != V:
        raise m.error("J_regressor", f"expected shape J×{V} (v_template has {V} vertices), got "
                      f"{'×'.join(map(str, Jreg.shape))}")
    Jreg = m.shaped("J_regressor", Jreg, (None, V))
    try:
        tables = _kind_tables(len(Jreg))
    except InputError as exc:
        raise InputError(f"{m.source}: {exc}") from None
    return v0, Jreg, tables


def _shape_dirs(m: _ModelArrays, V: int, kind: str, n_betas) -> np.ndarray:
    """``shapedirs`` (V, 3, S) → its first ``n_betas`` shape components (V, 3, n_betas), m per unit
    β; SMPL-X's expression components (after its 300 or 10 shape ones) are never used."""
    sd = m.array("shapedirs")
    if sd.ndim != 3 or sd.shape[:2] != (V, 3):
        raise m.error("shapedirs", f"expected shape {V}×3×S (v_template has {V} vertices), got "
                      f"{'×'.join(map(str, sd.shape))}")
    S = sd.shape[2]
    # SMPL-X stores shape then expression components: 300 + 100, or 10 + 10 in older files.
    n_shape = (300 if S >= 400 else min(S, 10)) if kind == "smplx" else S
    if not isinstance(n_betas, (int, np.integer)) or isinstance(n_betas, bool) or n_betas < 1:
        raise InputError(f"n_betas: expected a positive integer, got {n_betas!r}")
    if n_betas > n_shape:
        raise m.error("shapedirs", f"the file has {n_shape} shape components ({kind}, shapedirs "
                      f"{V}×3×{S}); n_betas={n_betas} asks for more; use n_betas ≤ {n_shape}")
    return m.shaped("shapedirs", sd[:, :, :n_betas], (V, 3, n_betas))


def _skinning_weights(m: _ModelArrays, V: int, J: int) -> np.ndarray:
    """``weights`` (V, J): per vertex ≥ 0 and summing to 1 (tolerance 1e-3)."""
    W = m.array("weights")
    if W.shape != (V, J):
        raise m.error("weights", f"expected shape {V}×{J} (vertices × joints of J_regressor), got "
                      f"{'×'.join(map(str, W.shape))}")
    W = m.shaped("weights", W, (V, J))
    badness = np.abs(W.sum(axis=1) - 1.0) + np.maximum(-W.min(axis=1), 0.0)
    if W.min() < -1e-6 or badness.max() > 1e-3:
        bad = int(np.argmax(badness))
        raise m.error("weights", f"skinning weights must be ≥ 0 and sum to 1 per vertex (vertex {bad}: "
                      f"sum {W[bad].sum():.6g}, min {W[bad].min():.6g})")
    return W


def _check_kintree(m: _ModelArrays, J: int, tables) -> None:
    """``kintree_table`` (2, J) [parent; joint id]: a tree rooted at joint 0 that is SMPL-24's on
    the body joints, with SMPL-H / SMPL-X's extra joints inside their merged joint's group."""
    kt = np.asarray(m.raw("kintree_table"))
    if kt.ndim != 2 or kt.shape != (2, J) or kt.dtype.kind not in "iuf":
        raise m.error("kintree_table", f"expected a 2×{J} integer table (J_regressor has {J} joints), "
                      f"got {kt.dtype} of shape {'×'.join(map(str, kt.shape))}")
    kt = kt.astype(np.int64)
    if not np.array_equal(kt[1], np.arange(J)):
        raise m.error("kintree_table", "row 1 must list the joint ids 0..J−1 in order")
    parents = kt[0].copy()
    if 0 <= parents[0] < J:
        raise m.error("kintree_table", f"joint 0 must be the root (no parent), got parent {parents[0]}")
    parents[0] = -1
    try:
        check_parents(parents, [f"joint {j}" for j in range(J)])
    except InputError as exc:
        raise m.error("kintree_table", str(exc)) from None
    kind, _, merge = tables
    for j in range(1, J):
        if j < _N_BODY or kind == "smpl":
            ok = parents[j] == SMPL24_PARENTS[j]
            want = f"parent {SMPL24_PARENTS[j]} (the SMPL-24 tree)"
        else:
            t = merge[j]
            ok = merge[parents[j]] in (t, SMPL24_PARENTS[t])
            want = f"a parent in the {SMPL24_JOINTS[t]} group or {SMPL24_JOINTS[SMPL24_PARENTS[t]]}"
        if not ok:
            raise m.error("kintree_table", f"joint {j} has parent {parents[j]}; a {kind} file needs {want}")
    if kind != "smpl":
        for t, s in ((22, tables[1][22]), (23, tables[1][23])):
            if parents[s] != SMPL24_PARENTS[t]:
                raise m.error("kintree_table", f"joint {s} (middle-finger base, used as "
                              f"{SMPL24_JOINTS[t]}) must be a child of joint {SMPL24_PARENTS[t]}")


def _mesh_fields(m: _ModelArrays, V: int, J: int, kind: str) -> dict:
    """The optional fields → {``f`` (F, 3) int64 vertex indices, ``lmk`` (SMPL-X's 51 static
    landmarks: (51, 3) vertex indices, (51, 3) barycentric weights)} when present; ``posedirs``
    is only checked ((V, 3, 9·(J−1)) or (9·(J−1), 3·V))."""
    out = {}
    if "posedirs" in m.arrays:
        pd = m.array("posedirs")
        P = 9 * (J - 1)
        if pd.shape not in ((V, 3, P), (P, 3 * V)):
            raise m.error("posedirs", f"expected shape {V}×3×{P}, got {'×'.join(map(str, pd.shape))}")
    if "f" in m.arrays:
        f = np.asarray(m.raw("f"))
        if (f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu"
                or (f.size and (f.min() < 0 or f.max() >= V))):
            raise m.error("f", f"expected F×3 integer vertex indices in [0, {V}), got {f.dtype} "
                          f"of shape {'×'.join(map(str, f.shape))}")
        out["f"] = f.astype(np.int64)
        if kind == "smplx" and "lmk_faces_idx" in m.arrays and "lmk_bary_coords" in m.arrays:
            li = np.asarray(m.raw("lmk_faces_idx")).reshape(-1)
            lb = np.asarray(m.raw("lmk_bary_coords"), dtype=np.float64)
            if (li.dtype.kind in "iu" and li.shape == (51,) and lb.shape == (51, 3)
                    and li.min() >= 0 and li.max() < len(f) and np.isfinite(lb).all()):
                out["lmk"] = (out["f"][li.astype(np.int64)], lb)
            else:
                raise m.error("lmk_faces_idx", f"expected 51 static landmarks (faces {li.shape}, "
                              f"barycentric {lb.shape}) indexing the {len(f)} faces")
    return out


# --------------------------------------------------------------------------- the model


class SMPLBody(LinearBodyModel):
    """A SMPL / SMPL-H / SMPL-X body on the SMPL-24 skeleton (canonical frame, metres).

    Attributes: ``kind`` ("smpl", "smplh" or "smplx"), ``topology`` ("smpl", "smplx" or None),
    ``joints0`` (24×3), ``joint_dirs`` (24×3×B) rest joints relative to the root,
    ``root0`` (3,) and ``root_dirs`` (3×B) the absolute root joint J_abs_0(β) = root0 +
    root_dirs·β, ``v_template`` (V×3), ``shapedirs`` (V×3×B), ``skinning_weights`` (V×24, merged),
    ``faces`` (F×3 or None), ``approximate_keypoints`` (names placed by average proportions).
    """

    def __init__(self, arrays: Mapping, n_betas: int = 10, *, source: str = "<arrays>",
                 approximate_face: bool = True):
        """Build from a mapping of model arrays (see :func:`read_model_file`); validates all."""
        self.source = str(source)
        a = self._validated(arrays, n_betas)
        kind, src, merge = a["tables"]
        self.kind = kind
        self.n_betas = int(n_betas)
        self.name = f"{kind}:{Path(self.source).name}"
        self.joint_names = SMPL24_JOINTS
        self.parents = np.array(SMPL24_PARENTS, dtype=np.int64)
        Jreg, v0, dirs = a["J_regressor"], a["v_template"], a["shapedirs"]
        j_abs0 = Jreg[src] @ v0  # 24×3
        j_abs_dirs = np.einsum("jv,vcb->jcb", Jreg[src], dirs)  # 24×3×B
        self.root0, self.root_dirs = j_abs0[0].copy(), j_abs_dirs[0].copy()
        self.joints0 = j_abs0 - j_abs0[0]
        self.joint_dirs = j_abs_dirs - j_abs_dirs[0]
        self._j_abs0, self._j_abs_dirs = j_abs0, j_abs_dirs
        self.v_template, self.shapedirs = v0, dirs
        W = np.zeros((len(v0), 24))
        np.add.at(W.T, merge, a["weights"].T)
        self.skinning_weights = W
        self.faces = a.get("f")
        self._lmk = a.get("lmk")
        topo = TOPOLOGIES.get(len(v0))
        self.topology = topo[0] if topo else None
        self._vertex_ids = topo[1] if topo else {}
        if (self.topology == "smplx") != (kind == "smplx"):  # vertex count of the other family
            self.topology, self._vertex_ids = None, {}
        self._approximate_face = bool(approximate_face)
        self.approximate_keypoints: frozenset[str] = frozenset()
        self._attachments = self._build_attachments()

    @classmethod
    def from_file(cls, path, n_betas: int = 10, *, approximate_face: bool = True) -> "SMPLBody":
        """Load a SMPL / SMPL-H / SMPL-X ``.npz`` or ``.pkl`` file using its first ``n_betas`` shapes."""
        return cls(read_model_file(path), n_betas, source=str(path), approximate_face=approximate_face)

    # ----------------------------------------------------------------- validation

    def _validated(self, arrays: Mapping, n_betas) -> dict:
        """The model arrays, checked → {``v_template`` (V, 3), ``J_regressor`` (J, V), ``shapedirs``
        (V, 3, n_betas), ``weights`` (V, J), ``tables`` (kind tables), and ``f`` / ``lmk`` when the
        file has them}; every error names the file (``self.source``) and the key."""
        src = self.source
        missing = [k for k in REQUIRED_KEYS if k not in arrays]
        if missing:
            raise InputError(
                f"{src}: missing keys {missing}; a SMPL model file needs {', '.join(REQUIRED_KEYS)} "
                f"(found: {', '.join(sorted(map(str, arrays))) or 'nothing'})"
            )
        m = _ModelArrays(arrays, src)
        v0, Jreg, tables = _template_and_regressor(m)
        V, J, kind = len(v0), len(Jreg), tables[0]
        sd = _shape_dirs(m, V, kind, n_betas)
        W = _skinning_weights(m, V, J)
        _check_kintree(m, J, tables)
        out = {"v_template": v0, "J_regressor": Jreg, "shapedirs": sd, "weights": W, "tables": tables}
        out.update(_mesh_fields(m, V, J, kind))
        return out

    # ----------------------------------------------------------------- keypoints

    def _vertex_entries(self, coefs: Mapping[int, float]) -> list:
        """Attachments of Σ_i c_i · (skinned vertex i): one entry per (vertex, joint)."""
        out = []
        for v, c in coefs.items():
            w = self.skinning_weights[v] / self.skinning_weights[v].sum()
            keep = w >= MIN_WEIGHT
            w = np.where(keep, w, 0.0)
            w /= w.sum()
            for j in np.flatnonzero(keep):
                out.append((
                    SMPL24_JOINTS[j], float(c * w[j]),
                    self.v_template[v] - self._j_abs0[j],
                    self.shapedirs[v] - self._j_abs_dirs[j],
                ))
        return out

    def _build_attachments(self) -> dict:
        B = self.n_betas
        zero = (np.zeros(3), np.zeros((3, B)))
        table: dict[str, list] = {n: [(n, 1.0, *zero)] for n in _JOINT_KEYPOINTS}
        for n, (a, b) in _MIDPOINTS.items():
            table[n] = [(a, 0.5, *zero), (b, 0.5, *zero)]
        ids = self._vertex_ids
        if not ids:
            return table
        for n, v in ids.items():
            table[n] = self._vertex_entries({v: 1.0})
        for side in ("left", "right"):
            table[f"{side}_foot_index"] = self._vertex_entries(
                {ids[f"{side}_big_toe"]: 0.75, ids[f"{side}_small_toe"]: 0.25})
        head = SMPL24_JOINTS.index("head")
        on_head = np.flatnonzero(np.argmax(self.skinning_weights, axis=1) == head)
        if len(on_head):
            top = int(on_head[np.argmax(self.v_template[on_head, 1])])
            table["head_top"] = self._vertex_entries({top: 1.0})
        approx = set()
        for n, combo in APPROXIMATE_FACE.items():
            if self._lmk is not None:
                faces, bary = self._lmk
                k = SMPLX_STATIC_LANDMARKS[n]
                coefs: dict[int, float] = {}
                for v, b in zip(faces[k], bary[k]):
                    coefs[int(v)] = coefs.get(int(v), 0.0) + float(b)
                table[n] = self._vertex_entries(coefs)
            elif self._approximate_face:
                coefs = {}
                for name, c in combo.items():
                    coefs[ids[name]] = coefs.get(ids[name], 0.0) + c
                table[n] = self._vertex_entries(coefs)
                approx.add(n)
        self.approximate_keypoints = frozenset(approx)
        return table

    def attachments(self) -> dict[str, list[tuple[str, float, np.ndarray, np.ndarray]]]:
        """Canonical keypoint name → [(joint, weight, offset0 (3,), offset_dirs (3×B)), ...]."""
        return self._attachments

    # ----------------------------------------------------------------- shape helpers

    def root_offset(self, betas) -> np.ndarray:
        """J_abs_0(β) (3,): the root (pelvis) joint in the model frame, metres; ∂/∂β is root_dirs."""
        return self.root0 + self.root_dirs @ self.check_betas(betas)

    # ----------------------------------------------------------------- SMPL parameters

    def from_smpl_params(self, global_orient, body_pose, transl, betas) -> tuple[np.ndarray, np.ndarray]:
        """SMPL parameters → (w_T_root (T×4×4), θ (T×69)), in the parameters' own world frame.

        ``global_orient`` (T×3) and ``transl`` (T×3) as smplx uses them, ``body_pose`` (T×69 for
        SMPL, or T×63 for SMPL-H/SMPL-X bodies: the hand joints' θ are then zero), ``betas`` (B,).
        ``w_T_root = [Exp(global_orient) | transl + J_abs_0(β)]`` and θ = body_pose, so our
        posed joints equal smplx's ``output.joints[:, :24]``.
        """
        go = check_array(global_orient, "global_orient", (None, 3))
        T = len(go)
        tr = check_array(transl, "transl", (T, 3))
        bp = np.asarray(body_pose, dtype=np.float64)
        if bp.ndim == 2 and bp.shape == (T, 63):
            bp = np.concatenate([bp, np.zeros((T, 6))], axis=1)
        bp = check_array(bp, "body_pose (T×69, or T×63 for SMPL-H/SMPL-X)", (T, 69))
        w_T_root = np.zeros((T, 4, 4))
        w_T_root[:, :3, :3] = exp_so3(go)
        w_T_root[:, :3, 3] = tr + self.root_offset(betas)
        w_T_root[:, 3, 3] = 1.0
        return w_T_root, bp.copy()

    def to_smpl_params(self, w_T_root, theta, betas) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse of :meth:`from_smpl_params`: (global_orient (T×3), body_pose (T×69), transl (T×3)).

        ``global_orient = Log(w_R_root)`` (|·| ≤ π), ``transl = w_t_root − J_abs_0(β)``,
        ``body_pose = θ``. For SMPL-H/SMPL-X pass ``body_pose[:, :63]``; θ of the 24-joint
        ``left_hand`` / ``right_hand`` (whole-hand rotation) has no SMPL-H/SMPL-X counterpart.
        """
        T_ = check_poses(w_T_root, "root pose w_T_root", (None,))
        th = check_array(theta, "joint rotations theta", (len(T_), 69))
        return log_so3(T_[:, :3, :3]), th.copy(), T_[:, :3, 3] - self.root_offset(betas)
