"""Plumbing shared by the front-end adapters: inputs as numpy, errors, rotations, files.

- :class:`FrontendError`: an :class:`~trophies_graph.errors.InputError` whose message names the
  front-end, the field and the fix: ``"hmr2: pred_smpl_params.body_pose: ...; fix: ..."``.
- :func:`as_float` / :func:`as_int`: a torch tensor (any device), numpy array or nested list as a
  numpy array of the checked shape. Tensors move to the CPU and to float64 in one ``Tensor.to``
  call (a no-op for a CPU float64 tensor, whose numpy array then shares its memory); numpy
  float64 arrays are not copied.
- :func:`rotation_matrices`: rotation matrices (..., 3, 3) or axis-angle (..., 3) → exact
  rotations (..., 3, 3); matrices further than ``ROT_TOL`` from a rotation are an error,
  closer ones are projected onto SO(3) (float32 network outputs are off by ~1e-7).
- :func:`load_file`: the files the projects write (``.npz``, ``.npy``, ``.pt``/``.pth``,
  ``.json``, ``.txt``), read without executing code unless ``allow_pickle`` says so.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.geometry import exp_so3

#: max |RᵀR − I| of an accepted rotation matrix (float32 network outputs are ≈ 1e-7 off).
ROT_TOL = 1e-4


class FrontendError(InputError):
    """Bad front-end output: ``frontend`` (e.g. "hmr2"), ``field`` (e.g. "pred_cam"), ``detail``
    (what is wrong) and ``fix`` (what to pass instead), all in the message."""

    def __init__(self, frontend: str, field: str, detail: str, fix: str):
        self.frontend, self.field, self.detail, self.fix = frontend, field, detail, fix
        super().__init__(f"{frontend}: {field}: {detail}; fix: {fix}")


def _shape_str(shape) -> str:
    return "×".join("N" if s is None else str(s) for s in shape) or "scalar"


def is_tensor(x) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "detach") and hasattr(x, "dtype")


def _tensor_to_numpy(x, kind: str, frontend: str, field: str, fix: str, ints_ok: bool = False) -> np.ndarray:
    import torch

    x = x.detach()
    if kind == "float":
        if x.is_complex() or x.dtype == torch.bool or not (x.is_floating_point() or ints_ok):
            raise FrontendError(frontend, field, f"expected a floating-point tensor, got {x.dtype}",
                                fix or "pass the network's float output unchanged")
        return x.to(device="cpu", dtype=torch.float64).numpy()
    if x.is_floating_point() or x.is_complex():
        raise FrontendError(frontend, field, f"expected an integer or bool tensor, got {x.dtype}",
                            fix or "pass integer ids / labels")
    return x.to(device="cpu").numpy()


def as_array(x, frontend: str, field: str, kind: str = "float", fix: str = "", ints_ok: bool = False) -> np.ndarray:
    """``x`` as a numpy array: float64 for ``kind="float"`` (floating inputs only, integer arrays
    too with ``ints_ok``: pixel sizes, boxes), the input's integer / bool dtype for ``kind="int"``.
    Python lists (JSON) may hold ints either way."""
    if x is None:
        raise FrontendError(frontend, field, "missing", fix or f"pass {field}")
    if is_tensor(x):
        return _tensor_to_numpy(x, kind, frontend, field, fix, ints_ok)
    if isinstance(x, (list, tuple)) and x and is_tensor(x[0]):
        return np.stack([_tensor_to_numpy(e, kind, frontend, f"{field}[{i}]", fix, ints_ok) for i, e in enumerate(x)])
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise FrontendError(frontend, field, f"cannot be read as an array ({exc})",
                            fix or "pass a numpy array or torch tensor") from None
    if kind == "float":
        if a.dtype.kind not in "fiu" or a.dtype.kind in "b":
            raise FrontendError(frontend, field, f"expected floating-point values, got dtype {a.dtype}",
                                fix or "pass the network's float output unchanged")
        if a.dtype.kind in "iu" and a.size and not ints_ok and not isinstance(x, (list, tuple, int, float)):
            raise FrontendError(frontend, field, f"expected floating-point values, got integer dtype {a.dtype}",
                                fix or "pass the network's float output unchanged (not rounded)")
        return a.astype(np.float64, copy=False)
    if a.dtype.kind not in "iub":
        raise FrontendError(frontend, field, f"expected integers, got dtype {a.dtype}", fix or "pass integer ids")
    return a


def check_shape(a: np.ndarray, frontend: str, field: str, shape, fix: str = "", dims: str = "") -> np.ndarray:
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = f"{dims} = {_shape_str(shape)}" if dims else _shape_str(shape)
        raise FrontendError(frontend, field, f"expected shape {want}, got {_shape_str(a.shape)}",
                            fix or f"pass {field} with shape {want}")
    return a


def as_float(x, frontend: str, field: str, shape=None, *, fix: str = "", dims: str = "",
             finite: bool = False, ints_ok: bool = False) -> np.ndarray:
    """Float64 array of ``x`` with ``shape`` (None entries = any size); ``finite`` rejects NaN/inf;
    ``ints_ok`` accepts integer arrays (sizes, boxes, timestamps)."""
    a = as_array(x, frontend, field, "float", fix, ints_ok)
    if shape is not None:
        check_shape(a, frontend, field, shape, fix, dims)
    if finite and not np.isfinite(a).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise FrontendError(frontend, field, f"contains NaN or inf (first at index {idx})",
                            fix or "drop the invalid entries before import")
    return a


def as_int(x, frontend: str, field: str, shape=None, *, fix: str = "", dims: str = "") -> np.ndarray:
    a = as_array(x, frontend, field, "int", fix)
    if shape is not None:
        check_shape(a, frontend, field, shape, fix, dims)
    return a.astype(np.int64, copy=False)


def as_size(x, frontend: str, field: str) -> tuple[int, int]:
    """An image size (width, height) in pixels."""
    a = np.asarray(as_float(x, frontend, field, (2,), fix="pass (width, height) in pixels", finite=True, ints_ok=True))
    if (a <= 0).any() or (a != np.round(a)).any():
        raise FrontendError(frontend, field, f"expected positive integer (width, height), got {a.tolist()}",
                            "pass the image size in pixels as (width, height)")
    return int(a[0]), int(a[1])


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (polar factor) of each (..., 3, 3) matrix (det > 0 assumed)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def rotation_matrices(x, frontend: str, field: str, n_rot: int | None = None, fmt: str = "auto",
                      lead: tuple = (None,)) -> np.ndarray:
    """Rotations (*lead, n_rot, 3, 3) from matrices (*lead, n_rot, 3, 3) or axis-angle
    (*lead, n_rot, 3) or (*lead, 3·n_rot); ``n_rot`` None drops that axis (one rotation per
    entry of ``lead``). ``fmt``: "auto" (by shape), "matrix" or "axis_angle"."""
    a = as_float(x, frontend, field, finite=True,
                 fix="pass rotation matrices (..., 3, 3) or axis-angle vectors (..., 3)")
    nl = len(lead)
    rot_dims = () if n_rot is None else (n_rot,)
    if fmt not in ("auto", "matrix", "axis_angle"):
        raise FrontendError(frontend, "rotation_format", f"unknown format {fmt!r}", "use 'auto', 'matrix' or 'axis_angle'")
    is_mat = a.ndim >= 2 and a.shape[-2:] == (3, 3) and a.ndim == nl + len(rot_dims) + 2
    if fmt == "matrix" or (fmt == "auto" and is_mat):
        check_shape(a, frontend, field, (*lead, *rot_dims, 3, 3),
                    "pass rotation matrices with shape " + _shape_str((*lead, *rot_dims, 3, 3)))
        R = a
        with np.errstate(invalid="ignore"):
            err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2)) if R.size else np.zeros(R.shape[:-2])
            det = np.linalg.det(R) if R.size else np.zeros(R.shape[:-2])
        bad = (err > ROT_TOL) | (det <= 0)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise FrontendError(
                frontend, field, f"not a rotation matrix at index {idx} (|RᵀR − I| = {err[idx]:.2e}, det = "
                                 f"{det[idx]:.4g}; tolerance {ROT_TOL:g})",
                "pass the network's rotation matrices unchanged (not 6D, not transposed, not scaled), "
                "or axis-angle vectors with rotation_format='axis_angle'")
        return orthonormalize(R)
    # axis-angle
    if n_rot is not None and a.ndim == nl + 1 and a.shape[-1] == 3 * n_rot:
        a = a.reshape(*a.shape[:-1], n_rot, 3)
    check_shape(a, frontend, field, (*lead, *rot_dims, 3),
                f"pass axis-angle vectors {_shape_str((*lead, *rot_dims, 3))} (or {_shape_str((*lead, 3 * (n_rot or 1)))}), "
                f"or rotation matrices {_shape_str((*lead, *rot_dims, 3, 3))}")
    return exp_so3(a) if a.size else np.zeros(a.shape[:-1] + (3, 3))


def pick(d: Mapping, keys: Sequence[str], frontend: str, what: str, required: bool = True):
    """The first of ``keys`` present in ``d`` (a dict of outputs); error listing what is there."""
    for k in keys:
        if k in d and d[k] is not None:
            return d[k]
    if required:
        raise FrontendError(frontend, what, f"none of {list(keys)} in the output (keys: {sorted(map(str, d))})",
                            f"pass the output dict that holds {keys[0]!r}")
    return None


def per_camera(value, cameras: Sequence[str], frontend: str, field: str):
    """``value`` for each camera: a dict camera → value (every camera present), else the same value."""
    if isinstance(value, Mapping) and set(value) & set(cameras):
        missing = [c for c in cameras if c not in value]
        if missing:
            raise FrontendError(frontend, field, f"no entry for cameras {missing}", f"give {field} for every camera")
        return [value[c] for c in cameras]
    return [value] * len(cameras)


# ====================================================================== files
def load_file(path, frontend: str, allow_pickle: bool = False):
    """Read a front-end output file: ``.npz`` (dict of arrays), ``.npy`` (array; a pickled dict
    such as TRAM's ``hps_track_*.npy`` only with ``allow_pickle``), ``.pt``/``.pth`` (torch
    ``weights_only`` load: tensors, dicts, lists), ``.json``, ``.txt``/``.csv`` (numbers)."""
    p = Path(path)
    if not p.is_file():
        raise FrontendError(frontend, str(p), "no such file", "check the path")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(p, allow_pickle=allow_pickle) as z:
                return {k: z[k] for k in z.files}
        if suffix == ".npy":
            try:
                a = np.load(p, allow_pickle=allow_pickle)
            except ValueError as exc:
                if "allow_pickle" in str(exc):
                    raise FrontendError(frontend, str(p), "holds pickled Python objects (e.g. a dict saved with np.save)",
                                        "pass allow_pickle=True if you trust the file, or re-save it as .npz") from None
                raise
            if a.dtype == object and a.shape == ():
                return a.item()
            return a
        if suffix in (".pt", ".pth"):
            import torch

            try:
                return torch.load(p, map_location="cpu", weights_only=not allow_pickle)
            except Exception as exc:  # torch raises UnpicklingError and friends
                raise FrontendError(frontend, str(p), f"cannot be read by torch.load(weights_only=True) ({type(exc).__name__}: "
                                    f"{str(exc).splitlines()[0][:200]})",
                                    "save plain tensors / dicts of tensors, or pass allow_pickle=True if you trust "
                                    "the file") from None
        if suffix == ".json":
            return json.loads(p.read_text())
        if suffix in (".txt", ".csv"):
            lines = [ln for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
            rows = [ln.replace(",", " ").split() for ln in lines]
            try:
                return np.array([[float(v) for v in r] for r in rows], dtype=np.float64).reshape(len(rows), -1)
            except ValueError:
                raise FrontendError(frontend, str(p), "not a table of numbers (one row per line)",
                                    "pass a whitespace- or comma-separated numeric text file") from None
    except FrontendError:
        raise
    except (OSError, ValueError, json.JSONDecodeError) as exc:
        raise FrontendError(frontend, str(p), f"unreadable ({type(exc).__name__}: {exc})", "check the file") from None
    raise FrontendError(frontend, str(p), f"unsupported file type {suffix!r}",
                        "pass .npz, .npy, .pt/.pth, .json or .txt")


def maybe_load(x, frontend: str, allow_pickle: bool = False):
    """``x`` loaded with :func:`load_file` if it is a path, else ``x``."""
    if isinstance(x, (str, Path)):
        return load_file(x, frontend, allow_pickle)
    return x
