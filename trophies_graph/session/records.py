"""The records a session holds: camera poses and cameras, person masks, depth, per-view bodies.

Every record validates itself on construction (errors name the field), is frozen, and holds
read-only arrays. Index letters: i camera (C), t frame (T), h person (H), k keypoint (K).
Units: metres, radians, pixels. Frames: cameras are OpenCV (x right, y down, z forward);
``w_T_c`` maps camera → world (or, for an up-to-scale source, camera → that source's own frame).
Body roots use the canonical root frame of :mod:`trophies_graph.body.model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.camera import Intrinsics
from trophies_graph.errors import InputError, SessionFieldError
from trophies_graph.session.fields import (
    UNIT_TOL,
    Record,
    check_affine,
    check_name_field,
    check_rigid,
    check_shape,
    first_index,
    flag,
    float_array,
    frame_indices,
    positive,
    readonly,
    set_field,
    shape_str,
)

DEPTH_KINDS = ("depth", "pointmap")


@dataclass(frozen=True, eq=False)
class CameraPoses(Record):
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
        check_name_field(self.source, "source")
        set_field(self, "frame", check_name_field(self.frame or self.source, "frame"))
        set_field(self, "sigma_rot", positive(self.sigma_rot, "sigma_rot"))
        set_field(self, "sigma_trans", positive(self.sigma_trans, "sigma_trans"))
        set_field(self, "up_to_scale", flag(self.up_to_scale, "up_to_scale"))
        ndim = np.ndim(self.w_T_c)
        if ndim not in (2, 3):
            raise SessionFieldError("w_T_c", f"expected shape 4×4 (static) or N×4×4 (moving), "
                                             f"got {shape_str(np.shape(self.w_T_c))}")
        w_T_c = float_array(self.w_T_c, "w_T_c", (4, 4) if ndim == 2 else (None, 4, 4))
        check_rigid(w_T_c, "w_T_c")
        set_field(self, "w_T_c", w_T_c)
        if self.frames is not None:
            frames = frame_indices(self.frames, "frames")
            if w_T_c.ndim != 3 or len(w_T_c) != len(frames):
                raise SessionFieldError("w_T_c", f"expected shape {len(frames)}×4×4 (one pose per entry of "
                                                 f"frames), got {shape_str(w_T_c.shape)}")
            set_field(self, "frames", frames)

    @property
    def per_frame(self) -> bool:
        """True for per-frame poses (a moving camera's trajectory)."""
        return self.w_T_c.ndim == 3


@dataclass(frozen=True, eq=False)
class CameraInfo(Record):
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
        check_name_field(self.name, "name")
        if not isinstance(self.intrinsics, Intrinsics):
            raise SessionFieldError("intrinsics", f"expected a trophies_graph.camera.Intrinsics, got "
                                                  f"{type(self.intrinsics).__name__}")
        set_field(self, "static", flag(self.static, "static"))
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
                                                        f"{shape_str(p.w_T_c.shape)} (set static=False for a moving camera)")
            if not self.static and not p.per_frame:
                raise SessionFieldError(f"{fld}.w_T_c", "a moving camera takes per-frame poses N×4×4, got 4×4")
        set_field(self, "poses", poses)
        if self.gravity is None:
            if self.gravity_sigma is not None:
                raise SessionFieldError("gravity_sigma", "given without a gravity measurement")
        else:
            ndim = np.ndim(self.gravity)
            g = float_array(self.gravity, "gravity", (3,) if ndim == 1 else (None, 3), nan_ok=ndim == 2,
                             dims="3 (constant) or T×3 (per frame)")
            rows = g.reshape(-1, 3)
            missing = np.isnan(rows)
            if (missing.any(axis=1) != missing.all(axis=1)).any():
                raise SessionFieldError("gravity", f"partly NaN row {first_index(missing.any(1) != missing.all(1))[0]}; "
                                                   "a missing reading is a whole row of NaN")
            with np.errstate(invalid="ignore"):
                off = np.abs(np.linalg.norm(rows, axis=1) - 1.0) > UNIT_TOL
            off &= ~missing.any(axis=1)
            if off.any():
                r = first_index(off)[0]
                raise SessionFieldError("gravity", f"not a unit vector (row {r} has norm "
                                                   f"{np.linalg.norm(rows[r]):.9g}); normalise it")
            set_field(self, "gravity", g)
            set_field(self, "gravity_sigma", positive(self.gravity_sigma, "gravity_sigma"))
        if self.worn_by is not None:
            check_name_field(self.worn_by, "worn_by")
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
class PersonMasks(Record):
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
        check_name_field(self.camera, "camera")
        frames = frame_indices(self.frames, "frames")
        lab = np.array(self.labels)
        if lab.dtype.kind not in "iub":
            raise SessionFieldError("labels", f"expected integer labels (uint8), got {lab.dtype.name}")
        check_shape(lab, "labels", (len(frames), None, None), "N×h×w")
        if lab.size and (lab.min() < 0 or lab.max() > 255):
            raise SessionFieldError("labels", f"labels must lie in 0..255, got {lab.min()}..{lab.max()}")
        set_field(self, "frames", frames)
        set_field(self, "labels", readonly(lab.astype(np.uint8)))
        set_field(self, "to_image", check_affine(self.to_image, "to_image"))

    def __repr__(self):
        return f"PersonMasks(camera={self.camera!r}, frames={len(self.frames)}, grid={self.labels.shape[1:]})"


@dataclass(frozen=True, eq=False, repr=False)
class DepthSource(Record):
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
        check_name_field(self.source, "source")
        check_name_field(self.camera, "camera")
        if self.kind not in DEPTH_KINDS:
            raise SessionFieldError("kind", f"expected one of {DEPTH_KINDS}, got {self.kind!r}")
        frames = frame_indices(self.frames, "frames")
        N = len(frames)
        if self.kind == "depth":
            values = float_array(self.values, "values", (N, None, None), nan_ok=True, dims="N×h×w")
            missing, z = np.isnan(values), values
        else:
            values = float_array(self.values, "values", (N, None, None, 3), nan_ok=True, dims="N×h×w×3")
            nan = np.isnan(values)
            missing = nan.any(axis=-1)
            if (missing != nan.all(axis=-1)).any():
                raise SessionFieldError("values", f"point partly NaN at index {first_index(missing != nan.all(-1))}; "
                                                  "an invalid point is NaN in x, y and z")
            z = values[..., 2]
        with np.errstate(invalid="ignore"):
            behind = ~missing & ~(z > 0)
        if behind.any():
            raise SessionFieldError("values", f"non-positive depth at index {first_index(behind)}; "
                                              "mark invalid pixels with NaN")
        conf = float_array(self.conf, "conf", values.shape[:3], dims="N×h×w")
        if (conf < 0).any():
            raise SessionFieldError("conf", f"negative confidence at index {first_index(conf < 0)}")
        if (conf[missing] != 0).any():
            raise SessionFieldError("conf", f"nonzero confidence where values are NaN (index "
                                            f"{first_index(missing & (conf != 0))}); must be 0 there")
        set_field(self, "frames", frames)
        set_field(self, "values", values)
        set_field(self, "conf", conf)
        set_field(self, "to_image", check_affine(self.to_image, "to_image"))
        set_field(self, "scale_known", flag(self.scale_known, "scale_known"))
        set_field(self, "rel_error", positive(self.rel_error, "rel_error"))

    @property
    def valid(self) -> np.ndarray:
        """(N, h, w) bool: pixels with a value."""
        v = self.values if self.kind == "depth" else self.values[..., 2]
        return ~np.isnan(v)

    def __repr__(self):
        return (f"DepthSource(source={self.source!r}, camera={self.camera!r}, kind={self.kind!r}, "
                f"frames={len(self.frames)}, grid={self.values.shape[1:3]}, scale_known={self.scale_known})")


@dataclass(frozen=True, eq=False, repr=False)
class BodyInit(Record):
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
        check_name_field(self.model, "model")
        T4 = float_array(self.c_T_root, "c_T_root", (None, None, None, 4, 4), nan_ok=True, dims="C×T×H×4×4")
        C, T, H = T4.shape[:3]
        flat = np.isnan(T4).reshape(C, T, H, 16)
        present = ~flat.any(axis=-1)
        if (flat.any(-1) != flat.all(-1)).any():
            raise SessionFieldError("c_T_root", f"partly NaN pose at index {first_index(flat.any(-1) != flat.all(-1))}")
        check_rigid(T4, "c_T_root", present)
        set_field(self, "c_T_root", T4)
        specs = {"theta": (N_THETA,), "betas": (None,), "rot_sigma": (), "trans_sigma": (3,),
                 "theta_sigma": (), "betas_sigma": ()}
        for name, tail in specs.items():
            dims = "C×T×H" + "".join(f"×{'B' if s is None else s}" for s in tail)
            a = float_array(getattr(self, name), name, (C, T, H, *tail), nan_ok=True, dims=dims)
            per = np.isnan(a).reshape(C, T, H, int(np.prod(a.shape[3:])))
            if (present & per.any(-1)).any():
                raise SessionFieldError(name, f"NaN for a present view (camera, frame, person) = "
                                              f"{first_index(present & per.any(-1))}")
            if (~present & ~per.all(-1)).any():
                raise SessionFieldError(name, f"value for an absent view {first_index(~present & ~per.all(-1))} "
                                              "(c_T_root is NaN there); must be NaN")
            if name.endswith("sigma") and (a[present] <= 0).any():
                raise SessionFieldError(name, "sigmas must be positive")
            set_field(self, name, a)
        if self.betas.shape[3] == 0:
            raise SessionFieldError("betas", "needs at least one shape parameter")

    @property
    def present(self) -> np.ndarray:
        """(C, T, H) bool: views with an estimate."""
        return ~np.isnan(self.c_T_root[..., 0, 0])

    def index(self, cameras, frames, people) -> "BodyInit":
        """Sub-array by index arrays over (C, T, H)."""
        ix = np.ix_(cameras, frames, people)
        return BodyInit(self.model, *(getattr(self, f)[ix] for f in BODY_ARRAYS))

    def __repr__(self):
        C, T, H = self.c_T_root.shape[:3]
        return f"BodyInit(model={self.model!r}, C={C}, T={T}, H={H}, views={int(self.present.sum())})"


BODY_ARRAYS = ("c_T_root", "theta", "betas", "rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma")


__all__ = ["BODY_ARRAYS", "BodyInit", "CameraInfo", "CameraPoses", "DEPTH_KINDS", "DepthSource", "PersonMasks"]
