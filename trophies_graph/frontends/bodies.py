"""Per-view body regressors (HMR2.0 / 4D-Humans, TRAM-VIMO, GVHMR) → :class:`BodyViews`.

Every regressor gives, per detection (camera, frame, person), SMPL-family parameters in the
**camera frame** (OpenCV axes; an upright person has a global orientation near 180° about x):
root rotation, 23 local joint rotations, shape β and a translation. Fields read:

- ``hmr2`` (4D-Humans ``HMR2.forward`` output and its batch): ``pred_smpl_params`` =
  {``global_orient`` (N, 1, 3, 3), ``body_pose`` (N, 23, 3, 3), ``betas`` (N, 10)}, the
  weak-perspective crop camera ``pred_cam`` (N, 3) = [s, tx, ty], and from the batch
  ``box_center`` (N, 2) and ``box_size`` (N,) px, ``img_size`` (N, 2) = (width, height). The
  full-image translation is 4D-Humans' ``cam_crop_to_full``: with focal f (default
  ``5000 / 256 · max(img_size)``, their ``scaled_focal_length``; pass the calibrated one) and
  principal point c (default the image centre): ``t_z = 2 f_x / (b s)``,
  ``t_x = t_x' + 2 (c_box,x − c_x) / (b s)``, ``t_y = (f_x / f_y)(t_y' + 2 (c_box,y − c_y) / (b s))``
  (the last factor is 1 for square pixels). Already converted ``pred_cam_t_full`` is used if given.
  The depth is only as right as the focal: HMR2's default (37,500 px for a 1920-wide image)
  puts a person filmed by a 1,000 px camera ~37× too far, so pass ``intrinsics``.
- ``tram`` (``hps_track_<k>.npy``): ``pred_rotmat`` (N, 24, 3, 3) (root first), ``pred_shape``
  (N, 10), ``pred_trans`` (N, 1, 3) full-image camera-frame translation, ``frame`` (N,).
- ``gvhmr`` (``hmr4d_results.pt``): ``smpl_params_incam`` = {``global_orient`` (T, 3),
  ``body_pose`` (T, 63) axis-angle of SMPL-X's 21 body joints (SMPL's hand joints 22, 23 get 0),
  ``betas`` (T, 10), ``transl`` (T, 3)}.

SMPL translates the mesh origin, and rotates about the rest pelvis J₀(β): the pelvis sits at
``transl + J₀(β)`` (see :mod:`trophies_graph.body.smpl`). ``root_offset`` gives J₀: an
``SMPLBody`` (its ``root_offset(β)``), an array (3,) or (N, 3), or 0 for models whose root is at
their origin (ours, and parameters exported by :mod:`trophies_graph.io.estimate_export`); it has
no default because a wrong one moves every body by ~20 cm. Then ``c_T_root = [R_go | transl + J₀]``
and θ = the 23 body-pose rotations as axis-angle.

Writers read (no real output file of these tools was found in a public repository; the keys and
conventions are taken from the code that produces them):

- 4D-Humans (shubham-goel/4D-Humans, commit 6ec79656a23c33237c724742ca2a0ec00b398b53):
  ``hmr2/models/hmr2.py`` ``HMR2.forward`` → ``output['pred_cam']``, ``output['pred_smpl_params']``
  (``global_orient`` (N, 1, 3, 3), ``body_pose`` (N, 23, 3, 3), ``betas`` (N, 10)); ``demo.py``
  takes ``box_center``, ``box_size``, ``img_size`` from the ``ViTDetDataset`` batch and
  ``hmr2/utils/renderer.py`` ``cam_crop_to_full`` (focal ``FOCAL_LENGTH / IMAGE_SIZE ·
  max(img_size)``, principal point the image centre) is the conversion above. The demo saves no
  parameter file: save ``out`` and the batch fields (e.g. ``torch.save``) for this adapter.
- TRAM (yufu-wang/tram, commit 4861c112f3c148201326680a50c9199650da6088): ``scripts/estimate_humans.py``
  ``np.save(f'{hps_folder}/hps_track_{k}.npy', results)`` with ``results`` from
  ``lib/models/hmr_vimo.py`` ``HMR_VIMO.inference``: a dict of torch tensors ``pred_cam``,
  ``pred_pose``, ``pred_shape``, ``pred_rotmat``, ``pred_trans``, ``frame`` (a pickled ``.npy``:
  ``allow_pickle=True``, and torch to unpickle the tensors).
- GVHMR (zju3dv/GVHMR, commit 44fbc1999dd57d2180e882c62c78d356d4c840d0): ``tools/demo/demo.py``
  ``torch.save(pred, paths.hmr4d_results)`` with ``pred`` from
  ``hmr4d/model/gvhmr/gvhmr_pl_demo.py`` ``DemoPL.predict``: ``smpl_params_incam`` = {k: v[0]}
  of the network's SMPL-X camera-frame parameters (one row per video frame).

Stated uncertainty (regressors give none; defaults are typical HMR2-class errors): root rotation
``rot_sigma`` (5°), translation ``xy_sigma`` (2 cm) across the ray and ``depth_sigma`` (10 %) of
the depth along it, joint angles ``theta_sigma`` (0.08 rad), shape ``betas_sigma`` (0.5); each a
scalar or one value per view (N,) ((N, 3) for an explicit ``trans_sigma``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.body.model import N_THETA
from trophies_graph.frontends._common import FrontendError, as_float, as_int, maybe_load, pick, rotation_matrices
from trophies_graph.geometry import log_so3
from trophies_graph.session import BodyInit

_DEG = np.pi / 180.0
FRONTENDS = ("hmr2", "4dhumans", "tram", "gvhmr", "smpl")
#: 4D-Humans' crop focal length (px) and crop size (px): scaled focal = 5000 / 256 · max(w, h).
HMR2_FOCAL, HMR2_CROP = 5000.0, 256.0


@dataclass(frozen=True, eq=False)
class BodyViews:
    """Per-view body estimates as flat records (one row per (camera, frame, person) view).

    ``camera`` (N,) names, ``frame`` (N,) int, ``person`` (N,) ids; ``c_T_root`` (N, 4, 4)
    canonical root → camera (m); ``theta`` (N, 69) rad; ``betas`` (N, B); sigmas as in
    :class:`~trophies_graph.session.BodyInit`: ``rot_sigma`` (N,) rad, ``trans_sigma`` (N, 3) m
    along camera x, y, z, ``theta_sigma`` (N,), ``betas_sigma`` (N,)."""

    model: str
    camera: tuple[str, ...]
    frame: np.ndarray
    person: tuple[str, ...]
    c_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    rot_sigma: np.ndarray
    trans_sigma: np.ndarray
    theta_sigma: np.ndarray
    betas_sigma: np.ndarray

    def __len__(self):
        return len(self.frame)

    def __add__(self, other: "BodyViews") -> "BodyViews":
        if other.model != self.model or other.betas.shape[1] != self.betas.shape[1]:
            raise FrontendError("bodies", "model", f"cannot merge {self.model!r} ({self.betas.shape[1]} betas) with "
                                f"{other.model!r} ({other.betas.shape[1]} betas)", "import one body model per session")
        return BodyViews(self.model, self.camera + other.camera, np.concatenate([self.frame, other.frame]),
                         self.person + other.person,
                         *(np.concatenate([getattr(self, f), getattr(other, f)]) for f in _ARRAYS))

    def to_body_init(self, cameras: Sequence[str], n_frames: int, people: Sequence[str]) -> BodyInit:
        """Scatter into a :class:`BodyInit` over ``cameras`` × ``n_frames`` × ``people``."""
        C, T, H, B = len(cameras), n_frames, len(people), self.betas.shape[1]
        out = {"c_T_root": np.full((C, T, H, 4, 4), np.nan), "theta": np.full((C, T, H, N_THETA), np.nan),
               "betas": np.full((C, T, H, B), np.nan), "rot_sigma": np.full((C, T, H), np.nan),
               "trans_sigma": np.full((C, T, H, 3), np.nan), "theta_sigma": np.full((C, T, H), np.nan),
               "betas_sigma": np.full((C, T, H), np.nan)}
        cam_idx, per_idx = {c: i for i, c in enumerate(cameras)}, {p: h for h, p in enumerate(people)}
        seen = set()
        for n in range(len(self)):
            c, t, p = self.camera[n], int(self.frame[n]), self.person[n]
            if c not in cam_idx:
                raise FrontendError("bodies", "camera", f"view {n} of unknown camera {c!r} (cameras: {list(cameras)})",
                                    "name the session's cameras")
            if p not in per_idx:
                raise FrontendError("bodies", "person", f"view {n} of unknown person {p!r} (people: {list(people)})",
                                    "name the session's people")
            if not 0 <= t < T:
                raise FrontendError("bodies", "frame", f"view {n} has frame {t}, the session has {T} frames",
                                    "pass frame indices of the session")
            key = (cam_idx[c], t, per_idx[p])
            if key in seen:
                raise FrontendError("bodies", "frame", f"two estimates of person {p!r} in camera {c!r} frame {t}",
                                    "pass one estimate per (camera, frame, person)")
            seen.add(key)
            for f in _ARRAYS:
                out[f][key] = getattr(self, f)[n]
        return BodyInit(self.model, **out)


_ARRAYS = ("c_T_root", "theta", "betas", "rot_sigma", "trans_sigma", "theta_sigma", "betas_sigma")


def crop_to_full_translation(pred_cam, box_center, box_size, focal, principal_point) -> np.ndarray:
    """Weak-perspective crop camera [s, tx, ty] (N, 3) → full-image camera-frame translation (N, 3)
    (see the module docstring); ``focal`` (N, 2) (fx, fy) px, ``principal_point`` (N, 2) px."""
    s, tx, ty = pred_cam[:, 0], pred_cam[:, 1], pred_cam[:, 2]
    bs = box_size * s
    tz = 2.0 * focal[:, 0] / bs
    x = tx + 2.0 * (box_center[:, 0] - principal_point[:, 0]) / bs
    y = (ty + 2.0 * (box_center[:, 1] - principal_point[:, 1]) / bs) * focal[:, 0] / focal[:, 1]
    return np.stack([x, y, tz], axis=-1)


def _sigma(x, N, fe, name, tail=()):
    a = as_float(x, fe, name, finite=True)
    if a.ndim == 0:
        a = np.full((N, *tail), float(a))
    if a.shape != (N, *tail):
        raise FrontendError(fe, name, f"expected a scalar or shape {'×'.join(map(str, (N, *tail)))}, got "
                            f"{'×'.join(map(str, a.shape))}", "pass one value, or one per view")
    if (a <= 0).any():
        raise FrontendError(fe, name, "sigmas must be positive", "pass positive one-sigma errors")
    return a


def _root_offset(root_offset, betas, fe) -> np.ndarray:
    N = len(betas)
    if root_offset is None:
        raise FrontendError(fe, "root_offset", "not given: SMPL's translation moves the mesh origin, the pelvis sits at "
                            "transl + J₀(β) (≈ 20 cm away)",
                            "pass root_offset=SMPLBody.from_file(...) for SMPL parameters, or root_offset=0 for a model "
                            "whose root is its origin (builtin, our exports)")
    if hasattr(root_offset, "root_offset"):
        nb = root_offset.n_betas
        if betas.shape[1] < nb:
            raise FrontendError(fe, "betas", f"{betas.shape[1]} betas, the SMPL model needs {nb}",
                                "load the model with n_betas matching the regressor's (10)")
        return np.stack([root_offset.root_offset(b[:nb]) for b in betas]) if N else np.zeros((0, 3))
    a = as_float(root_offset, fe, "root_offset", finite=True)
    if a.ndim == 0 and float(a) == 0.0:
        return np.zeros((N, 3))
    if a.shape == (3,):
        return np.broadcast_to(a, (N, 3))
    if a.shape == (N, 3):
        return a
    raise FrontendError(fe, "root_offset", f"expected 0, (3,) or ({N}, 3), got shape {a.shape}",
                        "pass the rest pelvis J₀(β) in the model frame (m)")


def _hmr2_params(out: Mapping, fe: str, rotation_format: str, focal_length, principal_point, intrinsics):
    """4D-Humans / SMPL parameters → ``(R_root (N, 3, 3), R_body (N, 23, 3, 3), betas (N, B),
    transl (N, 3) m camera frame, None)``; the translation from ``pred_cam_t_full`` or the
    weak-perspective crop camera (:func:`_hmr2_translation`)."""
    params = out.get("pred_smpl_params", out.get("smpl_params", out))
    go = pick(params, ("global_orient",), fe, "pred_smpl_params.global_orient")
    N = int(np.shape(go)[0])
    R_root = rotation_matrices(go, fe, "pred_smpl_params.global_orient", 1, rotation_format, (N,))[:, 0]
    R_body = rotation_matrices(pick(params, ("body_pose",), fe, "pred_smpl_params.body_pose"), fe,
                               "pred_smpl_params.body_pose", 23, rotation_format, (N,))
    betas = as_float(pick(params, ("betas",), fe, "pred_smpl_params.betas"), fe, "pred_smpl_params.betas",
                     (N, None), dims="N×B", finite=True)
    transl = _hmr2_translation(out, params, N, fe, focal_length, principal_point, intrinsics)
    return R_root, R_body, betas, transl, None


def _tram_params(out: Mapping, fe: str, rotation_format: str):
    """TRAM's ``hps_track`` → ``(R_root (N, 3, 3), R_body (N, 23, 3, 3), betas (N, B), transl (N, 3)
    m camera frame, frames (N,) int or None)``."""
    rot = pick(out, ("pred_rotmat",), fe, "pred_rotmat")
    N = int(np.shape(rot)[0])
    R = rotation_matrices(rot, fe, "pred_rotmat", 24, rotation_format, (N,))
    R_root, R_body = R[:, 0], R[:, 1:]
    betas = as_float(pick(out, ("pred_shape",), fe, "pred_shape"), fe, "pred_shape", (N, None), dims="N×B", finite=True)
    tr = as_float(pick(out, ("pred_trans",), fe, "pred_trans"), fe, "pred_trans", finite=True)
    transl = tr.reshape(N, 3) if tr.shape in ((N, 1, 3), (N, 3)) else None
    if transl is None:
        raise FrontendError(fe, "pred_trans", f"expected shape N×1×3 or N×3 (N = {N}), got {tr.shape}",
                            "pass TRAM's pred_trans (full-image camera translation)")
    row_frames = as_int(out["frame"], fe, "frame", (N,)) if "frame" in out else None
    return R_root, R_body, betas, transl, row_frames


def _gvhmr_params(out: Mapping, fe: str, rotation_format: str):
    """GVHMR's ``smpl_params_incam`` → ``(R_root (N, 3, 3), R_body (N, 23, 3, 3), betas (N, B),
    transl (N, 3) m camera frame, None)``; SMPL-X's 21 body joints, SMPL's hand joints at identity."""
    params = out.get("smpl_params_incam")
    if params is None:
        raise FrontendError(fe, "smpl_params_incam", f"missing (keys: {sorted(map(str, out))})",
                            "pass GVHMR's hmr4d_results.pt (its camera-frame parameters)")
    go = pick(params, ("global_orient",), fe, "smpl_params_incam.global_orient")
    N = int(np.shape(go)[0])
    R_root = rotation_matrices(go, fe, "smpl_params_incam.global_orient", None, rotation_format, (N,))
    bp = as_float(pick(params, ("body_pose",), fe, "smpl_params_incam.body_pose"), fe, "smpl_params_incam.body_pose")
    if bp.shape in ((N, 63), (N, 21, 3)):  # SMPL-X body: 21 joints, SMPL's hands get identity
        bp = np.concatenate([bp.reshape(N, 63), np.zeros((N, 6))], axis=1)
    R_body = rotation_matrices(bp, fe, "smpl_params_incam.body_pose", 23, rotation_format, (N,))
    betas = as_float(pick(params, ("betas",), fe, "smpl_params_incam.betas"), fe, "smpl_params_incam.betas",
                     (N, None), dims="N×B", finite=True)
    transl = as_float(pick(params, ("transl",), fe, "smpl_params_incam.transl"), fe, "smpl_params_incam.transl",
                      (N, 3), dims="N×3", finite=True)
    return R_root, R_body, betas, transl, None


def _row_ids(fe: str, N: int, frames, row_frames, person) -> tuple[np.ndarray, tuple]:
    """Frame (N,) int and person id (N,) str of each row: ``frames`` over the output's own
    frames (TRAM's ``frame``; GVHMR's row order); ``person`` one id or one per row."""
    if frames is not None:
        row_frames = as_int(frames, fe, "frames", (N,))
    if row_frames is None:
        if fe in ("hmr2", "4dhumans", "smpl"):
            raise FrontendError(fe, "frames", "no frame index per row", "pass frames=(N,) frame indices")
        row_frames = np.arange(N)
    if person is None:
        raise FrontendError(fe, "person", "no person id", "pass person='id' (or one id per row)")
    persons = (str(person),) * N if isinstance(person, (str, int, np.integer)) else tuple(str(p) for p in person)
    if len(persons) != N:
        raise FrontendError(fe, "person", f"{len(persons)} ids for {N} rows", "pass one id, or one per row")
    return row_frames, persons


def body_views(frontend: str, output, *, camera: str, person=None, frames=None, root_offset=None,
               model: str = "smpl", batch: Mapping | None = None, focal_length=None, principal_point=None,
               intrinsics=None, rotation_format: str = "auto", rot_sigma=5.0 * _DEG, xy_sigma=0.02,
               depth_sigma=0.10, trans_sigma=None, theta_sigma=0.08, betas_sigma=0.5,
               allow_pickle: bool = False) -> BodyViews:
    """One camera's regressor output → :class:`BodyViews` (fields in the module docstring).

    ``output``: the output dict (tensors on any device or numpy) or its file; ``batch``: the
    4D-Humans batch (``box_center``, ``box_size``, ``img_size``) when not merged into ``output``.
    ``frames`` (N,) frame index per row (TRAM's ``frame`` and GVHMR's row order are used when
    absent); ``person``: one id for all rows or (N,) ids. ``intrinsics`` (an
    :class:`~trophies_graph.camera.Intrinsics`) sets the focal and principal point of the
    weak-perspective conversion."""
    fe = frontend
    if fe not in FRONTENDS:
        raise FrontendError(fe, "frontend", f"unknown body regressor {fe!r}", f"pass one of {', '.join(FRONTENDS)}")
    out = maybe_load(output, fe, allow_pickle)
    if not isinstance(out, Mapping):
        raise FrontendError(fe, "output", f"expected a dict of outputs, got {type(out).__name__}",
                            "pass the regressor's output dict or its saved file")
    out = dict(out)
    if batch is not None:
        out.update({k: v for k, v in dict(batch).items() if k not in out})
    if fe in ("hmr2", "4dhumans", "smpl"):
        R_root, R_body, betas, transl, row_frames = _hmr2_params(out, fe, rotation_format, focal_length,
                                                                 principal_point, intrinsics)
    elif fe == "tram":
        R_root, R_body, betas, transl, row_frames = _tram_params(out, fe, rotation_format)
    else:  # gvhmr
        R_root, R_body, betas, transl, row_frames = _gvhmr_params(out, fe, rotation_format)
    N = len(R_root)
    row_frames, persons = _row_ids(fe, N, frames, row_frames, person)

    J0 = _root_offset(root_offset, betas, fe)
    c_T_root = np.tile(np.eye(4), (N, 1, 1))
    c_T_root[:, :3, :3] = R_root
    c_T_root[:, :3, 3] = transl + J0
    if (c_T_root[:, 2, 3] <= 0).any():
        n = int(np.argmax(c_T_root[:, 2, 3] <= 0))
        raise FrontendError(fe, "translation", f"row {n}: pelvis at depth {c_T_root[n, 2, 3]:.3g} m (behind the camera)",
                            "pass camera-frame translations (OpenCV axes, z forward)")
    theta = log_so3(R_body).reshape(N, N_THETA) if N else np.zeros((0, N_THETA))
    if trans_sigma is not None:
        tsig = _sigma(trans_sigma, N, fe, "trans_sigma", (3,))
    else:
        xy = _sigma(xy_sigma, N, fe, "xy_sigma")
        tsig = np.column_stack([xy, xy, _sigma(depth_sigma, N, fe, "depth_sigma") * c_T_root[:, 2, 3]])
    return BodyViews(model, (camera,) * N, row_frames, persons, c_T_root, theta, betas,
                     _sigma(rot_sigma, N, fe, "rot_sigma"), tsig, _sigma(theta_sigma, N, fe, "theta_sigma"),
                     _sigma(betas_sigma, N, fe, "betas_sigma"))


def _hmr2_translation(out, params, N, fe, focal_length, principal_point, intrinsics) -> np.ndarray:
    full = out.get("pred_cam_t_full", params.get("transl"))
    if full is not None:
        return as_float(full, fe, "pred_cam_t_full", (N, 3), dims="N×3", finite=True)
    cam = as_float(pick(out, ("pred_cam",), fe, "pred_cam"), fe, "pred_cam", (N, 3), dims="N×3", finite=True)
    center = as_float(pick(out, ("box_center",), fe, "box_center"), fe, "box_center", (N, 2), dims="N×2", finite=True,
                      ints_ok=True)
    size = as_float(pick(out, ("box_size",), fe, "box_size"), fe, "box_size", finite=True, ints_ok=True).reshape(-1)
    if size.shape != (N,):
        raise FrontendError(fe, "box_size", f"expected {N} box sizes, got {size.size}", "pass one box size (px) per row")
    if (size <= 0).any() or (cam[:, 0] <= 0).any():
        raise FrontendError(fe, "pred_cam", "non-positive box size or weak-perspective scale s",
                            "pass HMR2's pred_cam [s, tx, ty] with s > 0 and the crop box sizes")
    if intrinsics is not None:
        f = np.tile([intrinsics.fx, intrinsics.fy], (N, 1))
        c = np.tile([intrinsics.cx, intrinsics.cy], (N, 1))
    else:
        img = out.get("img_size")
        if img is None and (focal_length is None or principal_point is None):
            raise FrontendError(fe, "img_size", "missing: needed for HMR2's default focal and principal point",
                                "pass the batch's img_size, or intrinsics=")
        img = None if img is None else as_float(img, fe, "img_size", (N, 2), dims="N×2", finite=True, ints_ok=True)
        if focal_length is None:
            f = np.repeat((HMR2_FOCAL / HMR2_CROP * img.max(axis=1))[:, None], 2, axis=1)
        else:
            fl = as_float(focal_length, fe, "focal_length", finite=True, ints_ok=True)
            f = np.broadcast_to(fl.reshape(-1, 1) if fl.ndim == 1 else fl, (N, 2)) if fl.ndim else np.full((N, 2), float(fl))
        if principal_point is None:
            c = img / 2.0
        else:
            c = np.broadcast_to(as_float(principal_point, fe, "principal_point", finite=True, ints_ok=True), (N, 2))
    return crop_to_full_translation(cam, center, size, np.asarray(f, float), np.asarray(c, float))
