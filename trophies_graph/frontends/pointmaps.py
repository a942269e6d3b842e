"""Pointmap reconstructions (DUSt3R, MASt3R, MonST3R, CUT3R) → up-to-scale poses + pointmaps.

Fields read (one entry per input image = view; ``views`` names its (camera, frame)):

- ``pts3d`` (N, h, w, 3) or a list of (h, w, 3): points in the reconstruction's world frame
  (DUSt3R ``GlobalAligner.get_pts3d()``, MASt3R ``get_dense_pts3d``, CUT3R
  ``pts3d_in_other_view``) or, with ``points_frame="camera"``, in each view's camera frame
  (a pair's ``pred1['pts3d']``);
- ``conf`` / ``im_conf`` (N, h, w): DUSt3R's confidence ``1 + exp(·)`` ≥ 1; a point is kept when
  ``conf > min_conf`` (default 1: every finite point; DUSt3R's demo uses 3);
- ``im_poses`` / ``cam2w`` / ``poses`` (N, 4, 4): camera → reconstruction world (OpenCV camera
  axes), up to one unknown similarity shared by all views;
- ``focals`` (N,) or (N, 1) or (N, 2) and ``pp`` / ``principal_points`` (N, 2), grid pixels
  (optional: they give each camera's intrinsics in original pixels);
- a GlobalAligner-like object is read through ``get_pts3d()``, ``get_im_poses()``,
  ``get_focals()``, ``get_principal_points()`` and ``im_conf``.

The pointmap grid is the resized and cropped image the network saw. ``to_image`` (2×3, per view
(N, 2, 3) or per camera) maps grid pixels to original pixels, e.g. HSfM's ``affine_matrix``
(note: HSfM's omits the half-pixel term, ``(1/s − 1)/2`` px). Or pass ``original_size`` (W, H)
and ``size`` (512 or 224) and it is computed by :func:`dust3r_affine`, DUSt3R's
``load_images`` rule with pixel centres aligned as PIL's resize aligns them. A pointmap without
either is an error (its pixels cannot be placed in the original image).

Writers read (no real output file was found in a public repository): DUSt3R (naver/dust3r,
commit 4c24a6ebf04809f2cfe59915e51779c8984aaa40) ``dust3r/cloud_opt/base_opt.py`` /
``optimizer.py``: ``get_pts3d()`` (world frame), ``get_im_poses()`` (camera → world),
``get_focals()``, ``get_principal_points()``, ``im_conf``; ``dust3r/utils/image.py``
``load_images`` for the resize (:func:`dust3r_affine`). MASt3R (naver/mast3r, commit
f5209afc300cec36239a7ac992263f36847bbba0) ``mast3r/cloud_opt/sparse_ga.py``
``SparseGAResult.get_im_poses / get_focals / get_principal_points / get_dense_pts3d`` (pass its
``pts3d``, ``confs`` as arrays). CUT3R (CUT3R/CUT3R, commit 8bc15dc92a6d7fd92920b4ec81540d3dec7d3ecf)
``demo.py`` writes an output folder: ``depth/<i:06d>.npy`` (h, w) the z of
``pts3d_in_self_view``, ``conf/<i>.npy`` its ``conf_self``, ``camera/<i>.npz`` with ``pose``
(4 × 4 camera → world) and ``intrinsics`` (3 × 3, focal and principal point ``(w // 2, h // 2)``
in grid pixels) — :func:`read_cut3r_folder` turns it into camera-frame pointmaps
(``X = (u − cₓ) z / f``, ``Y = (v − c_y) z / f`` at grid pixel (u, v)).

Output (:class:`Pointmaps`): per camera a :class:`~trophies_graph.session.CameraPoses`
(``source``, ``up_to_scale=True``, one shared ``frame`` id: one Sim(3) to the world for all),
static (4×4) for a camera with one view, moving (N, 4, 4) with ``frames`` otherwise; per camera a
``DepthSource(kind="pointmap", scale_known=False)`` with camera-frame points (NaN and conf 0 where
dropped); intrinsics (focal and principal point mapped to original pixels) when focals are given.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from trophies_graph.camera import Intrinsics
from trophies_graph.frontends._common import (
    FrontendError,
    as_float,
    as_size,
    load_file,
    maybe_load,
    orthonormalize,
    pick,
)
from trophies_graph.frontends.images import frame_index, image_key
from trophies_graph.session import CameraPoses, DepthSource, apply_affine

FRONTENDS = ("dust3r", "mast3r", "monst3r", "cut3r")
_DEG = np.pi / 180.0


@dataclass(frozen=True, eq=False)
class Pointmaps:
    """Poses (camera → CameraPoses), pointmaps (DepthSource per camera), intrinsics (camera →
    Intrinsics in original pixels, cameras with focals and a known original size only)."""

    frontend: str
    poses: dict
    depth: tuple
    intrinsics: dict = field(default_factory=dict)


def dust3r_affine(width: int, height: int, size: int = 512, square_ok: bool = False,
                  patch_size: int = 16) -> tuple[np.ndarray, tuple[int, int]]:
    """DUSt3R's ``load_images`` geometry for a (width, height) image → (A (2, 3) grid pixels →
    original pixels, (w, h) grid size).

    size 224: the short side is resized to 224 and the centre 224×224 cropped; otherwise the long
    side is resized to ``size`` (each side rounded) and the centre cropped to multiples of
    ``patch_size`` (a square image becomes 4:3 unless ``square_ok``). PIL's resize aligns pixel
    centres: resized pixel i sits at original ``(i + ½)/s − ½`` with ``s`` = new/old size."""
    W, H = int(width), int(height)
    long_side = round(size * max(W / H, H / W)) if size == 224 else size
    S = max(W, H)
    nw, nh = int(round(W * long_side / S)), int(round(H * long_side / S))
    cx, cy = nw // 2, nh // 2
    if size == 224:
        half = min(cx, cy)
        hw, hh = half, half
    else:
        hw, hh = ((2 * cx) // patch_size) * (patch_size // 2), ((2 * cy) // patch_size) * (patch_size // 2)
        if not square_ok and nw == nh:
            hh = int(round(3 * hw / 4))
    left, top = cx - hw, cy - hh
    sx, sy = nw / W, nh / H
    A = np.array([[1.0 / sx, 0.0, (left + 0.5) / sx - 0.5], [0.0, 1.0 / sy, (top + 0.5) / sy - 0.5]])
    return A, (2 * hw, 2 * hh)


def read_cut3r_folder(folder, frontend: str = "cut3r") -> dict:
    """CUT3R ``demo.py``'s output folder → {pts3d (N, h, w, 3) camera frame, conf (N, h, w),
    im_poses (N, 4, 4) camera → world, focals (N, 2), pp (N, 2)} in grid pixels; views in the
    order of the file numbers (``depth/000000.npy`` …)."""
    from pathlib import Path

    fe, root = frontend, Path(folder)
    depth_files = sorted((root / "depth").glob("*.npy"))
    if not depth_files:
        raise FrontendError(fe, str(root), "no depth/*.npy files", "pass CUT3R demo.py's output folder")
    index, _ = frame_index([image_key(f.name) for f in depth_files], fe=fe, cam=str(root))
    depth_files.sort(key=lambda f: index[image_key(f.name)])
    pts, confs, poses, focals, pps = [], [], [], [], []
    for f in depth_files:
        z = as_float(load_file(f, fe), fe, str(f))
        if z.ndim != 2:
            raise FrontendError(fe, str(f), f"expected an h×w depth map, got shape {z.shape}", "pass CUT3R's depth/*.npy")
        cf, cam = root / "conf" / f.name, root / "camera" / (f.stem + ".npz")
        if not cam.is_file():
            raise FrontendError(fe, str(cam), "missing (every depth map needs its camera file)", "pass the whole folder")
        c = load_file(cam, fe)
        T = as_float(pick(c, ("pose",), fe, f"{cam}.pose"), fe, f"{cam}.pose", (4, 4), dims="4×4", finite=True)
        K = as_float(pick(c, ("intrinsics",), fe, f"{cam}.intrinsics"), fe, f"{cam}.intrinsics", (3, 3), dims="3×3",
                     finite=True)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise FrontendError(fe, f"{cam}.intrinsics", "non-positive focal", "pass CUT3R's estimated intrinsics")
        h, w = z.shape
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts.append(np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=-1))
        confs.append(as_float(load_file(cf, fe), fe, str(cf), (h, w), dims="h×w") if cf.is_file() else np.full((h, w), 2.0))
        poses.append(T)
        focals.append([K[0, 0], K[1, 1]])
        pps.append([K[0, 2], K[1, 2]])
    if len({p.shape for p in pts}) > 1:
        raise FrontendError(fe, str(root), "depth maps of different sizes", "pass one CUT3R run")
    return {"pts3d": np.stack(pts), "conf": np.stack(confs), "im_poses": np.stack(poses),
            "focals": np.array(focals), "pp": np.array(pps)}


def _from_object(scene):
    """Fields of a GlobalAligner-like object."""
    def get(name):
        v = getattr(scene, name)
        return v() if callable(v) else v
    out = {"pts3d": get("get_pts3d"), "im_poses": get("get_im_poses")}
    for key, name in (("focals", "get_focals"), ("pp", "get_principal_points")):
        if hasattr(scene, name):
            out[key] = get(name)
    if hasattr(scene, "im_conf"):
        out["conf"] = scene.im_conf
    return out


def _reconstruction_fields(output, fe: str, points_frame: str, allow_pickle: bool):
    """``output`` (dict, its file, CUT3R folder, GlobalAligner-like object or None) → ``(fields,
    points_frame)``: a mapping of the reconstruction's fields ({} for None) and the frame of its
    points ("camera" for a CUT3R folder, else ``points_frame`` unchanged)."""
    from pathlib import Path

    if isinstance(output, (str, Path)) and Path(output).is_dir():  # CUT3R demo.py output folder
        output = read_cut3r_folder(output, fe)
        points_frame = "camera"
    out = maybe_load(output, fe, allow_pickle) if output is not None else {}
    if not isinstance(out, Mapping):
        out = _from_object(out) if hasattr(out, "get_pts3d") else None
        if out is None:
            raise FrontendError(fe, "output", f"unsupported output of type {type(output).__name__}",
                                "pass a dict of pts3d / conf / im_poses (or its file), or a GlobalAligner")
    return out, points_frame


def _checked_views(views, fe: str) -> list:
    """(camera, frame) per image → a non-empty list of distinct ``(str, int)`` pairs."""
    views = [(str(c), int(t)) for c, t in views]
    N = len(views)
    if N == 0:
        raise FrontendError(fe, "views", "no views", "pass one (camera, frame) per image")
    if len(set(views)) != N:
        dup = next(v for v in views if views.count(v) > 1)
        raise FrontendError(fe, "views", f"view {dup} appears twice", "pass each (camera, frame) once")
    return views


def _view_arrays(out: Mapping, fe: str, N: int, pts3d, conf, im_poses):
    """The per-view arrays (keyword arrays over ``out``'s fields) → ``(P (N, h, w, 3) points,
    Cf (N, h, w) confidences, poses (N, 4, 4) camera → reconstruction world)``; a single view may
    come without its leading axis."""
    P = as_float(pts3d if pts3d is not None else pick(out, ("pts3d", "pts3d_in_other_view"), fe, "pts3d"), fe, "pts3d")
    if P.ndim == 3 and N == 1:
        P = P[None]
    if P.ndim != 4 or P.shape[0] != N or P.shape[-1] != 3:
        raise FrontendError(fe, "pts3d", f"expected shape N×h×w×3 with N = {N} views, got {'×'.join(map(str, P.shape))}",
                            "pass one pointmap per view, in the order of views")
    h, w = P.shape[1:3]
    Cf = as_float(conf if conf is not None else pick(out, ("conf", "im_conf", "confs"), fe, "conf"), fe, "conf")
    if Cf.ndim == 2 and N == 1:
        Cf = Cf[None]
    if Cf.shape != (N, h, w):
        raise FrontendError(fe, "conf", f"expected shape {N}×{h}×{w} (one per pointmap pixel), got "
                            f"{'×'.join(map(str, Cf.shape))}", "pass the confidence maps of the same views")
    poses = as_float(im_poses if im_poses is not None else pick(out, ("im_poses", "cam2w", "poses", "camera_pose"), fe,
                     "im_poses"), fe, "im_poses", (N, 4, 4), dims="N×4×4", finite=True,
                     fix="pass the camera-to-world poses (N×4×4) of the views")
    return P, Cf, poses


def _camera_points(fe: str, poses: np.ndarray, P: np.ndarray, Cf: np.ndarray, points_frame: str,
                   min_conf: float):
    """Points P (N, h, w, 3) in the reconstruction world (or camera) frame, poses (N, 4, 4)
    camera → world → ``(values (N, h, w, 3) camera-frame points, NaN where dropped; conf (N, h, w),
    0 where dropped; ok (N, h, w) bool kept)``: kept = finite, ``conf > min_conf``, in front (z > 0)."""
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    orth = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    if (orth > 1e-4).any() or (np.linalg.det(R) <= 0).any():
        n = int(np.argmax((orth > 1e-4) | (np.linalg.det(R) <= 0)))
        raise FrontendError(fe, "im_poses", f"view {n}: rotation block is not a rotation (|RᵀR − I| = {orth[n]:.2e})",
                            "pass camera-to-world rigid poses (DUSt3R's get_im_poses())")
    if points_frame == "world":
        Pc = np.einsum("nji,nhwj->nhwi", R, P - t[:, None, None, :])
    else:
        Pc = P
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(Pc).all(axis=-1) & np.isfinite(Cf) & (Cf > min_conf) & (Pc[..., 2] > 0)
    return np.where(ok[..., None], Pc, np.nan), np.where(ok, Cf, 0.0), ok


def read_pointmaps(output=None, *, views: Sequence, frontend: str = "dust3r", pts3d=None, conf=None,
                   im_poses=None, focals=None, principal_points=None, points_frame: str = "world",
                   to_image=None, original_size=None, size: int | None = None, square_ok: bool = False,
                   patch_size: int = 16, min_conf: float = 1.0, sigma_rot: float = 2.5 * _DEG,
                   sigma_trans: float | None = None, sigma_trans_rel: float = 0.02, static=None,
                   source: str | None = None, frame: str | None = None, rel_error: float = 0.01,
                   allow_pickle: bool = False) -> Pointmaps:
    """A reconstruction → :class:`Pointmaps` (fields and conventions in the module docstring).

    ``output``: a dict of the fields, its file (``.npz`` / ``.pt``), CUT3R's output folder
    (:func:`read_cut3r_folder`; camera-frame points), or a GlobalAligner-like object; explicit keyword arrays override it. ``views``: (camera, frame) per image.
    ``original_size``: (W, H), or dict camera → (W, H). ``static``: None (a camera with one view
    is static), a bool, or dict camera → bool. ``sigma_trans``: pose translation σ in the
    reconstruction's units; default ``sigma_trans_rel`` × the spread of the camera centres."""
    fe = frontend
    if fe not in FRONTENDS:
        raise FrontendError(fe, "frontend", f"unknown pointmap front-end {fe!r}", f"pass one of {', '.join(FRONTENDS)}")
    src, frame_id = source or fe, frame or (source or fe)
    out, points_frame = _reconstruction_fields(output, fe, points_frame, allow_pickle)
    views = _checked_views(views, fe)
    N = len(views)
    P, Cf, poses = _view_arrays(out, fe, N, pts3d, conf, im_poses)
    h, w = P.shape[1:3]
    foc = focals if focals is not None else out.get("focals")
    pp = principal_points if principal_points is not None else out.get("pp", out.get("principal_points"))
    if points_frame not in ("world", "camera"):
        raise FrontendError(fe, "points_frame", f"expected 'world' or 'camera', got {points_frame!r}",
                            "say which frame pts3d are in")

    # ---- grid → original pixels
    cams = list(dict.fromkeys(c for c, _ in views))
    affines = _affines(fe, out, to_image, original_size, size, square_ok, patch_size, views, cams, (w, h))
    sizes = _sizes(original_size, cams, fe)

    # ---- camera-frame points, validity
    values, conf_out, ok = _camera_points(fe, poses, P, Cf, points_frame, min_conf)

    # ---- per camera records
    centres = poses[:, :3, 3]
    spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).max()) if N > 1 else 0.0
    if sigma_trans is None:
        scale = spread if spread > 0 else float(np.nanmedian(values[..., 2])) if ok.any() else 1.0
        sigma_trans = sigma_trans_rel * scale
    pose_rec, depth_rec, intr = {}, [], {}
    for c in cams:
        idx = [n for n, (cc, _) in enumerate(views) if cc == c]
        idx.sort(key=lambda n: views[n][1])
        frames = np.array([views[n][1] for n in idx])
        st = static.get(c) if isinstance(static, Mapping) else static
        st = (len(idx) == 1) if st is None else bool(st)
        if st and len(idx) > 1:
            raise FrontendError(fe, "views", f"camera {c!r} is static but has {len(idx)} views (frames {frames.tolist()})",
                                "pass one view per static camera, or static=False for a moving one")
        w_T_c = poses[idx[0]] if st else poses[idx]
        pose_rec[c] = CameraPoses(src, orthonormal_pose(w_T_c), sigma_rot, sigma_trans, up_to_scale=True,
                                  frame=frame_id, frames=None if st else frames)
        A = affines[idx[0]]
        if any(not np.array_equal(affines[n], A) for n in idx):
            raise FrontendError(fe, "to_image", f"camera {c!r}: views with different resize transforms",
                                "resize every image of one camera the same way")
        depth_rec.append(DepthSource(src, c, "pointmap", frames, values[idx], conf_out[idx], A, False, rel_error))
        if foc is not None and c in sizes:
            intr[c] = _intrinsics(fe, foc, pp, idx[0], N, A, sizes[c], (w, h))
    return Pointmaps(fe, pose_rec, tuple(depth_rec), intr)


def orthonormal_pose(T: np.ndarray) -> np.ndarray:
    """Pose(s) with the rotation block projected onto SO(3) (float32 poses are ~1e-7 off)."""
    out = np.array(T, dtype=np.float64)
    out[..., :3, :3] = orthonormalize(out[..., :3, :3])
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def _sizes(original_size, cams, fe) -> dict:
    if original_size is None:
        return {}
    if isinstance(original_size, Mapping):
        return {c: as_size(original_size[c], fe, f"original_size[{c}]") for c in cams if c in original_size}
    s = as_size(original_size, fe, "original_size")
    return {c: s for c in cams}


def _affines(fe, out, to_image, original_size, size, square_ok, patch_size, views, cams, grid) -> list:
    N = len(views)
    A = to_image if to_image is not None else out.get("affine_matrix", out.get("to_image"))
    if A is not None:
        if isinstance(A, Mapping):
            missing = [c for c in cams if c not in A]
            if missing:
                raise FrontendError(fe, "to_image", f"no transform for cameras {missing}", "give every camera's transform")
            per = {c: as_float(A[c], fe, f"to_image[{c}]", (2, 3), dims="2×3", finite=True, ints_ok=True)
                   for c in cams}
            return [per[c] for c, _ in views]
        a = as_float(A, fe, "to_image", finite=True, ints_ok=True)
        if a.shape == (2, 3):
            return [a] * N
        if a.shape == (N, 2, 3):
            return list(a)
        raise FrontendError(fe, "to_image", f"expected 2×3 or {N}×2×3, got {'×'.join(map(str, a.shape))}",
                            "pass the grid → original pixel affine (HSfM's affine_matrix)")
    if original_size is None or size is None:
        raise FrontendError(fe, "to_image", "pointmap without its resize transform: its pixels cannot be placed in "
                            "the original image",
                            "pass to_image= (2×3 grid → original pixels, e.g. HSfM's affine_matrix), or "
                            "original_size=(W, H) and size=512 / 224 (DUSt3R's load_images rule)")
    sizes = _sizes(original_size, cams, fe)
    missing = [c for c in cams if c not in sizes]
    if missing:
        raise FrontendError(fe, "original_size", f"no size for cameras {missing}", "give every camera's image size")
    per = {}
    for c in cams:
        a, g = dust3r_affine(*sizes[c], size=size, square_ok=square_ok, patch_size=patch_size)
        if g != tuple(grid):
            raise FrontendError(fe, "pts3d", f"camera {c!r}: pointmap grid {grid[0]}×{grid[1]} but DUSt3R's size={size} "
                                f"resize of a {sizes[c][0]}×{sizes[c][1]} image gives {g[0]}×{g[1]}",
                                "pass the size the images were loaded with, or to_image= explicitly")
        per[c] = a
    return [per[c] for c, _ in views]


def _intrinsics(fe, foc, pp, n, N, A, size, grid) -> Intrinsics:
    f = as_float(foc, fe, "focals", finite=True).reshape(N, -1)
    if f.shape[1] not in (1, 2):
        raise FrontendError(fe, "focals", f"expected N, N×1 or N×2 focals, got {f.shape}", "pass one focal per view")
    fx, fy = (f[n, 0], f[n, 0]) if f.shape[1] == 1 else (f[n, 0], f[n, 1])
    if pp is None:
        c = np.array([grid[0] / 2.0, grid[1] / 2.0])
    else:
        c = as_float(pp, fe, "principal_points", (N, 2), dims="N×2", finite=True)[n]
    c0 = apply_affine(A, c)
    return Intrinsics(fx * A[0, 0], fy * A[1, 1], float(c0[0]), float(c0[1]), size[0], size[1])
