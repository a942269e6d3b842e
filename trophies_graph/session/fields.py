"""Field checks of the session records: every error names the field path (and the file).

Helpers the records (:mod:`.records`) and the session (:mod:`.session`) validate themselves
with; :class:`~trophies_graph.errors.SessionFieldError` is the error they raise. Pixel grids: the
affine maps between a grid's pixels and the calibrated image (``resize_affine``, ``apply_affine``).
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np

from trophies_graph.errors import SessionFieldError

ROT_TOL = 1e-5  # max |RᵀR − I| accepted for a rotation block
UNIT_TOL = 1e-6  # max |‖g‖ − 1| accepted for a gravity direction


@contextlib.contextmanager
def within(prefix: str):
    """Prefix the field path of any :class:`SessionFieldError` raised inside."""
    try:
        yield
    except SessionFieldError as exc:
        raise exc.within(prefix) from None


def shape_str(shape) -> str:
    return "×".join("N" if s is None else str(s) for s in shape) or "scalar"


def first_index(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def is_frozen(x) -> bool:
    """True if ``x`` is an ndarray nobody can write to (itself and every base read-only), so
    a record may hold it without a defensive copy (arrays of other records, loaded arrays)."""
    while isinstance(x, np.ndarray):
        if x.flags.writeable:
            return False
        if x.base is None:
            return True
        x = x.base
    return False


def float_array(x, fld: str, shape, *, nan_ok: bool = False, dims: str = "") -> np.ndarray:
    """A read-only float64 array of ``x`` with the given shape (None = any size), copied unless
    ``x`` already is a frozen C-contiguous float64 array. inf is never accepted; NaN only with
    ``nan_ok`` (it then means "missing")."""
    if is_frozen(x) and x.dtype == np.float64 and x.flags.c_contiguous:
        check_shape(x, fld, shape, dims)
        bad = np.isinf(x) if nan_ok else ~np.isfinite(x)
        if not bad.any():
            return x
    try:
        a = np.array(x, dtype=np.float64, order="C")
    except (TypeError, ValueError) as exc:
        raise SessionFieldError(fld, f"cannot be read as a float64 array ({exc})") from None
    check_shape(a, fld, shape, dims)
    bad = np.isinf(a) if nan_ok else ~np.isfinite(a)
    if bad.any():
        what = "inf" if nan_ok else "NaN or inf"
        raise SessionFieldError(fld, f"contains {what} (first at index {first_index(bad)}); "
                                     + ("missing values must be NaN" if nan_ok else "NaN is not allowed here"))
    return readonly(a)


def check_shape(a: np.ndarray, fld: str, shape, dims: str = "") -> None:
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        names = f"{dims} = " if dims else ""
        raise SessionFieldError(fld, f"expected shape {names}{shape_str(shape)}, got {shape_str(a.shape)}")


def frame_indices(x, fld: str) -> np.ndarray:
    """Strictly increasing, non-negative frame indices (N,) int64, read-only."""
    a = np.array(x)
    if a.ndim != 1 or a.dtype.kind not in "iu":
        raise SessionFieldError(fld, f"expected a 1-D integer array of frame indices, got "
                                     f"{a.dtype.name} of shape {shape_str(a.shape)}")
    if len(a) == 0:
        raise SessionFieldError(fld, "no frames")
    a = a.astype(np.int64)
    if a[0] < 0 or (np.diff(a) <= 0).any():
        raise SessionFieldError(fld, "frame indices must be non-negative and strictly increasing")
    return readonly(a)


def check_frames_in_range(frames: np.ndarray, T: int, fld: str) -> None:
    if frames[-1] >= T:
        raise SessionFieldError(fld, f"frame index {int(frames[-1])} out of range (session has {T} frames)")


def check_rigid(a: np.ndarray, fld: str, present: np.ndarray | None = None) -> None:
    """``a`` (..., 4, 4) must be rigid transforms (rotation block, bottom row 0 0 0 1)."""
    R = a[..., :3, :3]
    with np.errstate(invalid="ignore"):
        orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
        det = np.linalg.det(R) if R.size else np.zeros(R.shape[:-2])
        bottom = np.abs(a[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
        bad = (orth > ROT_TOL) | (det <= 0) | (bottom > 1e-9)
    if present is not None:
        bad &= present
    if bad.any():
        idx = first_index(bad)
        raise SessionFieldError(
            fld, f"not a rigid transform at index {idx} (max |RᵀR − I| = {orth[idx]:.2e}, "
                 f"det R = {det[idx]:.6g}, bottom row {a[idx][3].tolist()})")


def positive(x, fld: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise SessionFieldError(fld, f"expected a positive number, got {x!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise SessionFieldError(fld, f"expected a positive finite number, got {v}")
    return v


def check_name_field(x, fld: str) -> str:
    if not isinstance(x, str) or not x:
        raise SessionFieldError(fld, f"expected a non-empty string, got {x!r}")
    return x


def flag(x, fld: str) -> bool:
    if not isinstance(x, (bool, np.bool_)):
        raise SessionFieldError(fld, f"expected True or False, got {x!r}")
    return bool(x)


def set_field(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def equal(a, b) -> bool:
    """Structural equality: arrays by dtype, shape and values (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(equal, a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    return a == b


class Record:
    """Mixin: structural ``==`` over dataclass fields, arrays compared elementwise."""

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        return equal(self, other)

    __hash__ = None


def resize_affine(scale: float, offset=(0.0, 0.0)) -> np.ndarray:
    """(2, 3) affine from a grid's pixels to image pixels for a grid sampled every ``scale``
    image pixels (``scale`` > 1: reduced resolution), starting at image pixel ``offset`` + the
    half-pixel shift that keeps pixel centres aligned: ``x_img = scale·u + (scale − 1)/2 + ox``."""
    s = positive(scale, "scale")
    c = 0.5 * (s - 1.0)
    return np.array([[s, 0.0, c + float(offset[0])], [0.0, s, c + float(offset[1])]])


def apply_affine(A, uv) -> np.ndarray:
    """Map pixels ``uv`` (..., 2) with a (2, 3) affine ``A``: ``A[:, :2] @ uv + A[:, 2]``."""
    A = np.asarray(A, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    return uv @ A[:, :2].T + A[:, 2]


def check_affine(x, fld: str) -> np.ndarray:
    A = float_array(x, fld, (2, 3), dims="2×3")
    if abs(np.linalg.det(A[:, :2])) < 1e-12:
        raise SessionFieldError(fld, "affine is singular (its 2×2 block has zero determinant)")
    return A


__all__ = ["ROT_TOL", "Record", "UNIT_TOL", "apply_affine", "check_affine", "check_frames_in_range", "check_name_field",
           "check_rigid", "check_shape", "equal", "first_index", "flag", "float_array", "frame_indices", "is_frozen",
           "positive", "readonly", "resize_affine", "set_field", "shape_str", "within"]
