"""Session: the validated record of one recording's measurements, in memory and on disk.

A :class:`Session` holds what front-ends measured, independent of how it was produced: cameras
(intrinsics, optional initial poses from one or more sources, optional IMU gravity, who wears a
head-mounted camera), 2D keypoints per (camera, frame, person) in one named layout, and optional
person masks, depth maps / pointmaps, per-view body estimates, contact probabilities, timestamps
and a free-form ``info`` dict. Every record validates itself on construction, so an invalid
session cannot exist; records are frozen and their arrays read-only (change a field with
``dataclasses.replace``, which validates again).

Index letters: i camera (C), t frame (T), h person (H), k keypoint (K). Units: metres, seconds,
radians, pixels; geometry is float64. Missing measurements are NaN, never a magic number.

Frames: cameras are OpenCV (x right, y down, z forward); ``w_T_c`` maps camera → world (or, for
an up-to-scale source, camera → that source's own frame). Body roots use the canonical root
frame of :mod:`trophies_graph.body.model`.

On disk a session is a folder::

    manifest.json   format, version, layout, people, cameras (intrinsics, pose sources, ...),
                    optional records, every array with its shape and dtype, info
    keypoints.npz   uv, conf, times
    cameras.npz     cameras/<i>/poses/<j>/w_T_c, .../frames, cameras/<i>/gravity
    body_init.npz   body_init/<field>
    contact.npz     contact
    masks.npz       masks/<m>/frames, labels, to_image      (zip-deflated)
    depth.npz       depth/<d>/frames, values, conf, to_image

An array key mirrors its field path (``cameras/1/poses/0/w_T_c`` is
``session.cameras[1].poses[0].w_T_c``), and every error names the field and the file.
:meth:`Session.save` writes into a temp folder beside the target, fsyncs, then swaps it in with a
rename, so an interrupted write leaves the previous session intact.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import os
import re
import shutil
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from trophies_graph.body.layouts import JOINTS_LAYOUT, LAYOUTS
from trophies_graph.camera import Intrinsics
from trophies_graph.errors import InputError
from trophies_graph.storage import load_npz, save_npz

FORMAT = "trophies_graph.session"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
THETA_DIM = 69  # 3 · 23 local joint rotations of the SMPL-24 skeleton (docs/ARCHITECTURE.md)
DEPTH_KINDS = ("depth", "pointmap")

_ROT_TOL = 1e-5  # max |RᵀR − I| accepted for a rotation block
_UNIT_TOL = 1e-6  # max |‖g‖ − 1| accepted for a gravity direction

# Which file holds the arrays of each top-level group (first segment of an array key).
_FILE_OF_GROUP = {
    "uv": "keypoints.npz", "conf": "keypoints.npz", "times": "keypoints.npz",
    "cameras": "cameras.npz", "body_init": "body_init.npz", "contact": "contact.npz",
    "masks": "masks.npz", "depth": "depth.npz",
}
_COMPRESSED = {"masks.npz"}


# ====================================================================== errors and checks
class SessionFieldError(InputError):
    """A session field is invalid. ``field`` is its path (``cameras[1].poses[0].w_T_c``),
    ``file`` the file it was read from (None in memory); the message names both."""

    def __init__(self, field: str, detail: str, file: str | os.PathLike | None = None):
        self.field, self.detail, self.file = field, detail, None if file is None else str(file)
        where = f"{self.file}: {field}" if file is not None else f"session {field}"
        super().__init__(f"{where}: {detail}")

    def within(self, prefix: str) -> "SessionFieldError":
        return SessionFieldError(f"{prefix}.{self.field}" if prefix else self.field, self.detail, self.file)


@contextlib.contextmanager
def _within(prefix: str):
    """Prefix the field path of any :class:`SessionFieldError` raised inside."""
    try:
        yield
    except SessionFieldError as exc:
        raise exc.within(prefix) from None


def _shape_str(shape) -> str:
    return "×".join("N" if s is None else str(s) for s in shape) or "scalar"


def _first(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _frozen(x) -> bool:
    """True if ``x`` is an ndarray nobody can write to (itself and every base read-only), so
    a record may hold it without a defensive copy (arrays of other records, loaded arrays)."""
    while isinstance(x, np.ndarray):
        if x.flags.writeable:
            return False
        if x.base is None:
            return True
        x = x.base
    return False


def _float_array(x, fld: str, shape, *, nan_ok: bool = False, dims: str = "") -> np.ndarray:
    """A read-only float64 array of ``x`` with the given shape (None = any size), copied unless
    ``x`` already is a frozen C-contiguous float64 array. inf is never accepted; NaN only with
    ``nan_ok`` (it then means "missing")."""
    if _frozen(x) and x.dtype == np.float64 and x.flags.c_contiguous:
        _check_shape(x, fld, shape, dims)
        bad = np.isinf(x) if nan_ok else ~np.isfinite(x)
        if not bad.any():
            return x
    try:
        a = np.array(x, dtype=np.float64, order="C")
    except (TypeError, ValueError) as exc:
        raise SessionFieldError(fld, f"cannot be read as a float64 array ({exc})") from None
    _check_shape(a, fld, shape, dims)
    bad = np.isinf(a) if nan_ok else ~np.isfinite(a)
    if bad.any():
        what = "inf" if nan_ok else "NaN or inf"
        raise SessionFieldError(fld, f"contains {what} (first at index {_first(bad)}); "
                                     + ("missing values must be NaN" if nan_ok else "NaN is not allowed here"))
    return _readonly(a)


def _check_shape(a: np.ndarray, fld: str, shape, dims: str = "") -> None:
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        names = f"{dims} = " if dims else ""
        raise SessionFieldError(fld, f"expected shape {names}{_shape_str(shape)}, got {_shape_str(a.shape)}")


def _frame_indices(x, fld: str) -> np.ndarray:
    """Strictly increasing, non-negative frame indices (N,) int64, read-only."""
    a = np.array(x)
    if a.ndim != 1 or a.dtype.kind not in "iu":
        raise SessionFieldError(fld, f"expected a 1-D integer array of frame indices, got "
                                     f"{a.dtype.name} of shape {_shape_str(a.shape)}")
    if len(a) == 0:
        raise SessionFieldError(fld, "no frames")
    a = a.astype(np.int64)
    if a[0] < 0 or (np.diff(a) <= 0).any():
        raise SessionFieldError(fld, "frame indices must be non-negative and strictly increasing")
    return _readonly(a)


def _check_frames_in_range(frames: np.ndarray, T: int, fld: str) -> None:
    if frames[-1] >= T:
        raise SessionFieldError(fld, f"frame index {int(frames[-1])} out of range (session has {T} frames)")


def _check_rigid(a: np.ndarray, fld: str, present: np.ndarray | None = None) -> None:
    """``a`` (..., 4, 4) must be rigid transforms (rotation block, bottom row 0 0 0 1)."""
    R = a[..., :3, :3]
    with np.errstate(invalid="ignore"):
        orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
        det = np.linalg.det(R) if R.size else np.zeros(R.shape[:-2])
        bottom = np.abs(a[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
        bad = (orth > _ROT_TOL) | (det <= 0) | (bottom > 1e-9)
    if present is not None:
        bad &= present
    if bad.any():
        idx = _first(bad)
        raise SessionFieldError(
            fld, f"not a rigid transform at index {idx} (max |RᵀR − I| = {orth[idx]:.2e}, "
                 f"det R = {det[idx]:.6g}, bottom row {a[idx][3].tolist()})")


def _positive(x, fld: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise SessionFieldError(fld, f"expected a positive number, got {x!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise SessionFieldError(fld, f"expected a positive finite number, got {v}")
    return v


def _name(x, fld: str) -> str:
    if not isinstance(x, str) or not x:
        raise SessionFieldError(fld, f"expected a non-empty string, got {x!r}")
    return x


def _flag(x, fld: str) -> bool:
    if not isinstance(x, (bool, np.bool_)):
        raise SessionFieldError(fld, f"expected True or False, got {x!r}")
    return bool(x)


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _equal(a, b) -> bool:
    """Structural equality: arrays by dtype, shape and values (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            _equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_equal, a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return a == b


class _Record:
    """Mixin: structural ``==`` over dataclass fields, arrays compared elementwise."""

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        return _equal(self, other)

    __hash__ = None


# ====================================================================== pixel grids
def resize_affine(scale: float, offset=(0.0, 0.0)) -> np.ndarray:
    """(2, 3) affine from a grid's pixels to image pixels for a grid sampled every ``scale``
    image pixels (``scale`` > 1: reduced resolution), starting at image pixel ``offset`` + the
    half-pixel shift that keeps pixel centres aligned: ``x_img = scale·u + (scale − 1)/2 + ox``."""
    s = _positive(scale, "scale")
    c = 0.5 * (s - 1.0)
    return np.array([[s, 0.0, c + float(offset[0])], [0.0, s, c + float(offset[1])]])


def apply_affine(A, uv) -> np.ndarray:
    """Map pixels ``uv`` (..., 2) with a (2, 3) affine ``A``: ``A[:, :2] @ uv + A[:, 2]``."""
    A = np.asarray(A, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    return uv @ A[:, :2].T + A[:, 2]


def _check_affine(x, fld: str) -> np.ndarray:
    A = _float_array(x, fld, (2, 3), dims="2×3")
    if abs(np.linalg.det(A[:, :2])) < 1e-12:
        raise SessionFieldError(fld, "affine is singular (its 2×2 block has zero determinant)")
    return A


# ====================================================================== records
@dataclass(frozen=True, eq=False)
class CameraPoses(_Record):
    """Initial poses of one camera from one source.

    - ``source``: who produced them ("rig", "dust3r", "slam", ...); unique per camera.
    - ``w_T_c``: camera → ``frame`` transform, (4, 4) for a static camera, (N, 4, 4) for a moving
      one (N = T, or N = len(frames)). Metres unless ``up_to_scale``. No NaN.
    - ``sigma_rot`` (rad), ``sigma_trans`` (m, or the source's unit if ``up_to_scale``): stated
      one-sigma errors of each pose.
    - ``up_to_scale``: the source's scale is unknown (DUSt3R, monocular SLAM).
    - ``frame``: id of the coordinate frame the poses are in; records sharing a frame id (over all
      cameras) share one unknown alignment to the world, e.g. "dust3r" for a multi-view
      reconstruction, "slam/<camera>" for a per-camera trajectory. Defaults to ``source``.
    - ``frames``: for a moving camera, the frame indices (N,) the poses belong to when they do not
      cover every frame (keyframes, lost tracking); None means every frame.
    """

    source: str
    w_T_c: np.ndarray
    sigma_rot: float
    sigma_trans: float
    up_to_scale: bool = False
    frame: str = ""
    frames: np.ndarray | None = None

    def __post_init__(self):
        _name(self.source, "source")
        _set(self, "frame", _name(self.frame or self.source, "frame"))
        _set(self, "sigma_rot", _positive(self.sigma_rot, "sigma_rot"))
        _set(self, "sigma_trans", _positive(self.sigma_trans, "sigma_trans"))
        _set(self, "up_to_scale", _flag(self.up_to_scale, "up_to_scale"))
        ndim = np.ndim(self.w_T_c)
        if ndim not in (2, 3):
            raise SessionFieldError("w_T_c", f"expected shape 4×4 (static) or N×4×4 (moving), "
                                             f"got {_shape_str(np.shape(self.w_T_c))}")
        w_T_c = _float_array(self.w_T_c, "w_T_c", (4, 4) if ndim == 2 else (None, 4, 4))
        _check_rigid(w_T_c, "w_T_c")
        _set(self, "w_T_c", w_T_c)
        if self.frames is not None:
            frames = _frame_indices(self.frames, "frames")
            if w_T_c.ndim != 3 or len(w_T_c) != len(frames):
                raise SessionFieldError("w_T_c", f"expected shape {len(frames)}×4×4 (one pose per entry of "
                                                 f"frames), got {_shape_str(w_T_c.shape)}")
            _set(self, "frames", frames)

    @property
    def per_frame(self) -> bool:
        """True for per-frame poses (a moving camera's trajectory)."""
        return self.w_T_c.ndim == 3


@dataclass(frozen=True, eq=False)
class CameraInfo(_Record):
    """One camera: name, intrinsics (image size and distortion), static or moving, initial poses.

    - ``poses``: initial poses, one :class:`CameraPoses` per source (may be empty). Static cameras
      take (4, 4) poses, moving cameras per-frame (T, 4, 4) or (N, 4, 4) with ``frames``.
    - ``gravity``: IMU gravity direction in the camera frame (unit vector pointing down, i.e.
      ``c_R_w · (0, 0, −1)`` for an exact world): (3,) constant or (T, 3) per frame, a row of NaN
      for a frame without a reading; ``gravity_sigma`` its one-sigma angular error (rad).
    - ``worn_by``: id of the person wearing this (moving, head-mounted) camera, or None.
    """

    name: str
    intrinsics: Intrinsics
    static: bool = True
    poses: tuple[CameraPoses, ...] = ()
    gravity: np.ndarray | None = None
    gravity_sigma: float | None = None
    worn_by: str | None = None

    def __post_init__(self):
        _name(self.name, "name")
        if not isinstance(self.intrinsics, Intrinsics):
            raise SessionFieldError("intrinsics", f"expected a trophies_graph.camera.Intrinsics, got "
                                                  f"{type(self.intrinsics).__name__}")
        _set(self, "static", _flag(self.static, "static"))
        if isinstance(self.poses, CameraPoses):
            raise SessionFieldError("poses", "expected a sequence of CameraPoses (wrap the single record in a tuple)")
        poses = tuple(self.poses)
        sources = set()
        for j, p in enumerate(poses):
            fld = f"poses[{j}]"
            if not isinstance(p, CameraPoses):
                raise SessionFieldError(fld, f"expected CameraPoses, got {type(p).__name__}")
            if p.source in sources:
                raise SessionFieldError(f"{fld}.source", f"source {p.source!r} appears twice for this camera")
            sources.add(p.source)
            if self.static and p.per_frame:
                raise SessionFieldError(f"{fld}.w_T_c", f"a static camera takes one 4×4 pose, got "
                                                        f"{_shape_str(p.w_T_c.shape)} (set static=False for a moving camera)")
            if not self.static and not p.per_frame:
                raise SessionFieldError(f"{fld}.w_T_c", "a moving camera takes per-frame poses N×4×4, got 4×4")
        _set(self, "poses", poses)
        if self.gravity is None:
            if self.gravity_sigma is not None:
                raise SessionFieldError("gravity_sigma", "given without a gravity measurement")
        else:
            ndim = np.ndim(self.gravity)
            g = _float_array(self.gravity, "gravity", (3,) if ndim == 1 else (None, 3), nan_ok=ndim == 2,
                             dims="3 (constant) or T×3 (per frame)")
            rows = g.reshape(-1, 3)
            missing = np.isnan(rows)
            if (missing.any(axis=1) != missing.all(axis=1)).any():
                raise SessionFieldError("gravity", f"partly NaN row {_first(missing.any(1) != missing.all(1))[0]}; "
                                                   "a missing reading is a whole row of NaN")
            with np.errstate(invalid="ignore"):
                off = np.abs(np.linalg.norm(rows, axis=1) - 1.0) > _UNIT_TOL
            off &= ~missing.any(axis=1)
            if off.any():
                r = _first(off)[0]
                raise SessionFieldError("gravity", f"not a unit vector (row {r} has norm "
                                                   f"{np.linalg.norm(rows[r]):.9g}); normalise it")
            _set(self, "gravity", g)
            _set(self, "gravity_sigma", _positive(self.gravity_sigma, "gravity_sigma"))
        if self.worn_by is not None:
            _name(self.worn_by, "worn_by")
            if self.static:
                raise SessionFieldError("worn_by", "a worn (head-mounted) camera must have static=False")

    def pose(self, source: str | None = None) -> CameraPoses:
        """The initial poses from ``source`` (the first record when None)."""
        for p in self.poses:
            if source is None or p.source == source:
                return p
        raise InputError(f"camera {self.name!r} has no initial poses from {source!r}; "
                         f"sources: {[p.source for p in self.poses]}")

    def has_pose(self, source: str) -> bool:
        return any(p.source == source for p in self.poses)

    @property
    def w_T_c(self) -> np.ndarray | None:
        """Poses of the first source, or None without any."""
        return self.poses[0].w_T_c if self.poses else None

    @property
    def pose_source(self) -> str | None:
        return self.poses[0].source if self.poses else None

    @property
    def pose_sources(self) -> tuple[str, ...]:
        return tuple(p.source for p in self.poses)


@dataclass(frozen=True, eq=False, repr=False)
class PersonMasks(_Record):
    """Person masks of one camera as label images at (possibly) reduced resolution.

    - ``frames`` (N,): frame indices with a mask.
    - ``labels`` (N, h, w) uint8: 0 = background, ``h + 1`` = ``session.people[h]``.
    - ``to_image`` (2, 3): affine from label-image pixels to original image pixels
      (see :func:`resize_affine`).
    """

    camera: str
    frames: np.ndarray
    labels: np.ndarray
    to_image: np.ndarray

    def __post_init__(self):
        _name(self.camera, "camera")
        frames = _frame_indices(self.frames, "frames")
        lab = np.array(self.labels)
        if lab.dtype.kind not in "iub":
            raise SessionFieldError("labels", f"expected integer labels (uint8), got {lab.dtype.name}")
        _check_shape(lab, "labels", (len(frames), None, None), "N×h×w")
        if lab.size and (lab.min() < 0 or lab.max() > 255):
            raise SessionFieldError("labels", f"labels must lie in 0..255, got {lab.min()}..{lab.max()}")
        _set(self, "frames", frames)
        _set(self, "labels", _readonly(lab.astype(np.uint8)))
        _set(self, "to_image", _check_affine(self.to_image, "to_image"))

    def __repr__(self):
        return f"PersonMasks(camera={self.camera!r}, frames={len(self.frames)}, grid={self.labels.shape[1:]})"


@dataclass(frozen=True, eq=False, repr=False)
class DepthSource(_Record):
    """Depth maps or pointmaps of one camera from one source, per frame or keyframe.

    - ``kind``: "depth" (``values`` (N, h, w), metres along the camera z axis) or "pointmap"
      (``values`` (N, h, w, 3), points in the camera frame, metres). NaN = no value; valid depths
      and pointmap z are > 0.
    - ``conf`` (N, h, w) ≥ 0 in the source's own scale (DUSt3R's exceed 1), 0 where invalid.
    - ``to_image`` (2, 3): affine from depth-map pixels to original image pixels (undoes the
      front-end's resize and crop, as HSfM's ``affine_matrix``).
    - ``scale_known``: False when every view (camera, frame) carries its own unknown scale.
    - ``rel_error``: stated relative error of the depth (fraction, after the view's scale).
    """

    source: str
    camera: str
    kind: str
    frames: np.ndarray
    values: np.ndarray
    conf: np.ndarray
    to_image: np.ndarray
    scale_known: bool
    rel_error: float

    def __post_init__(self):
        _name(self.source, "source")
        _name(self.camera, "camera")
        if self.kind not in DEPTH_KINDS:
            raise SessionFieldError("kind", f"expected one of {DEPTH_KINDS}, got {self.kind!r}")
        frames = _frame_indices(self.frames, "frames")
        N = len(frames)
        if self.kind == "depth":
            values = _float_array(self.values, "values", (N, None, None), nan_ok=True, dims="N×h×w")
            missing, z = np.isnan(values), values
        else:
            values = _float_array(self.values, "values", (N, None, None, 3), nan_ok=True, dims="N×h×w×3")
            nan = np.isnan(values)
            missing = nan.any(axis=-1)
            if (missing != nan.all(axis=-1)).any():
                raise SessionFieldError("values", f"point partly NaN at index {_first(missing != nan.all(-1))}; "
                                                  "an invalid point is NaN in x, y and z")
            z = values[..., 2]
        with np.errstate(invalid="ignore"):
            behind = ~missing & ~(z > 0)
        if behind.any():
            raise SessionFieldError("values", f"non-positive depth at index {_first(behind)}; "
                                              "mark invalid pixels with NaN")
        conf = _float_array(self.conf, "conf", values.shape[:3], dims="N×h×w")
        if (conf < 0).any():
            raise SessionFieldError("conf", f"negative confidence at index {_first(conf < 0)}")
        if (conf[missing] != 0).any():
            raise SessionFieldError("conf", f"nonzero confidence where values are NaN (index "
                                            f"{_first(missing & (conf != 0))}); must be 0 there")
        _set(self, "frames", frames)
        _set(self, "values", values)
        _set(self, "conf", conf)
        _set(self, "to_image", _check_affine(self.to_image, "to_image"))
        _set(self, "scale_known", _flag(self.scale_known, "scale_known"))
        _set(self, "rel_error", _positive(self.rel_error, "rel_error"))

    @property
    def valid(self) -> np.ndarray:
        """(N, h, w) bool: pixels with a value."""
        v = self.values if self.kind == "depth" else self.values[..., 2]
        return ~np.isnan(v)

    def __repr__(self):
        return (f"DepthSource(source={self.source!r}, camera={self.camera!r}, kind={self.kind!r}, "
                f"frames={len(self.frames)}, grid={self.values.shape[1:3]}, scale_known={self.scale_known})")


@dataclass(frozen=True, eq=False, repr=False)
class BodyInit(_Record):
    """Per-view body estimates as a body regressor (HMR2-style) gives them, per (camera, frame,
    person); every field is NaN where a view has no estimate (``present`` is False).

    - ``model``: body model the parameters belong to ("smpl", "builtin", "anny", ...).
    - ``c_T_root`` (C, T, H, 4, 4): canonical root frame → camera frame (metres).
    - ``theta`` (C, T, H, 69): local joint rotations (axis-angle per joint, parent frame, rad).
    - ``betas`` (C, T, H, B): shape parameters.
    - ``rot_sigma`` (C, T, H): root orientation one-sigma error (rad, isotropic).
    - ``trans_sigma`` (C, T, H, 3): root translation one-sigma error along camera x, y, z (m;
      depth, z, is the large one).
    - ``theta_sigma`` (C, T, H): per joint-angle component (rad); ``betas_sigma`` (C, T, H).
    """

    model: str
    c_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    rot_sigma: np.ndarray
    trans_sigma: np.ndarray
    theta_sigma: np.ndarray
    betas_sigma: np.ndarray

    def __post_init__(self):
        _name(self.model, "model")
        T4 = _float_array(self.c_T_root, "c_T_root", (None, None, None, 4, 4), nan_ok=True, dims="C×T×H×4×4")
        C, T, H = T4.shape[:3]
        flat = np.isnan(T4).reshape(C, T, H, 16)
        present = ~flat.any(axis=-1)
        if (flat.any(-1) != flat.all(-1)).any():
            raise SessionFieldError("c_T_root", f"partly NaN pose at index {_first(flat.any(-1) != flat.all(-1))}")
        _check_rigid(T4, "c_T_root", present)
        _set(self, "c_T_root", T4)
        specs = {"theta": (THETA_DIM,), "betas": (None,), "rot_sigma": (), "trans_sigma": (3,),
                 "theta_sigma": (), "betas_sigma": ()}
        for name, tail in specs.items():
            dims = "C×T×H" + "".join(f"×{'B' if s is None else s}" for s in tail)
            a = _float_array(getattr(self, name), name, (C, T, H, *tail), nan_ok=True, dims=dims)
            per = np.isnan(a).reshape(C, T, H, int(np.prod(a.shape[3:])))
            if (present & per.any(-1)).any():
                raise SessionFieldError(name, f"NaN for a present view (camera, frame, person) = "
                                              f"{_first(present & per.any(-1))}")
            if (~present & ~per.all(-1)).any():
                raise SessionFieldError(name, f"value for an absent view {_first(~present & ~per.all(-1))} "
                                              "(c_T_root is NaN there); must be NaN")
            if name.endswith("sigma") and (a[present] <= 0).any():
                raise SessionFieldError(name, "sigmas must be positive")
            _set(self, name, a)
        if self.betas.shape[3] == 0:
            raise SessionFieldError("betas", "needs at least one shape parameter")

    @property
    def present(self) -> np.ndarray:
        """(C, T, H) bool: views with an estimate."""
        return ~np.isnan(self.c_T_root[..., 0, 0])

    def index(self, cameras, frames, people) -> "BodyInit":
        """Sub-array by index arrays over (C, T, H)."""
        ix = np.ix_(cameras, frames, people)
        return BodyInit(self.model, *(getattr(self, f)[ix] for f in _BODY_ARRAYS))

    def __repr__(self):
        C, T, H = self.c_T_root.shape[:3]
        return f"BodyInit(model={self.model!r}, C={C}, T={T}, H={H}, views={int(self.present.sum())})"


_BODY_ARRAYS = ("c_T_root", "theta", "betas", "rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma")


# ====================================================================== the session
@dataclass(frozen=True, eq=False, repr=False)
class Session(_Record):
    """All measurements of one recording (C cameras, T frames, H people, K keypoints).

    - ``cameras``: :class:`CameraInfo` per camera (names unique); its order is the C axis.
    - ``people``: person ids (H,), unique; the H axis.
    - ``layout``: keypoint layout name (``trophies_graph.body.layouts.LAYOUTS`` or "joints").
    - ``uv`` (C, T, H, K, 2): keypoints in image pixels (OpenCV, distorted image), NaN = missing.
    - ``conf`` (C, T, H, K): confidence in [0, 1], 0 where missing.
    - ``times`` (T,): seconds, strictly increasing, or None.
    - ``masks``: :class:`PersonMasks`, at most one per camera.
    - ``depth``: :class:`DepthSource` records, (source, camera) unique.
    - ``body_init``: :class:`BodyInit` or None.
    - ``contact`` (T, H, K): probability that keypoint k touches the ground, in [0, 1], NaN =
      unknown; or None.
    - ``info``: JSON-able dict (stored as its JSON round trip).
    """

    cameras: tuple[CameraInfo, ...]
    people: tuple[str, ...]
    layout: str
    uv: np.ndarray
    conf: np.ndarray
    times: np.ndarray | None = None
    masks: tuple[PersonMasks, ...] = ()
    depth: tuple[DepthSource, ...] = ()
    body_init: BodyInit | None = None
    contact: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self._check_cameras_and_people()
        self._check_keypoints()
        self._check_cameras_against_session()
        self._check_optional_records()

    def _check_cameras_and_people(self):
        cameras = (self.cameras,) if isinstance(self.cameras, CameraInfo) else tuple(self.cameras)
        if not cameras:
            raise SessionFieldError("cameras", "a session needs at least one camera")
        for i, c in enumerate(cameras):
            if not isinstance(c, CameraInfo):
                raise SessionFieldError(f"cameras[{i}]", f"expected CameraInfo, got {type(c).__name__}")
        names = [c.name for c in cameras]
        for i, n in enumerate(names):
            if names.index(n) != i:
                raise SessionFieldError(f"cameras[{i}].name", f"camera name {n!r} appears twice")
        people = (self.people,) if isinstance(self.people, str) else tuple(self.people)
        for h, p in enumerate(people):
            _name(p, f"people[{h}]")
            if people.index(p) != h:
                raise SessionFieldError(f"people[{h}]", f"person id {p!r} appears twice")
        _set(self, "cameras", cameras)
        _set(self, "people", people)

    def _check_keypoints(self):
        C, H = len(self.cameras), len(self.people)
        if not isinstance(self.layout, str) or (self.layout != JOINTS_LAYOUT and self.layout not in LAYOUTS):
            raise SessionFieldError("layout", f"unknown keypoint layout {self.layout!r}; available: "
                                              f"{', '.join([*LAYOUTS, JOINTS_LAYOUT])}")
        K = len(LAYOUTS[self.layout]) if self.layout in LAYOUTS else None
        try:
            uv = _float_array(self.uv, "uv", (C, None, H, K, 2), nan_ok=True, dims="C×T×H×K×2")
        except SessionFieldError as exc:
            if not exc.detail.startswith("expected shape"):
                raise
            k_from = f"{K} from layout {self.layout!r}" if K else f"any for layout {self.layout!r}"
            raise SessionFieldError("uv", f"{exc.detail} (C = {C} cameras, H = {H} people, K = {k_from})") from None
        T = uv.shape[1]
        K = uv.shape[3]
        if T == 0 or K == 0:
            raise SessionFieldError("uv", f"needs at least one frame and one keypoint, got shape {_shape_str(uv.shape)}")
        nan = np.isnan(uv)
        missing = nan[..., 0]
        if (missing != nan[..., 1]).any():
            raise SessionFieldError("uv", f"only one coordinate NaN at (camera, frame, person, keypoint) = "
                                          f"{_first(missing != nan[..., 1])}; a missing keypoint is NaN in u and v")
        conf = _float_array(self.conf, "conf", (C, T, H, K), dims="C×T×H×K")
        if ((conf < 0) | (conf > 1)).any():
            bad = (conf < 0) | (conf > 1)
            raise SessionFieldError("conf", f"confidence {conf[bad][0]} outside [0, 1] at index {_first(bad)}")
        if (conf[missing] != 0).any():
            raise SessionFieldError("conf", f"nonzero confidence for a missing keypoint (uv NaN) at index "
                                            f"{_first(missing & (conf != 0))}; must be 0")
        _set(self, "uv", uv)
        _set(self, "conf", conf)
        if self.times is not None:
            times = _float_array(self.times, "times", (T,), dims="T")
            if T > 1 and (np.diff(times) <= 0).any():
                t = int(np.argmax(np.diff(times) <= 0))
                raise SessionFieldError("times", f"not strictly increasing: times[{t}] = {float(times[t])!r}, "
                                                 f"times[{t + 1}] = {float(times[t + 1])!r}")
            _set(self, "times", times)

    def _check_cameras_against_session(self):
        """Per-frame arrays against T, wearers against the people, shared frames' scale flags."""
        cameras, people, T = self.cameras, self.people, self.n_frames
        for i, cam in enumerate(cameras):
            for j, p in enumerate(cam.poses):
                fld = f"cameras[{i}].poses[{j}]"
                if p.per_frame and p.frames is None and len(p.w_T_c) != T:
                    raise SessionFieldError(f"{fld}.w_T_c", f"expected one pose per frame, {T}×4×4, got "
                                                            f"{_shape_str(p.w_T_c.shape)} (give frames= for a partial trajectory)")
                if p.frames is not None:
                    _check_frames_in_range(p.frames, T, f"{fld}.frames")
            if cam.gravity is not None and cam.gravity.ndim == 2 and len(cam.gravity) != T:
                raise SessionFieldError(f"cameras[{i}].gravity", f"expected 3 or {T}×3 (one per frame), got "
                                                                  f"{_shape_str(cam.gravity.shape)}")
            if cam.worn_by is not None and cam.worn_by not in people:
                raise SessionFieldError(f"cameras[{i}].worn_by", f"unknown person {cam.worn_by!r}; people: {list(people)}")

        frame_scale: dict[str, tuple[bool, str]] = {}
        for i, cam in enumerate(cameras):
            for j, p in enumerate(cam.poses):
                prev = frame_scale.setdefault(p.frame, (p.up_to_scale, f"cameras[{i}].poses[{j}]"))
                if prev[0] != p.up_to_scale:
                    raise SessionFieldError(f"cameras[{i}].poses[{j}].up_to_scale",
                                            f"poses in frame {p.frame!r} disagree on up_to_scale with {prev[1]} "
                                            "(records sharing a frame share one alignment)")

    def _check_optional_records(self):
        names, T, H, K = self.camera_names, self.n_frames, self.n_people, self.n_keypoints
        masks = tuple(self.masks)
        seen = set()
        for m, rec in enumerate(masks):
            fld = f"masks[{m}]"
            if not isinstance(rec, PersonMasks):
                raise SessionFieldError(fld, f"expected PersonMasks, got {type(rec).__name__}")
            if rec.camera not in names:
                raise SessionFieldError(f"{fld}.camera", f"unknown camera {rec.camera!r}; cameras: {list(names)}")
            if rec.camera in seen:
                raise SessionFieldError(f"{fld}.camera", f"a second mask record for camera {rec.camera!r}")
            seen.add(rec.camera)
            _check_frames_in_range(rec.frames, T, f"{fld}.frames")
            if rec.labels.size and rec.labels.max() > H:
                raise SessionFieldError(f"{fld}.labels", f"label {int(rec.labels.max())} but only {H} people "
                                                         "(label h + 1 is people[h], 0 background)")
        _set(self, "masks", masks)

        # --- depth
        depth = tuple(self.depth)
        seen = set()
        for d, rec in enumerate(depth):
            fld = f"depth[{d}]"
            if not isinstance(rec, DepthSource):
                raise SessionFieldError(fld, f"expected DepthSource, got {type(rec).__name__}")
            if rec.camera not in names:
                raise SessionFieldError(f"{fld}.camera", f"unknown camera {rec.camera!r}; cameras: {list(names)}")
            if (rec.source, rec.camera) in seen:
                raise SessionFieldError(f"{fld}.source", f"a second record of source {rec.source!r} for "
                                                         f"camera {rec.camera!r}")
            seen.add((rec.source, rec.camera))
            _check_frames_in_range(rec.frames, T, f"{fld}.frames")
        _set(self, "depth", depth)

        if self.body_init is not None:
            if not isinstance(self.body_init, BodyInit):
                raise SessionFieldError("body_init", f"expected BodyInit, got {type(self.body_init).__name__}")
            C = self.n_cameras
            if self.body_init.c_T_root.shape[:3] != (C, T, H):
                raise SessionFieldError("body_init.c_T_root", f"expected shape C×T×H×4×4 = {C}×{T}×{H}×4×4, got "
                                                              f"{_shape_str(self.body_init.c_T_root.shape)}")
        if self.contact is not None:
            contact = _float_array(self.contact, "contact", (T, H, K), nan_ok=True, dims="T×H×K")
            with np.errstate(invalid="ignore"):
                bad = (contact < 0) | (contact > 1)
            if bad.any():
                raise SessionFieldError("contact", f"probability {contact[bad][0]} outside [0, 1] at index {_first(bad)}")
            _set(self, "contact", contact)

        if not isinstance(self.info, dict):
            raise SessionFieldError("info", f"expected a dict, got {type(self.info).__name__}")
        try:
            info = json.loads(json.dumps(self.info, allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise SessionFieldError("info", f"not JSON-serialisable ({exc})") from None
        _set(self, "info", info)

    # ------------------------------------------------------------------ accessors
    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def n_frames(self) -> int:
        return self.uv.shape[1]

    @property
    def n_people(self) -> int:
        return len(self.people)

    @property
    def n_keypoints(self) -> int:
        return self.uv.shape[3]

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def static(self) -> np.ndarray:
        """(C,) bool: which cameras are static."""
        return np.array([c.static for c in self.cameras], dtype=bool)

    @property
    def observed(self) -> np.ndarray:
        """(C, T, H, K) bool: keypoints with a detection."""
        return ~np.isnan(self.uv[..., 0])

    @property
    def keypoint_names(self) -> tuple[str, ...] | None:
        """Canonical names of the layout's keypoints (None for "joints": the model's joints)."""
        return LAYOUTS.get(self.layout)

    def camera(self, name: str) -> CameraInfo:
        return self.cameras[self.camera_index(name)]

    def camera_index(self, name: str) -> int:
        for i, c in enumerate(self.cameras):
            if c.name == name:
                return i
        raise InputError(f"no camera {name!r}; cameras: {list(self.camera_names)}")

    def person_index(self, person_id: str) -> int:
        try:
            return self.people.index(person_id)
        except ValueError:
            raise InputError(f"no person {person_id!r}; people: {list(self.people)}") from None

    def masks_for(self, camera: str) -> PersonMasks | None:
        return next((m for m in self.masks if m.camera == camera), None)

    def depth_for(self, camera: str, source: str | None = None) -> tuple[DepthSource, ...]:
        return tuple(d for d in self.depth if d.camera == camera and (source is None or d.source == source))

    def __repr__(self):
        opt = [n for n in ("times", "body_init", "contact") if getattr(self, n) is not None]
        opt += [f"masks×{len(self.masks)}"] if self.masks else []
        opt += [f"depth×{len(self.depth)}"] if self.depth else []
        return (f"Session(C={self.n_cameras}, T={self.n_frames}, H={self.n_people}, K={self.n_keypoints}, "
                f"layout={self.layout!r}, cameras={list(self.camera_names)}, people={list(self.people)}"
                + (f", with {', '.join(opt)}" if opt else "") + ")")

    # ------------------------------------------------------------------ subsets
    def subset(self, frames=None, cameras=None, people=None) -> "Session":
        """A new session restricted to ``frames`` (slice, increasing indices or (T,) bool mask),
        ``cameras`` (names or indices, in the order given) and ``people`` (ids or indices, in the
        order given; may be empty); None keeps all. Frame-indexed records are re-indexed; records
        left without frames are dropped; masks are relabelled; a camera whose wearer is dropped
        gets ``worn_by=None``."""
        T = self.n_frames
        fidx = self._select_frames(frames)
        cidx = _select(cameras, self.camera_names, "camera", allow_empty=False)
        hidx = _select(people, self.people, "person", allow_empty=True)
        new_t = np.full(T, -1, dtype=np.int64)
        new_t[fidx] = np.arange(len(fidx))
        people_new = tuple(self.people[h] for h in hidx)

        def reframe(frames_old):
            """(keep mask over frames_old, new frame indices)."""
            keep = new_t[frames_old] >= 0
            return keep, new_t[frames_old[keep]]

        cams = []
        for i in cidx:
            cam = self.cameras[i]
            poses = []
            for p in cam.poses:
                if not p.per_frame:
                    poses.append(p)
                elif p.frames is None:
                    poses.append(dataclasses.replace(p, w_T_c=p.w_T_c[fidx]))
                else:
                    keep, fr = reframe(p.frames)
                    if keep.any():
                        poses.append(dataclasses.replace(p, w_T_c=p.w_T_c[keep], frames=fr))
            gravity = cam.gravity[fidx] if cam.gravity is not None and cam.gravity.ndim == 2 else cam.gravity
            worn_by = cam.worn_by if cam.worn_by in people_new else None
            cams.append(dataclasses.replace(cam, poses=tuple(poses), gravity=gravity, worn_by=worn_by))
        cam_names = {c.name for c in cams}

        lut = np.zeros(256, dtype=np.uint8)
        lut[np.asarray(hidx, dtype=np.int64) + 1] = np.arange(1, len(hidx) + 1, dtype=np.uint8)
        masks = []
        for m in self.masks:
            if m.camera in cam_names:
                keep, fr = reframe(m.frames)
                if keep.any():
                    masks.append(dataclasses.replace(m, frames=fr, labels=lut[m.labels[keep]]))
        depth = []
        for d in self.depth:
            if d.camera in cam_names:
                keep, fr = reframe(d.frames)
                if keep.any():
                    depth.append(dataclasses.replace(d, frames=fr, values=d.values[keep], conf=d.conf[keep]))

        ix = np.ix_(cidx, fidx, hidx)
        return Session(
            cameras=tuple(cams), people=people_new, layout=self.layout,
            uv=self.uv[ix], conf=self.conf[ix],
            times=None if self.times is None else self.times[fidx],
            masks=tuple(masks), depth=tuple(depth),
            body_init=None if self.body_init is None else self.body_init.index(cidx, fidx, hidx),
            contact=None if self.contact is None else self.contact[np.ix_(fidx, hidx)],
            info=self.info,
        )

    def _select_frames(self, frames) -> np.ndarray:
        T = self.n_frames
        if frames is None:
            return np.arange(T)
        if isinstance(frames, slice):
            idx = np.arange(T)[frames]
            if frames.step is not None and frames.step < 0:
                raise InputError("subset frames: a slice must step forwards")
        else:
            a = np.asarray(frames)
            if a.dtype == bool:
                if a.shape != (T,):
                    raise InputError(f"subset frames: a boolean mask needs shape ({T},), got {a.shape}")
                idx = np.flatnonzero(a)
            elif a.ndim == 1 and (a.dtype.kind in "iu" or a.size == 0):
                idx = a.astype(np.int64)
                if idx.size and (idx.min() < 0 or idx.max() >= T):
                    raise InputError(f"subset frames: indices must lie in [0, {T}), got {idx.min()}..{idx.max()}")
                if (np.diff(idx) <= 0).any():
                    raise InputError("subset frames: indices must be strictly increasing")
            else:
                raise InputError(f"subset frames: expected a slice, increasing integer indices or a "
                                 f"({T},) bool mask, got {a.dtype.name} of shape {a.shape}")
        if len(idx) == 0:
            raise InputError("subset frames: selects no frame")
        return idx

    # ------------------------------------------------------------------ persistence
    def save(self, folder) -> Path:
        """Write the session to ``folder`` atomically (temp folder beside it, fsync, rename swap).

        Replaces a previous session there; refuses to replace a non-empty folder that is not a
        session (no ``manifest.json``). Same session → same bytes."""
        folder = Path(folder).absolute()
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"{folder}: exists and is not a folder; not overwriting it with a session")
            if any(folder.iterdir()) and not (folder / MANIFEST).is_file():
                raise InputError(f"{folder}: non-empty folder without {MANIFEST}; not overwriting it with a session")
        files, manifest = self._to_disk()
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=folder.parent))
        try:
            for fname, arrays in files.items():
                _write_npz(tmp / fname, arrays, compress=fname in _COMPRESSED)
            _write_text(tmp / MANIFEST, json.dumps(manifest, indent=2, allow_nan=False) + "\n")
            _fsync_dir(tmp)
            old = _swap_into_place(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return folder

    def _to_disk(self) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
        files: dict[str, dict[str, np.ndarray]] = {}

        def put(key, value):
            files.setdefault(_FILE_OF_GROUP[key.split("/")[0]], {})[key] = value

        put("uv", self.uv)
        put("conf", self.conf)
        if self.times is not None:
            put("times", self.times)
        cams = []
        for i, c in enumerate(self.cameras):
            poses = []
            for j, p in enumerate(c.poses):
                put(f"cameras/{i}/poses/{j}/w_T_c", p.w_T_c)
                if p.frames is not None:
                    put(f"cameras/{i}/poses/{j}/frames", p.frames)
                poses.append({"source": p.source, "frame": p.frame, "sigma_rot": p.sigma_rot,
                              "sigma_trans": p.sigma_trans, "up_to_scale": p.up_to_scale})
            if c.gravity is not None:
                put(f"cameras/{i}/gravity", c.gravity)
            k = c.intrinsics
            cams.append({
                "name": c.name,
                "intrinsics": {"fx": float(k.fx), "fy": float(k.fy), "cx": float(k.cx), "cy": float(k.cy),
                               "width": k.width, "height": k.height, "dist": [float(v) for v in k.dist]},
                "static": c.static, "worn_by": c.worn_by, "gravity_sigma": c.gravity_sigma, "poses": poses,
            })
        masks = []
        for m, rec in enumerate(self.masks):
            for name in ("frames", "labels", "to_image"):
                put(f"masks/{m}/{name}", getattr(rec, name))
            masks.append({"camera": rec.camera})
        depth = []
        for d, rec in enumerate(self.depth):
            for name in ("frames", "values", "conf", "to_image"):
                put(f"depth/{d}/{name}", getattr(rec, name))
            depth.append({"source": rec.source, "camera": rec.camera, "kind": rec.kind,
                          "scale_known": rec.scale_known, "rel_error": rec.rel_error})
        body = None
        if self.body_init is not None:
            body = {"model": self.body_init.model}
            for name in _BODY_ARRAYS:
                put(f"body_init/{name}", getattr(self.body_init, name))
        if self.contact is not None:
            put("contact", self.contact)
        manifest = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "layout": self.layout,
            "n_frames": self.n_frames,
            "people": list(self.people),
            "cameras": cams,
            "masks": masks,
            "depth": depth,
            "body_init": body,
            "arrays": {f: {k: {"shape": list(a.shape), "dtype": a.dtype.name} for k, a in arrs.items()}
                       for f, arrs in files.items()},
            "info": self.info,
        }
        return files, manifest

    @classmethod
    def from_frontends(cls, cameras, **records) -> "Session":
        """A session from front-end outputs; see :func:`trophies_graph.frontends.from_frontends`."""
        from trophies_graph.frontends import from_frontends

        return from_frontends(cameras, **records)

    @classmethod
    def load(cls, folder) -> "Session":
        """Read and validate a session folder; any problem raises :class:`InputError` naming the
        file and the field."""
        folder = Path(folder)
        mpath = folder / MANIFEST
        if not folder.is_dir():
            raise InputError(f"{folder}: no such session folder")
        if not mpath.is_file():
            raise InputError(f"{mpath}: missing; {folder} is not a session folder")
        try:
            manifest = json.loads(mpath.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputError(f"{mpath}: unreadable or not JSON ({exc})") from None
        m = _Manifest(mpath, manifest)
        fmt = m.get(manifest, "format", str, "format")
        if fmt != FORMAT:
            raise SessionFieldError("format", f"not a trophies_graph session (format {fmt!r})", mpath)
        version = m.get(manifest, "version", int, "version")
        if version > FORMAT_VERSION:
            raise SessionFieldError("version", f"session format version {version} is newer than this library's "
                                               f"{FORMAT_VERSION}; upgrade trophies_graph", mpath)
        if version < 1:
            raise SessionFieldError("version", f"invalid version {version}", mpath)
        reader = _ArrayReader(folder, m, manifest)
        try:
            session = cls._from_manifest(m, manifest, reader)
        except SessionFieldError as exc:
            if exc.file is not None:
                raise
            key = _field_to_key(exc.field)
            file = reader.file_of(key)
            where = folder / file if file else mpath
            raise SessionFieldError(exc.field, exc.detail, where) from None
        return session

    @classmethod
    def _from_manifest(cls, m: "_Manifest", man: dict, r: "_ArrayReader") -> "Session":
        layout = m.get(man, "layout", str, "layout")
        people = m.get(man, "people", list, "people")
        cams = []
        for i, cm in enumerate(m.get(man, "cameras", list, "cameras")):
            f = f"cameras[{i}]"
            m.check(cm, dict, f)
            kin = m.get(cm, "intrinsics", dict, f"{f}.intrinsics")
            try:
                intr = Intrinsics(
                    kin["fx"], kin["fy"], kin["cx"], kin["cy"], kin["width"], kin["height"],
                    tuple(kin.get("dist", (0.0,) * 5)),
                )
            except (InputError, KeyError, TypeError, ValueError) as exc:
                raise SessionFieldError(f"{f}.intrinsics", f"invalid ({type(exc).__name__}: {exc})", m.path) from None
            poses = []
            for j, pm in enumerate(m.get(cm, "poses", list, f"{f}.poses")):
                pf = f"{f}.poses[{j}]"
                m.check(pm, dict, pf)
                key = f"cameras/{i}/poses/{j}"
                with _within(pf):
                    poses.append(CameraPoses(
                        source=m.get(pm, "source", str, f"{pf}.source"),
                        w_T_c=r.get(f"{key}/w_T_c"),
                        sigma_rot=m.get(pm, "sigma_rot", (int, float), f"{pf}.sigma_rot"),
                        sigma_trans=m.get(pm, "sigma_trans", (int, float), f"{pf}.sigma_trans"),
                        up_to_scale=m.get(pm, "up_to_scale", bool, f"{pf}.up_to_scale"),
                        frame=m.get(pm, "frame", str, f"{pf}.frame"),
                        frames=r.get(f"{key}/frames") if r.has(f"{key}/frames") else None,
                    ))
            gsig = m.get(cm, "gravity_sigma", (int, float, type(None)), f"{f}.gravity_sigma")
            with _within(f):
                cams.append(CameraInfo(
                    name=m.get(cm, "name", str, f"{f}.name"), intrinsics=intr,
                    static=m.get(cm, "static", bool, f"{f}.static"), poses=tuple(poses),
                    gravity=r.get(f"cameras/{i}/gravity") if gsig is not None else None,
                    gravity_sigma=gsig,
                    worn_by=m.get(cm, "worn_by", (str, type(None)), f"{f}.worn_by"),
                ))
        masks = []
        for k, mm in enumerate(m.get(man, "masks", list, "masks")):
            f = f"masks[{k}]"
            m.check(mm, dict, f)
            with _within(f):
                masks.append(PersonMasks(
                    camera=m.get(mm, "camera", str, f"{f}.camera"), frames=r.get(f"masks/{k}/frames"),
                    labels=r.get(f"masks/{k}/labels"), to_image=r.get(f"masks/{k}/to_image"),
                ))
        depth = []
        for k, dm in enumerate(m.get(man, "depth", list, "depth")):
            f = f"depth[{k}]"
            m.check(dm, dict, f)
            with _within(f):
                depth.append(DepthSource(
                    source=m.get(dm, "source", str, f"{f}.source"), camera=m.get(dm, "camera", str, f"{f}.camera"),
                    kind=m.get(dm, "kind", str, f"{f}.kind"), frames=r.get(f"depth/{k}/frames"),
                    values=r.get(f"depth/{k}/values"), conf=r.get(f"depth/{k}/conf"),
                    to_image=r.get(f"depth/{k}/to_image"),
                    scale_known=m.get(dm, "scale_known", bool, f"{f}.scale_known"),
                    rel_error=m.get(dm, "rel_error", (int, float), f"{f}.rel_error"),
                ))
        body = None
        bm = m.get(man, "body_init", (dict, type(None)), "body_init")
        if bm is not None:
            with _within("body_init"):
                body = BodyInit(m.get(bm, "model", str, "body_init.model"),
                                *(r.get(f"body_init/{n}") for n in _BODY_ARRAYS))
        uv = r.get("uv")
        n_frames = m.get(man, "n_frames", int, "n_frames")
        if uv.ndim >= 2 and uv.shape[1] != n_frames:
            raise SessionFieldError("uv", f"{uv.shape[1]} frames but manifest.json declares n_frames = {n_frames}")
        return cls(
            cameras=tuple(cams), people=tuple(people), layout=layout, uv=uv, conf=r.get("conf"),
            times=r.get("times") if r.has("times") else None,
            masks=tuple(masks), depth=tuple(depth), body_init=body,
            contact=r.get("contact") if r.has("contact") else None,
            info=m.get(man, "info", dict, "info"),
        )


# ====================================================================== helpers: selection
def _select(sel, names: Sequence[str], what: str, allow_empty: bool) -> list[int]:
    if sel is None:
        return list(range(len(names)))
    if isinstance(sel, (str, int, np.integer)):
        sel = [sel]
    out = []
    for s in sel:
        if isinstance(s, str):
            if s not in names:
                raise InputError(f"subset: no {what} {s!r}; available: {list(names)}")
            idx = list(names).index(s)
        elif isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            if not 0 <= s < len(names):
                raise InputError(f"subset: {what} index {s} out of range (0..{len(names) - 1})")
            idx = int(s)
        else:
            raise InputError(f"subset: a {what} is given by name or index, got {s!r}")
        if idx in out:
            raise InputError(f"subset: {what} {names[idx]!r} selected twice")
        out.append(idx)
    if not out and not allow_empty:
        raise InputError(f"subset: selects no {what}")
    return out


# ====================================================================== helpers: disk
def _key_to_field(key: str) -> str:
    """``cameras/1/poses/0/w_T_c`` → ``cameras[1].poses[0].w_T_c``."""
    out = ""
    for part in key.split("/"):
        out += f"[{part}]" if part.isdigit() else (f".{part}" if out else part)
    return out


def _field_to_key(fld: str) -> str:
    return re.sub(r"\[(\d+)\]", r"/\1", fld).replace(".", "/")


class _Manifest:
    """Typed access to manifest entries; errors name manifest.json and the field."""

    def __init__(self, path: Path, manifest):
        self.path = path
        if not isinstance(manifest, dict):
            raise InputError(f"{path}: expected a JSON object, got {type(manifest).__name__}")

    def check(self, value, types, fld: str):
        types = types if isinstance(types, tuple) else (types,)
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            want = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise SessionFieldError(fld, f"expected {want}, got {json.dumps(value)[:80]}", self.path)
        return value

    def get(self, d: dict, key: str, types, fld: str):
        if key not in d:
            raise SessionFieldError(fld, "missing from the manifest", self.path)
        return self.check(d[key], types, fld)


class _ArrayReader:
    """Loads the manifest's declared arrays file by file and checks them against the declaration."""

    def __init__(self, folder: Path, m: _Manifest, manifest: dict):
        self.folder, self.m = folder, m
        self.decl = m.get(manifest, "arrays", dict, "arrays")
        for file, entries in self.decl.items():
            m.check(entries, dict, f"arrays.{file}")
        self.cache: dict[str, dict[str, np.ndarray]] = {}

    def file_of(self, key: str) -> str | None:
        """The file declaring array ``key``; None for fields stored in the manifest."""
        return next((file for file, entries in self.decl.items() if key in entries), None)

    def has(self, key: str) -> bool:
        return key in self.decl.get(_FILE_OF_GROUP[key.split("/")[0]], {})

    def get(self, key: str) -> np.ndarray:
        file = _FILE_OF_GROUP[key.split("/")[0]]
        path = self.folder / file
        fld = _key_to_field(key)
        if not self.has(key):
            raise SessionFieldError(fld, f"missing array {key!r}: manifest.json does not declare it in {file}", path)
        if file not in self.cache:
            self.cache[file] = self._load(file)
        data = self.cache[file]
        if key not in data:
            raise SessionFieldError(fld, f"missing array {key!r} (declared in manifest.json)", path)
        return _readonly(data[key])  # freshly read and owned: records take it without a copy

    def _load(self, file: str) -> dict[str, np.ndarray]:
        path = self.folder / file
        if not path.is_file():
            raise InputError(f"{path}: missing file; manifest.json declares arrays "
                             f"{', '.join(sorted(self.decl[file]))} in it")
        try:
            data = load_npz(path, "session array file")
        except InputError as exc:
            fields = ", ".join(_key_to_field(k) for k in sorted(self.decl[file]))
            raise InputError(f"{exc}; it holds {fields}") from None
        for key, spec in self.decl[file].items():
            fld = _key_to_field(key)
            if key not in data:
                continue  # reported when the field is read
            try:
                shape, dtype = tuple(spec["shape"]), np.dtype(spec["dtype"])
            except (KeyError, TypeError, ValueError) as exc:
                raise SessionFieldError(f"arrays.{file}.{key}", f"bad declaration {spec!r} ({exc})", self.m.path) from None
            a = data[key]
            if a.shape != shape or a.dtype != dtype:
                raise SessionFieldError(fld, f"array {key!r} is {a.dtype.name} {_shape_str(a.shape)}, manifest.json "
                                             f"declares {dtype.name} {_shape_str(shape)}", path)
        return data


def _write_npz(path: Path, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """Write one ``.npz`` deterministically and durably (fsynced)."""
    if not compress:
        save_npz(path, arrays)
        return
    # storage.save_npz stores entries uncompressed; label images want deflate (same fixed-date,
    # sorted-entry scheme, so the bytes are still a function of the arrays only).
    with open(path, "wb") as f:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            for name in sorted(arrays):
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as entry:
                    np.lib.format.write_array(entry, np.asanyarray(arrays[name]), allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _swap_into_place(tmp: Path, target: Path) -> Path | None:
    """Put the finished folder ``tmp`` at ``target``; return the old session's folder to delete.

    An absent or empty target is replaced by one rename; an existing session is swapped
    atomically where the OS can (``renameat2``), else by two renames (a crash between them leaves
    the old session complete under ``.<name>.old-*`` and the new one under ``.<name>.tmp-*``)."""
    if not target.exists() or (target.is_dir() and not any(target.iterdir())):
        os.rename(tmp, target)
        _fsync_dir(target.parent)
        return None
    if _exchange(tmp, target):
        _fsync_dir(target.parent)
        return tmp
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rename(target, old / "session")
    os.rename(tmp, target)
    _fsync_dir(target.parent)
    return old
